"""Paired comparisons of one method's new benchmark rows with rows stored by earlier runs.

Training and roll-outs are seeded, so a rerun of the same scenario with the same seeds
reproduces every row exactly (the benchmark's own tables say so, and rerunning `random`,
`sieve-plus` and `sieve-plus-cross` on `imbalanced` gave the stored numbers to the last
digit). A new method can therefore be run alone and paired, repetition by repetition
(selection seed, training seed), with the methods of a stored run of the same scenario:

    python research/pair_results.py NEW_RUN/results.json STORED/results.json [...] \
        --method sieve-plus-cross-local --against random sieve-plus sieve-plus-cross

The stored runs must use the same pool, training and evaluation settings (checked: every
config key both runs record, but the method lists and the seed lists, must agree). A
(method, budget) is taken from the first file that has it (list the newest first: a
method name can mean an older version in an older run). Prints the average success of
every method at ``--method``'s budgets and the paired difference of ``--method`` against
each of ``--against``, with the 95% Student-t interval.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from sieve.bench.tables import mean_ci, repetition_averages

# the method lists differ by construction; repetitions are paired on the seeds both have
_IGNORED = {"selection", "repeats"}


def _settings(results: Path) -> dict[str, Any]:
    """The run's config.json (beside its results.json), method lists left out."""
    config = json.loads((results.parent / "config.json").read_text())
    return {k: v for k, v in config.items() if k not in _IGNORED}


def _same(a: Any, b: Any) -> bool:
    """Equal, where a key an older run did not record yet is left out of the comparison."""
    if isinstance(a, dict) and isinstance(b, dict):
        return all(_same(a[k], b[k]) for k in a.keys() & b.keys())
    return bool(a == b)


def merged_rows(paths: list[Path], *, pool: bool = False) -> list[dict[str, Any]]:
    """Rows of every (method, budget), each from the first file that has it.

    With ``pool``, a (method, budget)'s repetitions are gathered from every file instead:
    each (selection seed, training seed) from the first file that has it. That is how rows
    run again on new seeds join the stored ones.
    """
    docs = [json.loads(p.read_text()) for p in paths]
    base = _settings(paths[0])
    seen: set[tuple[Any, ...]] = set()
    rows: list[dict[str, Any]] = []
    for path, doc in zip(paths, docs, strict=True):
        settings = _settings(path)
        diff = [k for k in base if not _same(base[k], settings.get(k))]
        if diff:
            raise SystemExit(f"{path}: not the same scenario settings as {paths[0]} ({diff})")
        keys = {_row_key(r, pool) for r in doc["rows"]}
        rows += [r for r in doc["rows"] if _row_key(r, pool) not in seen]
        seen |= keys
    return rows


def _row_key(row: dict[str, Any], pool: bool) -> tuple[Any, ...]:
    key: tuple[Any, ...] = (row["method"], float(row["budget"]))
    if pool:
        key += (row.get("selection_seed"), row.get("training_seed"))
    return key


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("results", type=Path, nargs="+")
    p.add_argument("--method", required=True)
    p.add_argument("--against", nargs="+", default=["random", "sieve-plus"])
    p.add_argument(
        "--pool",
        action="store_true",
        help="join the repetitions of every file (runs of the same scenario on other seeds)",
    )
    args = p.parse_args()
    reps = repetition_averages(merged_rows(args.results, pool=args.pool))
    budgets = sorted({b for m, b in reps if m == args.method})
    print("| method | budget | average success | repetitions |")
    print("|---|---|---|---|")
    table = [
        (b, m, *mean_ci(list(v.values())), len(v))
        for (m, b), v in reps.items()
        if b in budgets or m == "full"
    ]
    for b, m, mean, ci, n in sorted(table, key=lambda row: (row[0], -row[2])):
        print(f"| {m} | {b:g} | {mean:.3f} ± {ci:.3f} | {n} |")
    print()
    print(f"| {args.method} minus | budget | paired difference | pairs |")
    print("|---|---|---|---|")
    for b in budgets:
        mine = reps[(args.method, b)]
        for other in args.against:
            ref = reps.get((other, b))
            if ref is None:
                continue
            diffs = [mine[k] - ref[k] for k in sorted(mine) if k in ref]
            mean, ci = mean_ci(diffs)
            mark = " **>0**" if mean - ci > 0 else " **<0**" if mean + ci < 0 else ""
            print(f"| {other} | {b:g} | {mean:+.3f} ± {ci:.3f}{mark} | {len(diffs)} |")


if __name__ == "__main__":
    main()

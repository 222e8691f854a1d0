"""Does ``--proprio-features auto`` leave the stored Meta-World selections as they were?

For every scenario named (default: every built-in ``bench_*.toml`` and the blind scenario
``research/configs/motion_blind.toml``), on the scenario's own pool, budgets and
selection seeds, selects with ``sieve-plus`` and ``sieve`` twice, with the options the
benchmark runner uses (sieve.bench.runner): once with the default features (``auto``) and
once with ``pose`` forced, the features every stored row was measured with. Prints one
row per (scenario, method, budget, seed): whether auto switched to motion, the session
check's score of the pose primitives, and whether the two selections are identical. Where
they are, the stored paired rows stand for the new default unchanged (paired difference 0).

The pool is looked up under ``--work SCENARIO/`` (where ``sieve bench metaworld --out`` or
research/bench_motion_metaworld.py put it); ``--generate`` makes a missing one (minutes
each), otherwise the scenario is listed as not checked::

    OMP_NUM_THREADS=1 python research/bench_auto_features.py --work WORK/motion_runs \\
        --out research/results/auto_features.md
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from sieve.bench.config import BenchConfig, load_bench_config
from sieve.bench.runner import build_pool, pool_path
from sieve.bench.tables import emit_lines as emit
from sieve.configs import __file__ as _configs_init

_METHODS = ("sieve-plus", "sieve")
_BLIND = Path(__file__).parent / "configs" / "motion_blind.toml"


def _scenarios() -> dict[str, str]:
    """Scenario name -> what load_bench_config takes."""
    names = sorted(p.stem[len("bench_") :] for p in Path(_configs_init).parent.glob("bench_*.toml"))
    out = {n: n for n in names if n != "quick"}
    out["motion-blind"] = str(_BLIND)
    return out


def _work_dir(work: Path, config: BenchConfig, name: str) -> Path | None:
    """The folder under ``work`` that holds the pool of ``config`` (``work/name`` first,
    then any other: scenarios that share a pool's settings share the pool), or None."""
    for folder in [work / name, *sorted(p for p in work.iterdir() if p.is_dir())]:
        if (pool_path(config, folder) / "meta" / "info.json").is_file():
            return folder
    return None


def _options(config: BenchConfig, method: str, features: str | None) -> dict[str, Any]:
    """The runner's options of ``method`` (sieve.bench.runner._select), with ``features``."""
    options = dict(config.selection.options.get(method, {}))
    options.setdefault("kmeans", "sklearn")
    options["encoder"] = config.selection.encoder
    if features is not None:
        encoder_options = dict(options.get("encoder_options", {}))
        options["encoder_options"] = {**encoder_options, "features": features}
    return options


def _session_score(run: Any) -> str:
    """The pose run's episode-blocks score, ``nmi/chance`` (or ``-``)."""
    for score in run.extra.get("setup_checks", {}).get("session", []):
        if score["source"] == "episode blocks":
            return f"{score['nmi']:.2f}/{score['chance']:.2f}"
    return "-"


def _check(name: str, config: BenchConfig, pool: Path, say: Any) -> list[list[str]]:
    from sieve.methods.select import select

    rows = []
    for method in _METHODS:
        for budget in config.selection.budgets:
            for seed in config.repeats.selection_seeds:
                t0 = time.perf_counter()
                auto = select(
                    pool, budget, method=method, seed=seed, options=_options(config, method, None)
                )
                pose = select(
                    pool, budget, method=method, seed=seed, options=_options(config, method, "pose")
                )
                switch = auto.run.extra.get("proprio_features")
                same = auto.selected == pose.selected
                rows.append(
                    [
                        name,
                        method,
                        f"{budget:g}",
                        str(seed),
                        "yes" if switch else "no",
                        _session_score(pose.run),
                        "yes"
                        if same
                        else f"no ({len(set(auto.selected) & set(pose.selected))} shared)",
                        str(len(pose.selected)),
                    ]
                )
                seconds = time.perf_counter() - t0
                say(f"{name} {method} {budget:g} seed {seed}: {rows[-1][4:]} ({seconds:.0f} s)")
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--work", type=Path, required=True, help="SCENARIO/pool/... live here")
    p.add_argument("--scenarios", nargs="+", default=None, help="default: all")
    p.add_argument("--generate", action="store_true", help="generate pools that are missing")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    known = _scenarios()
    names = args.scenarios or list(known)
    t0 = time.perf_counter()
    rows: list[list[str]] = []
    missing: list[str] = []
    for name in names:
        config = load_bench_config(known.get(name, name))
        work = _work_dir(args.work, config, name)
        if work is None and not args.generate:
            missing.append(name)
            continue
        pool = build_pool(config, work or args.work / name, print)
        rows += _check(name, config, pool, print)
    lines = [
        "| scenario | method | budget | seed | auto fired? | pose session NMI/chance"
        " | identical? | selected |",
        "|---|---|---|---|---|---|---|---|",
        *("| " + " | ".join(r) + " |" for r in rows),
        "",
        f"{sum(r[6] == 'yes' for r in rows)} of {len(rows)} selections identical,"
        f" auto fired in {sum(r[4] == 'yes' for r in rows)}; {time.perf_counter() - t0:.0f} s.",
    ]
    if missing:
        lines.append(f"Not checked (no pool under --work, not generated): {', '.join(missing)}.")
    command = "OMP_NUM_THREADS=1 python research/bench_auto_features.py --work WORK"
    if args.scenarios:
        command += " --scenarios " + " ".join(args.scenarios)
    lines += ["", f"Command: `{command}{' --generate' if args.generate else ''}`"]
    emit(lines, args.out)
    if args.out is not None:
        args.out.with_suffix(".json").write_text(
            json.dumps({"rows": rows, "missing": missing}, indent=1) + "\n"
        )


if __name__ == "__main__":
    main()

"""Which failed demonstrations the quality guard flags, and which ones a selection keeps.

Reads a ``sieve bench metaworld`` output folder (its ``pool/`` with the hidden labels the
simulator writes, and its ``selections/``) and prints three tables:

1. per hidden kind (clean, failed, slow, ...), how many episodes there are, how many of
   them did not succeed, and how many the guard flags, per reason;
2. the ``end-state`` signal as ``sieve-plus`` computes it (the last state scaled by its
   spread over the whole pool, one distance per episode from its task's median) beside
   ``--end-state task`` (every dimension scaled by its spread *within the task*, the mean
   of those deviations, then the same robust z-score and cutoff). Per kind, how many each
   flags;
3. per selection, the share of each kind it keeps (kept / in the pool).

An analysis after the fact, written before ``--end-state task`` existed, when
`degraded`'s selections turned out to keep more than the budget's share of the failed
demonstrations, which no flag caught (research/results/failed_demos.md).

    python research/analyse_failed_demos.py runs/degraded --cutoff 3
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

import sieve
from sieve.bench.tables import markdown_table
from sieve.stages.episode_quality import end_state_hits, read_quality_signals


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="a `sieve bench metaworld` output folder")
    p.add_argument("--cutoff", type=float, default=3.0)
    args = p.parse_args()
    (pool,) = sorted((args.run / "pool").iterdir())
    labels = pq.read_table(pool / "meta" / "sieve_labels.parquet").to_pandas()
    labels = labels.set_index("episode_index").sort_index()
    episodes = labels.index.to_numpy()
    kind = labels["quality"].to_numpy()
    ok = labels["success"].to_numpy()
    task = np.unique(labels["task"].to_numpy(), return_inverse=True)[1]
    kinds = sorted(set(kind))

    selections = sorted((args.run / "selections").glob("*/episodes.parquet"))
    if not selections:
        raise SystemExit(f"{args.run}: no selections/*/episodes.parquet")
    # the guard's reasons as sieve-plus records them (methods without a guard have none)
    guarded = [s for s in selections if "quality_reason" in pq.read_schema(s).names]
    if not guarded:
        raise SystemExit(f"{args.run}: no selection recorded quality reasons (run sieve-plus)")
    first_path = next((s for s in guarded if s.parent.name.startswith("sieve-plus-b")), guarded[0])
    first = pq.read_table(first_path).to_pandas().set_index("episode_index")
    reasons = first.loc[episodes, "quality_reason"].fillna("").to_numpy()
    reason_names = sorted({r for rs in reasons for r in rs.split(",") if r})
    rows = []
    for k in kinds:
        m = kind == k
        per = Counter(r for rs in reasons[m] for r in rs.split(",") if r)
        flagged = int(sum(bool(rs) for rs in reasons[m]))
        rows.append(
            [k, int(m.sum()), int((~ok[m]).sum()), flagged] + [per[r] for r in reason_names]
        )
    print(f"## {args.run}: the guard's flags ({first_path.parent.name}, scoped by task)\n")
    print(markdown_table(["kind", "episodes", "not successful", "flagged", *reason_names], rows))
    print()

    reader = sieve.open_dataset(pool)
    signals = read_quality_signals(reader, episodes, extended=True).signals
    if signals.last_states is None:
        raise SystemExit(f"{pool}: no observation.state column")
    last = np.asarray(signals.last_states, dtype=np.float64)
    current = end_state_hits(last, task, args.cutoff)
    alternative = end_state_hits(last, task, args.cutoff, "task")
    rows = [
        [
            k,
            int((kind == k).sum()),
            int(current[kind == k].sum()),
            int(alternative[kind == k].sum()),
        ]
        for k in kinds
    ]
    rows.append(["all", len(kind), int(current.sum()), int(alternative.sum())])
    print(f"## end-state at cutoff {args.cutoff:g}: as computed, and scaled within each task\n")
    header = ["kind", "episodes", "flagged as computed", "flagged, scaled within the task"]
    print(markdown_table(header, rows))
    print()

    rows = []
    for path in selections:
        kept = pq.read_table(path).to_pandas().set_index("episode_index").loc[episodes, "selected"]
        kept_np = kept.to_numpy(dtype=bool)
        rows.append(
            [path.parent.name.rsplit("-", 1)[0], int(kept_np.sum())]
            + [f"{kept_np[kind == k].mean():.2f}" for k in kinds]
        )
    print("## share of each kind kept (kept / in the pool)\n")
    print(markdown_table(["selection", "kept", *kinds], rows))
    print()


if __name__ == "__main__":
    main()

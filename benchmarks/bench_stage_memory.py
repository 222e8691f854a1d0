"""Resident memory of `sieve.select` stage by stage: at each stage's start and its peak.

A thread samples the process's resident set size (``/proc/self/statm``, Linux) every 20 ms,
and ``on_stage`` marks where each stage begins. Run it on a dataset that
``benchmarks/bench_select_dataset.py --keep DIR`` wrote, for example

    python benchmarks/bench_stage_memory.py DIR/ds-1000000-per-episode --method sieve \\
        --k-range 2:400

Resident memory counts what the allocators keep after a free, so "start" is what the
process holds, not only what is alive; the peak is what the machine must have.
"""

from __future__ import annotations

import argparse
import threading
import time
from pathlib import Path

_PAGE = 4096


def _rss_gb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * _PAGE / 2**30


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--method", default="sieve")
    ap.add_argument("--budget", type=float, default=0.5)
    ap.add_argument("--k-range", default="2:400", help="MIN:MAX")
    args = ap.parse_args(argv)

    import sieve

    lo, hi = (int(v) for v in args.k_range.split(":"))
    state = {"name": "start-up", "start": _rss_gb(), "peak": _rss_gb(), "t": time.perf_counter()}
    rows: list[tuple[str, float, float, float]] = []
    lock = threading.Lock()

    def sample() -> None:
        while True:
            r = _rss_gb()
            with lock:
                state["peak"] = max(state["peak"], r)
            time.sleep(0.02)

    def on_stage(name: str | None) -> None:
        now, r = time.perf_counter(), _rss_gb()
        with lock:
            rows.append((state["name"], state["start"], max(state["peak"], r), now - state["t"]))
            state.update(name=name, start=r, peak=r, t=now)

    threading.Thread(target=sample, daemon=True).start()
    sieve.select(
        str(args.dataset),
        args.budget,
        method=args.method,
        seed=0,
        on_stage=on_stage,
        options={"k_min": lo, "k_max": hi},
    )
    on_stage(None)
    print(f"{args.dataset} --method {args.method} --budget {args.budget} --k-range {args.k_range}")
    print()
    print("| stage | resident at its start | peak in the stage | seconds |")
    print("|---|---|---|---|")
    for name, start, peak, seconds in rows:
        print(f"| {name} | {start:.2f} GB | {peak:.2f} GB | {seconds:.1f} |")


if __name__ == "__main__":
    main()

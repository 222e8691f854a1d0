"""Scoped allocation (sieve-plus's per-task budget) with many task ids.

BridgeData V2's LeRobot conversion has 22,199 task strings for 50,415 episodes; with
``--scope-text exact`` each is a scope. 0.2 scanned all N episodes once per scope
(O(N x scopes)); 0.3 sorts the episodes by scope once. This prints both on the same data,
and how much of the time is left in the per-scope patterns and greedy (the part still to
vectorise for exact scopes; ``--scope-text auto`` merges tiny scopes first).

    python benchmarks/bench_scoped_allocation.py --episodes 100000 --scopes 50000
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import sieve.stages.scoped_allocation as plus


def reference_positions(scope: np.ndarray) -> list[np.ndarray]:
    """0.2's way: one scan of all episodes per scope."""
    return [np.flatnonzero(scope == sid) for sid in np.unique(scope)]


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--episodes", type=int, default=100_000)
    p.add_argument("--scopes", type=int, default=50_000)
    p.add_argument("--segments", type=int, default=3)
    p.add_argument("--k", type=int, default=40)
    args = p.parse_args()
    rng = np.random.default_rng(0)
    n, s = args.episodes, args.segments
    labels = rng.integers(0, args.k, n * s)
    offsets = np.arange(0, n * s + 1, s, dtype=np.int64)
    episodes = np.arange(n, dtype=np.int64)
    scope = rng.integers(0, args.scopes, n)
    budget = n // 2
    t0 = time.perf_counter()
    out = plus.scoped_allocation(
        labels, offsets, episodes, scope, budget, num_primitives=args.k, min_support=0.05
    )
    new = time.perf_counter() - t0
    t0 = time.perf_counter()
    ref_pos = reference_positions(scope)
    scan = time.perf_counter() - t0
    # the positions the one-pass split gives are the reference's
    order = np.argsort(scope, kind="stable")
    counts = np.bincount(scope)[np.unique(scope)]
    ends = np.cumsum(counts)
    same = all(
        np.array_equal(order[e - c : e], r) for e, c, r in zip(ends, counts, ref_pos, strict=True)
    )
    print(f"episodes {n}, scopes {len(counts)}, budget {budget}")
    print(f"scoped_allocation (0.3, one pass):         {new:8.2f} s")
    print(f"0.2's per-scope scans alone (positions):   {scan:8.2f} s")
    kept = int(sum(row["budget"] for row in out[3]))
    print(f"positions identical: {same}; budget spread over the scopes: {kept}")
    print(
        f"per scope: {1e3 * new / len(counts):.2f} ms in 0.3 (patterns and greedy per scope),"
        f" of which the scan 0.2 added would be {1e3 * scan / len(counts):.3f} ms"
    )


if __name__ == "__main__":
    main()

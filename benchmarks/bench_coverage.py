"""Cost of the coverage order inside buckets (``--within coverage``, part of sieve-plus).

Two layouts of 100K episodes x 3 segments x 256 dims (clustered features: 50 modes):
many small buckets (1,000 of 100, half of each kept) and one big bucket (100K, half
kept, seen through the 1,024-episode client sample). Each is timed for

* the medoid order the paper uses (``rank_within_buckets``), the baseline cost;
* ``coverage_ranks`` (incremental gains);
* a simple reference: the plain greedy that re-scores every candidate against every
  client at each step, on the same candidates; it must pick the same episodes.

Run:  python benchmarks/bench_coverage.py [--out benchmarks/results/coverage.md]
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _out import emit

from sieve.stages.coverage import MAX_CLIENTS, coverage_ranks
from sieve.stages.within_bucket import rank_within_buckets


def _features(n: int, length: int, dim: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    centers = rng.normal(size=(50, length * dim)).astype(np.float32)
    x = centers[rng.integers(50, size=n)] + 0.5 * rng.normal(size=(n, length * dim)).astype(
        np.float32
    )
    return x.reshape(n * length, dim)


def _plain_order(
    z: np.ndarray, offsets: np.ndarray, bucket: np.ndarray, rank: np.ndarray, quota: np.ndarray
) -> np.ndarray:
    """Reference: per bucket, the same candidates, every gain recomputed at every step."""
    picked = np.zeros(bucket.size, dtype=bool)
    order = np.lexsort((rank, bucket))
    starts = np.r_[0, np.flatnonzero(np.diff(bucket[order])) + 1, order.size]
    for a, b in itertools.pairwise(starts):
        members = order[a:b]
        q = int(quota[members[0]])
        if q <= 1 or q >= members.size:
            picked[members[:q]] = True
            continue
        rows = members
        if members.size > MAX_CLIENTS:
            rng = np.random.default_rng([0, int(bucket[members[0]])])
            rows = members[np.sort(rng.choice(members.size, size=MAX_CLIENTS, replace=False))]
        length = int(offsets[rows[0] + 1] - offsets[rows[0]])
        x = z[(offsets[rows][:, None] + np.arange(length)).reshape(-1)].reshape(rows.size, -1)
        u = x.astype(np.float64)
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        sims = u @ u.T + 1.0
        cover = np.zeros(rows.size)
        taken = np.zeros(rows.size, dtype=bool)
        chosen: list[int] = []
        for _ in range(min(q, rows.size)):
            gains = np.round(np.maximum(sims - cover, 0.0).sum(axis=1), 10)
            gains[taken] = -1.0
            best = int(np.argmax(gains))
            chosen.append(best)
            taken[best] = True
            cover = np.maximum(cover, sims[best])
        kept = rows[chosen]
        rest = members[~np.isin(members, kept)]
        picked[np.concatenate([kept, rest])[:q]] = True
    return picked


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = ap.parse_args()
    n, length, dim = 100_000, 3, 256
    z = _features(n, length, dim, seed=0)
    offsets = np.arange(0, n * length + 1, length, dtype=np.int64)
    lines = [
        f"# Coverage order: {n:,} episodes x {length} segments x {dim} dims",
        "",
        "| buckets | medoid order (s) | coverage (s) | plain greedy (s) | plain / coverage |"
        " same picks |",
        "|---|---|---|---|---|---|",
    ]
    for label, bucket in (
        ("1,000 of 100", np.repeat(np.arange(1000, dtype=np.int64), 100)),
        ("1 of 100,000", np.zeros(n, dtype=np.int64)),
    ):
        sizes = np.bincount(bucket)
        quota = (sizes // 2)[bucket]
        t0 = time.perf_counter()
        rank = rank_within_buckets(z, offsets, bucket).rank
        t_medoid = time.perf_counter() - t0
        t0 = time.perf_counter()
        new = coverage_ranks(z, offsets, bucket, rank, quota)
        t_cov = time.perf_counter() - t0
        t0 = time.perf_counter()
        ref = _plain_order(z, offsets, bucket, rank, quota)
        t_ref = time.perf_counter() - t0
        same = bool(np.array_equal(new < quota, ref))
        lines.append(
            f"| {label} | {t_medoid:.2f} | {t_cov:.2f} | {t_ref:.2f} | {t_ref / t_cov:.1f}x"
            f" | {'yes' if same else 'NO'} |"
        )
    lines += [
        "",
        f"Half of each bucket kept; buckets over {MAX_CLIENTS:,} episodes are covered through a"
        f" seeded sample of {MAX_CLIENTS:,}, whose greedy picks come first (the rest of the quota"
        " in medoid order). One process, the machine's BLAS threads.",
    ]
    emit(lines, args.out)


if __name__ == "__main__":
    main()

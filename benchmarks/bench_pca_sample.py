"""The PCA fitted on a sample of segments (``--pca-fit-rows``) against the fit on all of them.

The covariance fit costs n x d^2 multiply-adds: at a million episodes of three 3,072-wide
segments that is most of a selection's time. ``EncodeConfig(pca_fit_rows=N)`` fits the axes
on a seeded sample of N segments and projects every segment on them. This script measures
what that changes, on synthetic wide features built like real ones: 40 "primitives" whose
centres lie in a space with the power-law spectrum of deep features (eigenvalue ~ rank^-1),
episodes made of 1 to 4 segments following 120 composition patterns, and noise around each
centre. For each sample size it prints the fit time, the share of all rows' variance the
axes explain, the largest principal angle to the full fit's top-16 / top-64 axes, the K the
criterion chose, and how many of the selected episodes (budget 0.5, the paper's method)
are the same as with the full fit.

Usage::

    python benchmarks/bench_pca_sample.py [--episodes 100000] [--dims 1024]
        [--fractions 0.2,0.1,0.05] [--out FILE]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from _out import emit


def synthetic(episodes: int, dims: int, seed: int = 0):
    """Segment features of ``episodes`` episodes (a SegmentFeatures), sorted by episode."""
    from sieve.features.table import SegmentFeatures

    rng = np.random.default_rng(seed)
    k, n_patterns = 40, 120
    scales = (np.arange(1, dims + 1) ** -0.5 * 4.0).astype(np.float32)
    centres = rng.standard_normal((k, dims)).astype(np.float32) * scales
    patterns = [rng.integers(0, k, size=int(rng.integers(1, 5))) for _ in range(n_patterns)]
    weights = rng.dirichlet(np.full(n_patterns, 0.5))
    chosen = rng.choice(n_patterns, size=episodes, p=weights)
    lengths = np.array([patterns[p].size for p in chosen])
    labels = np.concatenate([patterns[p] for p in chosen])
    n = int(lengths.sum())
    values = np.empty((n, dims), dtype=np.float32)
    step = 65536
    for a in range(0, n, step):  # noise of the same spectrum, block by block
        b = min(n, a + step)
        noise = rng.standard_normal((b - a, dims), dtype=np.float32) * (0.6 * scales)
        values[a:b] = centres[labels[a:b]] + noise
    episode_index = np.repeat(np.arange(episodes), lengths)
    segment_index = np.concatenate([np.arange(m) for m in lengths])
    return SegmentFeatures(
        episode_index=episode_index.astype(np.int64),
        segment_index=segment_index.astype(np.int64),
        values=values,
    )


def run(features, fit_rows, budget: float):
    from sieve.pipeline.run import SelectConfig, select_from_features

    config = SelectConfig.from_options(
        k_min=2,
        k_max=80,
        k_candidates=20,
        kmeans="sklearn",
        pca_fit_rows=fit_rows,
    )
    t0 = time.perf_counter()
    result = select_from_features(features, budget, config=config)
    return result, time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--episodes", type=int, default=100_000)
    p.add_argument("--dims", type=int, default=1024)
    p.add_argument("--fractions", default="0.2,0.1,0.05")
    p.add_argument("--budget", type=float, default=0.5)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    from scipy.linalg import subspace_angles

    from sieve.stages.reduction import reduce_features

    t0 = time.perf_counter()
    features = synthetic(args.episodes, args.dims)
    n = features.num_segments
    made = time.perf_counter() - t0
    full_pca = reduce_features(features)
    full, full_s = run(features, None, args.budget)
    kept = set(full.selected.tolist())
    lines = [
        f"# PCA fitted on a sample: {args.episodes:,} episodes, {n:,} segments x {args.dims}"
        f" (synthetic, made in {made:.0f} s), budget {args.budget:g}, paper's method",
        "",
        "| fit on | PCA fit s | selection s | explained variance | angle top-16 (deg)"
        " | angle top-64 (deg) | K | selected in common | identical |",
        "|---|---|---|---|---|---|---|---|---|",
        f"| all {n:,} | {full_pca.timings['fit']:.1f} | {full_s:.1f} |"
        f" {full_pca.explained_variance_ratio.sum():.4f} | 0 | 0 | {full.k} | 100% | yes |",
    ]
    for frac in [float(f) for f in args.fractions.split(",") if f]:
        rows = max(256, round(frac * n))
        pca = reduce_features(features, fit_rows=rows)
        angles = [
            float(
                np.degrees(subspace_angles(full_pca.components[:m].T, pca.components[:m].T)).max()
            )
            for m in (16, 64)
        ]
        sampled, seconds = run(features, rows, args.budget)
        common = len(kept & set(sampled.selected.tolist())) / max(1, len(kept))
        same = np.array_equal(np.sort(full.selected), np.sort(sampled.selected))
        lines.append(
            f"| {rows:,} ({frac:.0%}) | {pca.timings['fit']:.1f} | {seconds:.1f} |"
            f" {pca.explained_variance_ratio.sum():.4f} | {angles[0]:.2f} | {angles[1]:.2f} |"
            f" {sampled.k} | {common:.1%} | {'yes' if same else 'no'} |"
        )
    emit(lines, args.out)


if __name__ == "__main__":
    main()

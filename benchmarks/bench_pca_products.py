"""The covariance PCA with float32 block products against float64 products.

``sieve.stages.reduction`` multiplies each block of rows in float32 (about its own mean) and sums
the blocks in float64; ``EncodeConfig(pca_products="float64")`` multiplies in float64. This
script measures what the faster arithmetic costs in accuracy and what it saves in time, on

* synthetic wide features with the spectrum deep features have (eigenvalues falling as a
  power of their rank, exponent ``--alphas``), rows sorted by "task" (8 groups with their
  own means, so the first block sits far from the overall mean, as in a features file
  sorted by episode), 3 segments per episode;
* any features parquet given with ``--features`` (for example one that
  ``bench_pipeline.py --case wide --keep-files`` wrote).

For each input it reports the fit time of both (median of ``--repeats``), the largest
relative error of the kept eigenvalues, the largest principal angle between the two
top-16 / 64 / 256 subspaces, the largest relative error of 3,000 pairwise distances in
``z``, and whether the whole selection (budget 0.5, K search in 2:200) is the same.

Usage::

    python benchmarks/bench_pca_products.py [--rows 30000] [--dims 3072] [--features F ...]
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import numpy as np
from _out import emit


def synthetic(rows: int, dims: int, alpha: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    scales = (np.arange(1, dims + 1) ** (-alpha / 2) * 10.0).astype(np.float32)
    basis, _ = np.linalg.qr(rng.standard_normal((dims, dims)).astype(np.float32))
    task = np.sort(rng.integers(0, 8, size=rows))
    means = rng.standard_normal((8, dims)).astype(np.float32) * scales * 2.0 + 3.0
    x = rng.standard_normal((rows, dims), dtype=np.float32) * scales + means[task]
    return np.asarray(x @ basis.T + 1.0, dtype=np.float32)


def compare(name: str, features, repeats: int) -> dict:
    from scipy.linalg import subspace_angles

    from sieve.pipeline.run import SelectConfig, select_from_features
    from sieve.stages.reduction import reduce_features

    fits: dict[str, list[float]] = {"float32": [], "float64": []}
    results = {}
    for _ in range(repeats):
        for products in fits:
            res = reduce_features(features, products=products)
            fits[products].append(res.timings["fit"])
            results[products] = res
    r32, r64 = results["float32"], results["float64"]
    c = r64.components.shape[0]
    eig_err = np.abs(r32.explained_variance_ratio - r64.explained_variance_ratio)
    eig_err /= np.maximum(r64.explained_variance_ratio, 1e-300)
    angles = {
        k: float(subspace_angles(r32.components[:k].T, r64.components[:k].T).max())
        for k in (16, 64, 256)
        if k <= c
    }
    pairs = np.random.default_rng(1).integers(0, r64.z.shape[0], size=(3000, 2))
    d64 = np.linalg.norm(r64.z[pairs[:, 0]] - r64.z[pairs[:, 1]], axis=1).astype(np.float64)
    d32 = np.linalg.norm(r32.z[pairs[:, 0]] - r32.z[pairs[:, 1]], axis=1).astype(np.float64)
    keep = d64 > 0
    dist_err = float(np.max(np.abs(d32[keep] - d64[keep]) / d64[keep]))
    runs = {}
    for products in ("float32", "float64"):
        cfg = SelectConfig.from_options(
            k_min=2,
            k_max=200,
            k_candidates=20,
            pca_products=products,
        )
        runs[products] = select_from_features(features, 0.5, config=cfg)
    same = np.array_equal(runs["float32"].selected, runs["float64"].selected)
    a, b = set(runs["float32"].selected.tolist()), set(runs["float64"].selected.tolist())
    return {
        "name": name,
        "rows": features.num_segments,
        "dims": features.dim,
        "fit32": statistics.median(fits["float32"]),
        "fit64": statistics.median(fits["float64"]),
        "eig_max": float(eig_err.max()),
        "eig_median": float(np.median(eig_err)),
        "angles": angles,
        "dist": dist_err,
        "same": same,
        "jaccard": len(a & b) / max(1, len(a | b)),
        "k": (runs["float32"].k, runs["float64"].k),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--rows", type=int, default=30000, help="synthetic segments")
    p.add_argument("--dims", type=int, default=3072)
    p.add_argument("--alphas", type=float, nargs="*", default=[1.0, 1.5])
    p.add_argument("--features", type=Path, nargs="*", default=[])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    from threadpoolctl import threadpool_limits

    from sieve.features.stream import StreamedFeatures
    from sieve.features.table import SegmentFeatures

    rows = []
    with threadpool_limits(args.threads):
        for alpha in args.alphas:
            print(f"synthetic alpha {alpha} ...", file=sys.stderr, flush=True)
            x = synthetic(args.rows, args.dims, alpha)
            n_seg = (x.shape[0] // 3) * 3
            ep = np.repeat(np.arange(n_seg // 3, dtype=np.int64), 3)
            seg = np.tile(np.arange(3, dtype=np.int64), n_seg // 3)
            feats = SegmentFeatures.from_arrays(x[:n_seg], ep, seg)
            rows.append(compare(f"power law, exponent {alpha}", feats, args.repeats))
        for path in args.features:
            print(f"{path} ...", file=sys.stderr, flush=True)
            rows.append(compare(path.name, StreamedFeatures.from_parquet(path), args.repeats))
    lines = [
        "# bench_pca_products.py: covariance PCA, float32 block products vs float64",
        f"# command: python benchmarks/bench_pca_products.py {' '.join(argv or sys.argv[1:])}",
        f"# threads {args.threads}; fit = the pass that accumulates the scatter matrix"
        f" (median of {args.repeats}); errors of float32 relative to float64",
        "",
        "| input | segments x dims | fit float64 | fit float32 | speed-up | eigenvalue"
        " rel. error max (median) | max angle top-16 / 64 / 256 (rad) | distance rel. error"
        " max | K (f32, f64) | selection |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ang = " / ".join(f"{r['angles'][k]:.1e}" for k in sorted(r["angles"]))
        sel = "identical" if r["same"] else f"Jaccard {r['jaccard']:.3f}"
        lines.append(
            f"| {r['name']} | {r['rows']:,} x {r['dims']} | {r['fit64']:.2f} s |"
            f" {r['fit32']:.2f} s | {r['fit64'] / r['fit32']:.2f}x |"
            f" {r['eig_max']:.1e} ({r['eig_median']:.1e}) | {ang} | {r['dist']:.1e} |"
            f" {r['k'][0]}, {r['k'][1]} | {sel} |"
        )
    emit(lines, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

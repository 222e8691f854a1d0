"""faiss (k-means++ seeded) against sklearn MiniBatchKMeans on real selection inputs.

For each dataset given (LeRobot directories: the embedded default dataset when none is
given, or the Meta-World pools ``sieve bench metaworld`` writes under ``OUT/pool``), the
script segments and embeds it as ``sieve select`` does (proprio encoder), reduces to 256
dims, and then

1. for every candidate K of the K search, fits both backends with three seeds on all
   segments and reports the mean inertia of each and their ratio (faiss / sklearn);
2. runs the whole selection (K search, final fit, allocation, medoids) with each backend
   and reports K*, wall time and how many selected episodes the two share (Jaccard).

Usage::

    python benchmarks/bench_kmeans_pools.py [DATASET ...] [--out FILE]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from _out import emit


def _pool_inputs(root: Path):
    from sieve.encoders import make_encoder
    from sieve.encoders.embed import embed_segments
    from sieve.io.dispatch import open_dataset
    from sieve.stages.reduction import reduce_features
    from sieve.stages.segmentation import segment_dataset

    reader = open_dataset(root)
    segments = segment_dataset(reader)
    features = embed_segments(reader, segments, make_encoder("proprio"))
    z = reduce_features(features, n_components=256).z
    return reader, features, z


def run_pool(root: Path, seeds: int) -> tuple[list[str], dict]:
    import numpy as np

    from sieve.pipeline.run import SelectConfig, select_from_features
    from sieve.stages.kmeans import fit_kmeans
    from sieve.stages.primitives import PrimitiveConfig, candidate_ks

    _, features, z = _pool_inputs(root)
    ks = candidate_ks(PrimitiveConfig(), int(z.shape[0]))
    lines = [
        "",
        f"### {root} ({features.num_episodes} episodes, {features.num_segments} segments,"
        f" z {z.shape[1]} dims)",
        "",
        "| K | sklearn inertia | faiss inertia | faiss / sklearn | sklearn s | faiss s |",
        "|---|---|---|---|---|---|",
    ]
    ratios = []
    for k in ks:
        inertia = {"sklearn": [], "faiss": []}
        secs = {"sklearn": 0.0, "faiss": 0.0}
        for seed in range(seeds):
            for backend in ("sklearn", "faiss"):
                t0 = time.perf_counter()
                fit = fit_kmeans(z, k, backend=backend, seed=seed)
                secs[backend] += time.perf_counter() - t0
                inertia[backend].append(fit.inertia)
        sk, fa = float(np.mean(inertia["sklearn"])), float(np.mean(inertia["faiss"]))
        ratios.append(fa / sk if sk > 0 else 1.0)
        lines.append(
            f"| {k} | {sk:.4g} | {fa:.4g} | {ratios[-1]:.3f} | {secs['sklearn'] / seeds:.2f} |"
            f" {secs['faiss'] / seeds:.2f} |"
        )
    runs = {}
    for backend in ("sklearn", "faiss"):
        cfg = SelectConfig(primitives=PrimitiveConfig(kmeans=backend), seed=0)
        t0 = time.perf_counter()
        run = select_from_features(features, 0.5, config=cfg)
        runs[backend] = (run, time.perf_counter() - t0)
    a, b = runs["sklearn"][0].selected, runs["faiss"][0].selected
    jaccard = np.intersect1d(a, b).size / max(1, np.union1d(a, b).size)
    lines += [
        "",
        f"Inertia ratio faiss / sklearn over the {len(ks)} candidate K: median"
        f" {np.median(ratios):.3f}, range {min(ratios):.3f}-{max(ratios):.3f} (mean of"
        f" {seeds} seeds each; below 1 means faiss fits tighter).",
        f"Whole selection at budget 0.5: sklearn K* = {runs['sklearn'][0].k}"
        f" ({runs['sklearn'][1]:.1f} s), faiss K* = {runs['faiss'][0].k}"
        f" ({runs['faiss'][1]:.1f} s); selected episodes shared: Jaccard {jaccard:.3f}.",
    ]
    summary = {
        "pool": str(root),
        "median_ratio": float(np.median(ratios)),
        "k_sklearn": runs["sklearn"][0].k,
        "k_faiss": runs["faiss"][0].k,
        "jaccard": float(jaccard),
    }
    return lines, summary


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("datasets", nargs="*", type=Path, help="LeRobot dataset directories")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    from threadpoolctl import threadpool_limits

    from sieve.io.embedded import default_dataset_path

    roots = args.datasets or [default_dataset_path()]
    lines = [
        "# bench_kmeans_pools.py: faiss (k-means++ seeded) vs sklearn MiniBatchKMeans",
        f"# command: python benchmarks/bench_kmeans_pools.py {' '.join(argv or sys.argv[1:])}",
        f"# threads {args.threads}; proprio encoder, PCA to 256, all segments",
    ]
    with threadpool_limits(args.threads):
        for root in roots:
            print(f"pool {root} ...", file=sys.stderr, flush=True)
            more, _ = run_pool(root, args.seeds)
            lines += more
    emit(lines, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

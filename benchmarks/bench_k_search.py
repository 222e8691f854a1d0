"""The bounded K search against the exhaustive 20-candidate grid, and the capped sample's
J and R against the 10% sample's.

1. Agreement: on synthetic pools of 10K-100K episodes, both searches run on the same
   z (the same 10% sample below the cap): K*, best score, their ratio, fits and seconds.
   Two generators: ``clustered`` (``bench_pipeline.make_features``: 60 primitives in
   300 Zipf-weighted triples, 256 dims, used as z) and ``dataset`` (the numeric LeRobot
   v3.0 dataset of ``bench_select_dataset.py``: segmented, proprio encoder, PCA to 256,
   as ``sieve select`` does). The bounded search is forced here (``k_search="bounded"``)
   so that the 10K pool, where ``auto`` keeps the exhaustive grid, is compared too; the
   ``auto`` column says which search the defaults run.
2. Stability: on one large clustered pool, J, R and R per sampled episode at the bounded
   search's candidates, on the 10% sample and on the capped sample (a prefix of the same
   seeded order), and K* on each.

One thread, faiss k-means (``--kmeans auto``). Run:

    python benchmarks/bench_k_search.py --out benchmarks/results/k_search.md
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _out import emit  # noqa: E402
from bench_pipeline import make_features  # noqa: E402
from bench_select_dataset import write_dataset  # noqa: E402

from sieve.stages import primitives  # noqa: E402
from sieve.stages.primitives import PrimitiveConfig, discover_primitives  # noqa: E402


def _dataset_z(n: int, tmp: Path) -> tuple[np.ndarray, np.ndarray]:
    from sieve.encoders import make_encoder
    from sieve.encoders.embed import embed_segments
    from sieve.io.dispatch import open_dataset
    from sieve.stages.reduction import reduce_features
    from sieve.stages.segmentation import segment_dataset

    root = write_dataset(tmp / f"ds-{n}", n, 50, "one-group", max(1, int(n / 3.3)))
    reader = open_dataset(root)
    features = embed_segments(reader, segment_dataset(reader), make_encoder("proprio"))
    z = reduce_features(features, n_components=256).z
    return np.asarray(z), np.asarray(features.episode_index)


def _search(z: np.ndarray, episodes: np.ndarray, mode: str) -> dict:
    t0 = time.perf_counter()
    res = discover_primitives(z, episodes, PrimitiveConfig(k_search=mode), seed=0)
    seconds = time.perf_counter() - t0
    best = max(e["score"] for e in res.k_curve)
    return {"k": res.k, "score": best, "fits": len(res.k_curve), "s": seconds, "res": res}


def agreement(generators: list[str], sizes: list[int], tmp: Path) -> list[str]:
    lines = [
        "| pool | episodes | auto runs | K* exhaustive | K* bounded | score exhaustive |"
        " score bounded | ratio | fits (exh. / bounded) | s exhaustive | s bounded | speed-up |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for gen in generators:
        for n in sizes:
            if gen == "clustered":
                z, episodes = make_features(n)[:2]
            else:
                z, episodes = _dataset_z(n, tmp)
            ex = _search(z, episodes, "exhaustive")
            bo = _search(z, episodes, "bounded")
            n_seg = int(np.isin(episodes, ex["res"].sample_episodes).sum())
            auto = "bounded" if n_seg // 20 > primitives.BOUNDED_MIN_K_MAX else "exhaustive"
            lines.append(
                f"| {gen} | {n:,} | {auto} | {ex['k']} | {bo['k']} | {ex['score']:.4f} |"
                f" {bo['score']:.4f} | {bo['score'] / ex['score']:.4f} |"
                f" {ex['fits']} / {bo['fits']} | {ex['s']:.1f} | {bo['s']:.1f} |"
                f" {ex['s'] / bo['s']:.1f}x |"
            )
            print(lines[-1], flush=True)
            print(f"<!-- bounded curve K: {[int(e['k']) for e in bo['res'].k_curve]} -->")
    return lines


def stability(n: int) -> list[str]:
    z, episodes = make_features(n, dim=64)[:2]
    runs = {}
    cap_before = primitives.BOUNDED_SAMPLE_EPISODES
    for label, cap in (("10%", 10**12), ("capped", cap_before)):
        primitives.BOUNDED_SAMPLE_EPISODES = cap
        t0 = time.perf_counter()
        res = discover_primitives(z, episodes, PrimitiveConfig(k_search="bounded"), seed=0)
        runs[label] = (res, time.perf_counter() - t0)
    primitives.BOUNDED_SAMPLE_EPISODES = cap_before
    full, capped = runs["10%"][0], runs["capped"][0]
    n_full, n_cap = full.sample_episodes.shape[0], capped.sample_episodes.shape[0]
    lines = [
        "",
        f"Stability, clustered pool of {n:,} episodes (64 dims): 10% sample {n_full:,}"
        f" episodes (K* {full.k}, {runs['10%'][1]:.1f} s), capped sample {n_cap:,}"
        f" (K* {capped.k}, {runs['capped'][1]:.1f} s); K values tried by either search:",
        "",
        "| K | J 10% | J capped | R 10% | R capped | R / episodes 10% | R / episodes capped |"
        " score 10% | score capped |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    a = {int(e["k"]): e for e in full.k_curve}
    b = {int(e["k"]): e for e in capped.k_curve}
    for k in sorted(set(a) & set(b)):
        lines.append(
            f"| {k} | {a[k]['J']:.4f} | {b[k]['J']:.4f} | {a[k]['R']:.0f} | {b[k]['R']:.0f} |"
            f" {a[k]['R'] / n_full:.4f} | {b[k]['R'] / n_cap:.4f} | {a[k]['score']:.3f} |"
            f" {b[k]['score']:.3f} |"
        )
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, nargs="+", default=[10_000, 30_000, 100_000])
    p.add_argument("--generators", nargs="+", default=["clustered", "dataset"])
    p.add_argument("--stability-pool", type=int, default=1_000_000, help="0: skip")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    head = [
        f"<!-- python benchmarks/bench_k_search.py --episodes {' '.join(map(str, args.episodes))}"
        f" --generators {' '.join(args.generators)} --stability-pool {args.stability_pool};"
        f" one thread; bounded: cap {primitives.BOUNDED_SAMPLE_EPISODES:,} episodes, ratio"
        f" {primitives.BOUNDED_RATIO}, patience {primitives.BOUNDED_PATIENCE}, refine"
        f" {primitives.BOUNDED_REFINE} -->",
        "",
    ]
    with tempfile.TemporaryDirectory() as tmp:
        lines = head + agreement(args.generators, args.episodes, Path(tmp))
    if args.stability_pool:
        lines += stability(args.stability_pool)
    emit(lines, args.out)


if __name__ == "__main__":
    main()

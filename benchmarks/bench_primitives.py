"""Primitive discovery speed and quality: J criterion, k-means backends, the K search.

Prints markdown tables. Every fast path is compared, in the same run, with a simple
reference implementation:

1. J: the exact fast method (unique sets + shared-subset counting) vs the pairwise
   definition, vectorised with numpy in row blocks (O(n²)), and the pure-Python double
   loop of :func:`sieve.stages.criterion.jaccard_concentration_pairwise` where it is feasible.
2. k-means on N x 256 synthetic clustered features: sklearn MiniBatchKMeans (default,
   the paper's), faiss seeded with k-means++ (``--kmeans faiss``), and plain faiss
   (random init, for reference): wall time, inertia per segment, adjusted Rand vs truth.
3. The whole K search (20 candidates) + final fit via ``discover_primitives``.

Single-threaded (threadpoolctl + faiss.omp_set_num_threads(1)); the machine is shared,
so timings are noisy. Run: ``.venv/bin/python benchmarks/bench_primitives.py``
(``--quick`` for a small smoke run).
"""

from __future__ import annotations

import argparse
import gc
import os
import resource
import sys
import time

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

# Thread limits must be in the environment before numpy/faiss load their pools.
import faiss  # noqa: E402
import numpy as np  # noqa: E402
from sklearn.metrics import adjusted_rand_score  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

from sieve.stages.criterion import (  # noqa: E402
    cluster_sets,
    jaccard_concentration,
    jaccard_concentration_pairwise,
)
from sieve.stages.kmeans import assign_labels, fit_kmeans  # noqa: E402
from sieve.stages.primitives import PrimitiveConfig, discover_primitives  # noqa: E402


def _table(title: str, header: list[str], rows: list[list[object]]) -> None:
    print(f"\n### {title}\n")
    print("| " + " | ".join(header) + " |")
    print("|" + "|".join("---" for _ in header) + "|")
    for row in rows:
        print("| " + " | ".join(str(c) for c in row) + " |")
    sys.stdout.flush()


def _peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2


# ---------------------------------------------------------------------------------
# 1. J


def j_pairwise_numpy(labels: np.ndarray, episodes: np.ndarray, k: int, block: int = 512) -> float:
    """Reference J: all n² Jaccard values, in dense row blocks (the obvious vectorisation)."""
    sets = cluster_sets(labels, episodes)
    n = len(sets)
    x = np.zeros((n, k), dtype=np.float32)
    owner = np.repeat(np.arange(n), sets.sizes)
    x[owner, sets.members] = 1.0
    sizes = sets.sizes.astype(np.float64)
    per = np.empty(n, dtype=np.float64)
    for start in range(0, n, block):
        inter = (x[start : start + block] @ x.T).astype(np.float64)  # exact small ints
        union = sizes[start : start + block, None] + sizes[None, :] - inter
        per[start : start + block] = ((inter / union).sum(axis=1) - 1.0) / (n - 1)
    return float(np.median(per))


def _episode_sets(n: int, k: int, rng: np.random.Generator, max_segments: int):
    """n episodes of 1..max_segments segments; labels skewed like real primitives."""
    n_seg = rng.integers(1, max_segments + 1, size=n)
    episodes = np.repeat(np.arange(n), n_seg)
    popularity = rng.dirichlet(np.full(k, 0.5))
    labels = rng.choice(k, size=episodes.shape[0], p=popularity)
    return labels, episodes


def bench_j(sizes: list[int], python_max: int) -> None:
    rng = np.random.default_rng(0)
    rows: list[list[object]] = []
    for k, max_seg in ((30, 3), (300, 3), (100, 8)):
        for n in sizes:
            labels, episodes = _episode_sets(n, k, rng, max_seg)
            t0 = time.process_time()
            sets = cluster_sets(labels, episodes)
            fast = jaccard_concentration(sets)
            t_fast = time.process_time() - t0
            t_ref = ref = None
            if n <= 60_000:
                t0 = time.process_time()
                ref = j_pairwise_numpy(labels, episodes, k)
                t_ref = time.process_time() - t0
            t_py = py = None
            if n <= python_max:
                fs = sets.as_frozensets()
                t0 = time.process_time()
                py = jaccard_concentration_pairwise(fs)
                t_py = time.process_time() - t0
            diff = max(abs(fast - r) for r in (ref, py) if r is not None) if (ref or py) else None
            rows.append(
                [
                    n,
                    k,
                    f"1-{max_seg}",
                    f"{fast:.6f}",
                    f"{t_fast:.3f}",
                    "-" if t_ref is None else f"{t_ref:.1f}",
                    "-" if t_py is None else f"{t_py:.1f}",
                    "-" if t_ref is None else f"{t_ref / t_fast:.0f}x",
                    "-" if diff is None else f"{diff:.1e}",
                ]
            )
            print(f"  J n={n} K={k}: fast {t_fast:.2f}s ref {t_ref}", file=sys.stderr)
    _table(
        "J criterion: fast exact vs pairwise (CPU seconds, one thread)",
        [
            "episodes",
            "K",
            "segments/ep",
            "J",
            "fast CPU s",
            "pairwise numpy CPU s",
            "pairwise python CPU s",
            "speed-up vs numpy",
            "max abs diff",
        ],
        rows,
    )


# ---------------------------------------------------------------------------------
# 2. k-means backends


def _blobs(n: int, d: int, n_true: int, rng: np.random.Generator, noise: float = 1.0):
    """Gaussian blobs of unequal size; centres spread so that some blobs overlap."""
    centres = rng.normal(size=(n_true, d)).astype(np.float32) * (3.0 / np.sqrt(d) * 4)
    popularity = rng.dirichlet(np.full(n_true, 2.0))
    truth = rng.choice(n_true, size=n, p=popularity)
    x = np.empty((n, d), dtype=np.float32)
    step = 262_144
    for start in range(0, n, step):
        stop = min(start + step, n)
        x[start:stop] = centres[truth[start:stop]] + noise * rng.standard_normal(
            (stop - start, d), dtype=np.float32
        )
    return x, truth


def _plain_faiss(x: np.ndarray, k: int, seed: int) -> tuple[np.ndarray, float]:
    km = faiss.Kmeans(x.shape[1], k, niter=25, seed=seed, verbose=False)
    km.train(x)
    dist, idx = km.index.search(x, 1)
    return idx[:, 0].astype(np.int64), float(dist.sum(dtype=np.float64))


def bench_kmeans(n: int, ks: list[int], n_true: int, backends: list[str]) -> None:
    rng = np.random.default_rng(1)
    t0 = time.perf_counter()
    x, truth = _blobs(n, 256, n_true, rng)
    print(f"  data {x.shape} in {time.perf_counter() - t0:.1f}s", file=sys.stderr)
    rows: list[list[object]] = []
    for k in ks:
        for backend in backends:
            gc.collect()
            t0 = time.perf_counter()
            c0 = time.process_time()
            if backend == "faiss (plain, random init)":
                labels, inertia = _plain_faiss(x, k, seed=0)
            else:
                fit = fit_kmeans(x, k, backend=backend, seed=0)
                labels, inertia = fit.labels, fit.inertia
            wall = time.perf_counter() - t0
            cpu = time.process_time() - c0
            ari = adjusted_rand_score(truth, labels)
            rows.append(
                [
                    f"{n:,}",
                    k,
                    backend,
                    f"{wall:.1f}",
                    f"{cpu:.1f}",
                    f"{inertia / n:.2f}",
                    f"{ari:.3f}",
                    int(np.unique(labels).shape[0]),
                ]
            )
            print(f"  kmeans {backend} k={k}: {wall:.1f}s ari {ari:.3f}", file=sys.stderr)
    # the truth's own inertia, as the quality floor
    centres = np.stack([x[truth == c].mean(axis=0) for c in range(n_true)])
    lab = assign_labels(x, centres)
    diff = x - centres[lab]
    floor = float(np.einsum("nd,nd->", diff, diff, dtype=np.float64)) / n
    _table(
        f"k-means on {n:,} x 256 ({n_true} true clusters; truth's inertia/segment"
        f" {floor:.2f}; one thread)",
        [
            "segments",
            "K",
            "backend",
            "wall s",
            "CPU s",
            "inertia/segment",
            "ARI vs truth",
            "used K",
        ],
        rows,
    )
    del x


# ---------------------------------------------------------------------------------
# 3. K search


def _episodes_with_primitives(n_eps: int, n_true: int, rng: np.random.Generator):
    """Episodes of 3 segments whose primitives follow a few composition patterns."""
    patterns = rng.integers(0, n_true, size=(max(8, n_true // 2), 3))
    which = rng.integers(0, patterns.shape[0], size=n_eps)
    truth = patterns[which].ravel()
    centres = rng.normal(size=(n_true, 256)).astype(np.float32) * 0.75
    x = centres[truth] + rng.standard_normal((truth.shape[0], 256), dtype=np.float32)
    episodes = np.repeat(np.arange(n_eps), 3)
    return x, episodes, truth


def bench_search(n_eps: int, k_max: int | None, backends: list[str], n_true: int) -> None:
    rng = np.random.default_rng(2)
    x, episodes, truth = _episodes_with_primitives(n_eps, n_true, rng)
    rows: list[list[object]] = []
    for backend in backends:
        gc.collect()
        cfg = PrimitiveConfig(k_max=k_max, kmeans=backend)
        t0 = time.perf_counter()
        c0 = time.process_time()
        res = discover_primitives(x, episodes, cfg, seed=0)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0
        ks = [e["k"] for e in res.k_curve]
        rows.append(
            [
                f"{n_eps:,} x 3",
                f"{ks[0]}..{ks[-1]} ({len(ks)})",
                backend,
                f"{res.timings.get('k_search', 0):.1f}",
                f"{res.timings.get('final_fit', 0):.1f}",
                f"{wall:.1f}",
                f"{cpu:.1f}",
                f"{res.timings.get('k_search_criterion', 0):.2f}",
                res.k,
                f"{adjusted_rand_score(truth, res.labels):.3f}",
                f"{_peak_rss_gb():.1f}",
            ]
        )
        best = sorted(res.k_curve, key=lambda e: -e["score"])[:3]
        print(
            f"  search {backend}: {wall:.1f}s K*={res.k}"
            f" top={[(e['k'], round(e['score'], 3)) for e in best]}",
            file=sys.stderr,
        )
    _table(
        f"K search (20 candidates, 10% episode sample) + final fit, {n_true} true primitives"
        " (one thread)",
        [
            "episodes",
            "candidate K",
            "backend",
            "search s",
            "final fit s",
            "total wall s",
            "total CPU s",
            "of which J+R wall s",
            "K*",
            "ARI(final) vs truth",
            "peak RSS GB",
        ],
        rows,
    )


# ---------------------------------------------------------------------------------
# 4. PCA


def bench_pca(n: int, d: int) -> None:
    from sklearn.decomposition import PCA

    from sieve.stages.reduction import reduce_dimensions

    rng = np.random.default_rng(3)
    basis, _ = np.linalg.qr(rng.normal(size=(d, d)))
    scales = np.geomspace(10.0, 0.1, d).astype(np.float32)
    x = np.empty((n, d), dtype=np.float32)
    for start in range(0, n, 262_144):
        stop = min(start + 262_144, n)
        x[start:stop] = (
            rng.standard_normal((stop - start, d), dtype=np.float32) * scales
        ) @ basis.T
    x += 3.0
    rows: list[list[object]] = []
    ref_z = None
    for name in ("sklearn PCA (full SVD, reference)", "covariance (default)", "incremental"):
        gc.collect()
        t0 = time.perf_counter()
        c0 = time.process_time()
        if name.startswith("sklearn"):
            z = PCA(n_components=min(256, d), svd_solver="full").fit_transform(x).astype(np.float32)
        else:
            z = reduce_dimensions(x, incremental=name == "incremental").z
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        if ref_z is None:
            ref_z = z
            err = 0.0
        else:
            signs = np.sign(np.einsum("nc,nc->c", z[:100_000], ref_z[:100_000]))
            err = float(np.abs(z[:, :32] * signs[:32] - ref_z[:, :32]).max())
        rows.append([f"{n:,} x {d}", name, f"{wall:.1f}", f"{cpu:.1f}", f"{err:.1e}"])
        print(f"  pca {name}: {wall:.1f}s", file=sys.stderr)
        del z
    _table(
        "PCA to 256 (one thread)",
        ["segments", "method", "wall s", "CPU s", "max abs diff, first 32 comps vs reference"],
        rows,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
    parser.add_argument("--only", choices=["j", "kmeans", "search", "pca"], default=None)
    parser.add_argument("--kmeans-segments", type=int, default=1_660_000)
    parser.add_argument("--search-episodes", type=int, default=500_000)
    parser.add_argument("--pca-segments", type=int, default=1_000_000)
    args = parser.parse_args()
    faiss.omp_set_num_threads(1)
    print(f"# bench_primitives (one thread, shared 2-core machine; load {os.getloadavg()})")
    with threadpool_limits(limits=1):
        if args.only in (None, "j"):
            sizes = [2_000, 10_000] if args.quick else [10_000, 50_000, 200_000]
            bench_j(sizes, python_max=2_000 if args.quick else 10_000)
        if args.only in (None, "kmeans"):
            n = 50_000 if args.quick else args.kmeans_segments
            bench_kmeans(
                n,
                [100] if args.quick else [100, 300],
                n_true=300,
                backends=["sklearn", "faiss", "faiss (plain, random init)"],
            )
        if args.only in (None, "pca"):
            bench_pca(20_000 if args.quick else args.pca_segments, 512)
        if args.only in (None, "search"):
            n_eps = 20_000 if args.quick else args.search_episodes
            bench_search(n_eps, k_max=400, backends=["faiss", "sklearn"], n_true=30)
            # the default k_max (sampled segments // 20), at a smaller scale
            bench_search(
                5_000 if args.quick else 50_000,
                k_max=None,
                backends=["faiss", "sklearn"],
                n_true=30,
            )


if __name__ == "__main__":
    main()

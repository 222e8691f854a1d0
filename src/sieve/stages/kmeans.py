"""K-means backends for primitive discovery.

* ``"auto"`` (default): ``"faiss"`` when faiss is installed (``pip install
  'sieve-vla[fast]'``), else ``"sklearn"``. The backend used is recorded in
  ``selection.json`` (its ``kmeans`` key).
* ``"sklearn"`` (the paper's choice; ``--kmeans sklearn``):
  :class:`sklearn.cluster.MiniBatchKMeans` with k-means++ initialisation.
* ``"faiss"``: faiss' Lloyd k-means, seeded with greedy k-means++
  (:func:`kmeans_plusplus_seeds`, float32 BLAS) on a sample of about 32 points per
  cluster. Plain faiss (random initialisation) clusters noticeably worse; the k-means++
  seeding matches sklearn's inertia at 3-7x less time on large inputs
  (``benchmarks/bench_primitives.py``; on the Meta-World pools,
  ``benchmarks/bench_kmeans_pools.py``). Small fits train on one thread
  (:data:`FAISS_SERIAL_TRAIN_WORK`).

Both honour thread limits set with :mod:`threadpoolctl` (faiss: the smallest OpenMP
limit in force is passed to ``faiss.omp_set_num_threads`` for the call).
"""

from __future__ import annotations

import logging
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from sieve._deps import require
from sieve.errors import ConfigError, FeaturesError
from sieve.stages.configs import KMEANS_BACKENDS

__all__ = [
    "KMEANS_BACKENDS",
    "KMeansFit",
    "assign_labels",
    "fit_kmeans",
    "kmeans_plusplus_seeds",
    "resolve_backend",
]

logger = logging.getLogger(__name__)


def resolve_backend(backend: str) -> str:
    """The backend ``backend`` stands for: ``"auto"`` is faiss when it is installed."""
    if backend not in KMEANS_BACKENDS:
        raise ConfigError(f"kmeans must be one of {KMEANS_BACKENDS}, got {backend!r}")
    if backend != "auto":
        return backend
    import importlib.util

    return "faiss" if importlib.util.find_spec("faiss") is not None else "sklearn"


#: faiss trains on at most this many points per centroid (faiss' own default).
FAISS_MAX_POINTS_PER_CENTROID = 256
#: k-means++ seeding for faiss runs on this many points per centroid.
FAISS_SEED_POINTS_PER_CENTROID = 32
FAISS_NITER = 25
#: A faiss fit whose training does fewer multiply-adds than this (iterations x training
#: points x k x d) trains on one thread: on 2 cores one thread was 1.1-2.5x faster below
#: it, and two threads 1.5x faster at 25 x 51,200 x 200 x 256 (``docs/scale.md``).
FAISS_SERIAL_TRAIN_WORK = 10**10


@dataclass(frozen=True)
class KMeansFit:
    """A fitted clustering of ``n`` points."""

    labels: np.ndarray  # (n,) int64 nearest centre of every point
    centers: np.ndarray  # (k, d) float32
    inertia: float  # sum of squared distances of every point to its centre
    backend: str

    @property
    def n_distinct(self) -> int:
        """How many clusters received at least one point."""
        return int(np.unique(self.labels).shape[0])


def _check(x: np.ndarray, k: int, backend: str, batch_size: int) -> np.ndarray:
    if backend not in KMEANS_BACKENDS:
        raise ConfigError(f"kmeans must be one of {KMEANS_BACKENDS}, got {backend!r}")
    if not isinstance(k, int | np.integer) or k < 1:
        raise ConfigError(f"k must be a positive integer, got {k!r}")
    if batch_size < 1:
        raise ConfigError(f"batch_size must be >= 1, got {batch_size}")
    x = np.asarray(x)
    if x.ndim != 2 or x.shape[0] == 0 or x.shape[1] == 0:
        raise ConfigError(f"k-means needs a non-empty (n, d) array, got shape {x.shape}")
    if k > x.shape[0]:
        raise ConfigError(
            f"k={k} is larger than the number of points ({x.shape[0]}): choose k <= {x.shape[0]}"
        )
    return np.ascontiguousarray(x, dtype=np.float32)


def _openmp_limit() -> int | None:
    """The smallest OpenMP thread limit threadpoolctl sees, or None when it sees none."""
    from threadpoolctl import threadpool_info

    limits = [int(i["num_threads"]) for i in threadpool_info() if i.get("user_api") == "openmp"]
    return min(limits) if limits else None


@contextmanager
def _faiss_threads(faiss: Any, *, serial: bool = False) -> Iterator[None]:
    """faiss' OpenMP threads inside the block: the threadpoolctl limit, or one (``serial``)."""
    limit = 1 if serial else _openmp_limit()
    before = int(faiss.omp_get_max_threads())
    if limit is not None and limit < before:
        faiss.omp_set_num_threads(limit)
    try:
        yield
    finally:
        faiss.omp_set_num_threads(before)


def _fit_sklearn(x: np.ndarray, k: int, *, seed: int, batch_size: int) -> KMeansFit:
    from sklearn.cluster import MiniBatchKMeans
    from sklearn.exceptions import ConvergenceWarning

    model = MiniBatchKMeans(n_clusters=k, batch_size=batch_size, random_state=seed, n_init="auto")
    with warnings.catch_warnings():
        # sklearn warns about fewer distinct clusters than k; the caller reports that
        # itself (DegenerateClusteringWarning), once, with the context it has.
        warnings.simplefilter("ignore", ConvergenceWarning)
        warnings.simplefilter("ignore", RuntimeWarning)
        model.fit(x)
    labels = np.asarray(model.labels_, dtype=np.int64)
    return KMeansFit(
        labels=labels,
        centers=np.asarray(model.cluster_centers_, dtype=np.float32),
        inertia=float(model.inertia_),
        backend="sklearn",
    )


def kmeans_plusplus_seeds(x: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Greedy k-means++ (Arthur & Vassilvitskii, 2007): the row indices of ``k`` seeds.

    The first seed is uniform; each next one is the best of ``2 + ln k`` candidates drawn
    with probability proportional to the squared distance to the nearest seed so far
    ("best": the smallest total squared distance afterwards), the variant scikit-learn's
    ``kmeans_plusplus`` uses. Dot products run in float32 BLAS (rows ``@`` candidates),
    distances and potentials in float64; the rows are never copied to float64.
    """
    x = np.ascontiguousarray(x, dtype=np.float32)
    n = x.shape[0]
    k = int(k)
    trials = 2 + int(np.log(k))
    norm2 = np.einsum("ij,ij->i", x, x, dtype=np.float64)
    seeds = np.empty(k, dtype=np.int64)
    seeds[0] = int(rng.integers(n))

    def sq_dist(rows: np.ndarray) -> np.ndarray:  # (len(rows), n) float64
        dots = (x[rows] @ x.T).astype(np.float64)
        out: np.ndarray = norm2[rows][:, None] + norm2[None, :] - 2.0 * dots
        np.maximum(out, 0.0, out=out)
        return out

    closest = sq_dist(seeds[:1])[0]
    potential = float(closest.sum())
    for c in range(1, k):
        if potential <= 0.0:  # every point coincides with a seed: any distinct row will do
            cand = rng.integers(n, size=trials)
        else:
            cum = np.cumsum(closest)
            cand = np.searchsorted(cum, rng.random(trials) * cum[-1], side="right")
            cand = np.minimum(cand, n - 1)
        dist = np.minimum(sq_dist(cand), closest[None, :])
        totals = dist.sum(axis=1)
        best = int(np.argmin(totals))
        seeds[c] = cand[best]
        closest = dist[best]
        potential = float(totals[best])
    return seeds


def _fit_faiss(x: np.ndarray, k: int, *, seed: int) -> KMeansFit:
    faiss = require("faiss", extra="fast", purpose="--kmeans faiss")

    rng = np.random.default_rng(seed)
    n, d = x.shape
    n_seed = min(n, max(k, FAISS_SEED_POINTS_PER_CENTROID * k))
    seed_idx = np.sort(rng.choice(n, size=n_seed, replace=False)) if n_seed < n else None
    seed_points = x if seed_idx is None else x[seed_idx]
    init = seed_points[kmeans_plusplus_seeds(seed_points, k, rng)]
    km = faiss.Kmeans(
        d,
        k,
        niter=FAISS_NITER,
        seed=int(rng.integers(2**31 - 1)),
        max_points_per_centroid=FAISS_MAX_POINTS_PER_CENTROID,
        min_points_per_centroid=1,  # small samples are fine; silences faiss warnings
        verbose=False,
    )
    train_work = FAISS_NITER * min(n, FAISS_MAX_POINTS_PER_CENTROID * k) * k * d
    try:
        # small fits train faster on one thread (OpenMP start-up and idle spinning cost
        # more than the work they share); the search over all n points uses the limit
        with _faiss_threads(faiss, serial=train_work < FAISS_SERIAL_TRAIN_WORK):
            km.train(x, init_centroids=np.ascontiguousarray(init, dtype=np.float32))
        with _faiss_threads(faiss):
            dist, idx = km.index.search(x, 1)
    except RuntimeError as exc:  # faiss reports failed assertions as RuntimeError
        first = str(exc).strip().splitlines()[0][-200:] if str(exc).strip() else ""
        raise FeaturesError(
            f"faiss k-means failed on these features ({first}); check them for extreme"
            " values, or use --kmeans sklearn"
        ) from exc
    return KMeansFit(
        labels=idx[:, 0].astype(np.int64),
        centers=np.asarray(km.centroids, dtype=np.float32),
        inertia=float(dist[:, 0].astype(np.float64).sum()),
        backend="faiss",
    )


def _check_magnitude(x: np.ndarray) -> None:
    """Refuse points whose squared distances overflow float32 (faiss computes in float32
    and fails with an assertion on the resulting inf)."""
    top = max(float(x.max()), -float(x.min())) if x.size else 0.0  # no |x| temporary
    if top * top * x.shape[1] * 4.0 > float(np.finfo(np.float32).max):
        raise FeaturesError(
            f"the reduced features reach magnitude {top:.3g}: their squared distances overflow"
            " float32, so k-means cannot compare them. The segment features hold extreme"
            " values (a corrupt or unscaled file?); check them, or use --kmeans sklearn"
        )


def fit_kmeans(
    x: np.ndarray, k: int, *, backend: str = "auto", seed: int = 0, batch_size: int = 4096
) -> KMeansFit:
    """Cluster the rows of ``x`` into ``k`` clusters; same inputs, backend and seed, same
    labels.

    ``backend``: see the module docstring. ``batch_size`` is MiniBatchKMeans' mini-batch
    (ignored by faiss).
    """
    x = _check(x, k, backend, batch_size)
    _check_magnitude(x)
    backend = resolve_backend(backend)
    k = int(k)
    logger.debug("k-means (%s): %d points x %d dims, k=%d", backend, *x.shape, k)
    if backend == "sklearn":
        return _fit_sklearn(x, k, seed=seed, batch_size=batch_size)
    return _fit_faiss(x, k, seed=seed)


def assign_labels(x: np.ndarray, centers: np.ndarray, *, chunk: int = 65536) -> np.ndarray:
    """Nearest centre (squared Euclidean) of every row of ``x``, in chunks, (n,) int64."""
    x = np.asarray(x, dtype=np.float32)
    c = np.asarray(centers, dtype=np.float32)
    c_sq = np.einsum("kd,kd->k", c, c)
    out = np.empty(x.shape[0], dtype=np.int64)
    for start in range(0, x.shape[0], chunk):
        block = x[start : start + chunk]
        out[start : start + chunk] = np.argmin(c_sq[None, :] - 2.0 * (block @ c.T), axis=1)
    return out

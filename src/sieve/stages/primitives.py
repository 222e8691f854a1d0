"""Primitive discovery: choose K with the paper's criterion, then cluster every segment.

docs/method.md, section 3. On a seeded sample of the episodes (``k_sample``, default 10%, grown
until it holds enough segments for the largest candidate K), every candidate K is fitted
with k-means; each sampled episode becomes the set of clusters its segments cover, and
``score(K) = (1 - J) * log(R)`` (see :mod:`sieve.stages.criterion`). ``K* = argmax score``
(ties: the smaller K). K-means with K* is then refitted on ALL segments, and every
segment's cluster id is its primitive.

With a fixed ``k`` the search is skipped; the curve then has the one entry for that k,
with J and R measured on the sampled episodes' labels from the final fit.
"""

from __future__ import annotations

import logging
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sieve.errors import ConfigError, FeaturesError
from sieve.stages.criterion import (
    cluster_reach,
    cluster_sets,
    criterion_score,
    jaccard_concentration,
)
from sieve.stages.kmeans import KMEANS_BACKENDS, KMeansFit, fit_kmeans, resolve_backend

__all__ = [
    "DegenerateClusteringWarning",
    "PrimitiveConfig",
    "PrimitiveResult",
    "candidate_ks",
    "discover_primitives",
    "sample_episodes",
]

logger = logging.getLogger(__name__)

_CHECK_CHUNK = 65536
_LARGE_DEFAULT_K_MAX = 2000  # above this the default K range gets a warning


class DegenerateClusteringWarning(UserWarning):
    """The clustering found fewer distinct clusters than K (a valid but degenerate result)."""


@dataclass
class PrimitiveConfig:
    """How primitives are discovered (``sieve select --k/--k-range/--k-candidates/...``)."""

    k: int | None = None  # fixed number of primitives K; skips the K search
    k_min: int = 2  # smallest candidate K of the search
    k_max: int | None = None  # largest candidate K (default: sampled segments // 20)
    k_candidates: int = 20  # how many K values, spread uniformly over [k_min, k_max]
    k_list: tuple[int, ...] | None = None  # explicit candidate K values (overrides the range)
    k_sample: float = 0.1  # fraction of episodes sampled for the K search
    # ... but at least this many episodes (all of them when there are fewer). The paper
    # samples 10% of datasets with >= 50K episodes; on a small dataset 10% is a handful of
    # episodes and leaves no K range to search (k_max = sampled segments // 20). At the
    # paper's scale the floor changes nothing. 0 disables it.
    k_sample_min: int = 1000
    # "auto" (faiss when installed, else sklearn), "sklearn" (MiniBatchKMeans, the paper's)
    # or "faiss" (Lloyd seeded with k-means++: the same inertia, 3-7x faster at scale)
    kmeans: str = "auto"
    batch_size: int = 4096  # MiniBatchKMeans mini-batch size

    def __post_init__(self) -> None:
        def _int(name: str, value: object) -> None:
            if isinstance(value, bool) or not isinstance(value, int | np.integer):
                raise ConfigError(f"{name} must be an integer, got {value!r}")

        if self.k is not None:
            _int("k", self.k)
            if self.k < 1:
                raise ConfigError(f"k must be >= 1, got {self.k}")
            if self.k_list is not None:
                raise ConfigError(
                    f"set either k (fixed, got {self.k}) or k_list (search, got"
                    f" {self.k_list!r}), not both"
                )
        _int("k_min", self.k_min)
        if self.k_min < 2:
            raise ConfigError(f"k_min must be >= 2, got {self.k_min}")
        if self.k_max is not None:
            _int("k_max", self.k_max)
            if self.k_max < self.k_min:
                raise ConfigError(f"k_max must be >= k_min ({self.k_min}), got {self.k_max}")
        _int("k_candidates", self.k_candidates)
        if self.k_candidates < 1:
            raise ConfigError(f"k_candidates must be >= 1, got {self.k_candidates}")
        if self.k_list is not None:
            ks = tuple(self.k_list)
            if not ks:
                raise ConfigError("k_list must name at least one K, got an empty list")
            for value in ks:
                _int("k_list entries", value)
                if value < 2:
                    raise ConfigError(f"k_list entries must be >= 2, got {value} in {ks!r}")
            self.k_list = tuple(sorted({int(v) for v in ks}))
        if isinstance(self.k_sample, bool) or not isinstance(self.k_sample, int | float):
            raise ConfigError(f"k_sample must be a number in (0, 1], got {self.k_sample!r}")
        if not (0.0 < float(self.k_sample) <= 1.0):
            raise ConfigError(f"k_sample must be in (0, 1], got {self.k_sample!r}")
        _int("k_sample_min", self.k_sample_min)
        if self.k_sample_min < 0:
            raise ConfigError(f"k_sample_min must be >= 0, got {self.k_sample_min}")
        if self.kmeans not in KMEANS_BACKENDS:
            raise ConfigError(f"kmeans must be one of {KMEANS_BACKENDS}, got {self.kmeans!r}")
        _int("batch_size", self.batch_size)
        if self.batch_size < 1:
            raise ConfigError(f"batch_size must be >= 1, got {self.batch_size}")


@dataclass
class PrimitiveResult:
    """The discovered primitives and the K curve that chose them."""

    labels: np.ndarray  # (n_segments,) int64 primitive id of every segment
    k: int  # K*
    k_curve: list[dict[str, float]]  # [{"k", "J", "R", "score"}] in increasing k
    centers: np.ndarray  # (k, d) float32 cluster centres in z space
    sample_episodes: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    timings: dict[str, float] = field(default_factory=dict)  # seconds per stage


def _stage_seed(seed: int, *stage: int) -> int:
    """A 31-bit seed for one stage (e.g. one K), derived from the user's seed."""
    rng = np.random.default_rng([seed & 0xFFFFFFFF, *stage])
    return int(rng.integers(2**31 - 1))


def candidate_ks(config: PrimitiveConfig, n_sample_segments: int) -> list[int]:
    """The K values the search evaluates, increasing and distinct."""
    if config.k_list is not None:
        return list(config.k_list)
    k_max = config.k_max if config.k_max is not None else n_sample_segments // 20
    if k_max < config.k_min:
        logger.info(
            "default k_max (%d sampled segments // 20 = %d) is below k_min=%d: searching K=%d only",
            n_sample_segments,
            k_max,
            config.k_min,
            config.k_min,
        )
        k_max = config.k_min
    elif config.k_max is None and k_max > _LARGE_DEFAULT_K_MAX:
        logger.warning(
            "the default k_max (%d sampled segments // 20 = %d) makes the K search slow"
            " (its cost grows with K x segments); pass --k-range MIN:MAX (e.g. 2:400) to bound it",
            n_sample_segments,
            k_max,
        )
    grid = np.round(np.linspace(config.k_min, k_max, config.k_candidates)).astype(np.int64)
    return sorted({int(v) for v in grid})


def sample_episodes(
    episode_ids: np.ndarray,
    segments_per_episode: np.ndarray,
    *,
    fraction: float,
    min_segments: int,
    seed: int,
    min_episodes: int = 0,
) -> np.ndarray:
    """Seeded sample of ``ceil(fraction * n)`` episodes (at least ``min_episodes`` and at
    least 2, capped at n), grown in the same random order until it holds
    ``min_segments`` segments. Sorted ids."""
    n = episode_ids.shape[0]
    rng = np.random.default_rng(_stage_seed(seed, 1))
    order = rng.permutation(n)
    want = min(n, max(math.ceil(fraction * n - 1e-9), 2, min_episodes))
    cum = np.cumsum(segments_per_episode[order])
    if cum[-1] < min_segments:
        raise ConfigError(
            f"K={min_segments} is larger than the number of segments ({int(cum[-1])}):"
            f" choose K <= {int(cum[-1])}"
        )
    enough = int(np.searchsorted(cum, min_segments)) + 1
    take = max(want, enough)
    return np.sort(episode_ids[order[:take]])


def _k_flags(config: PrimitiveConfig, n_seg: int) -> str:
    """The flags (and Python options) that bring K within ``n_seg`` segments."""
    if config.k is not None or n_seg < 2:  # a search needs K >= 2: only a fixed K fits
        return f"--k {n_seg} (k={n_seg} in Python)"
    return (
        f"--k-range {min(config.k_min, n_seg)}:{n_seg} or --k {n_seg}"
        f" (k_max={n_seg} or k={n_seg} in Python)"
    )


def _warn_degenerate(fit: KMeansFit, k: int, where: str) -> None:
    if fit.n_distinct < k:
        warnings.warn(
            f"k-means {where} found only {fit.n_distinct} distinct clusters for K={k}"
            " (duplicate or too few distinct segment features); primitive ids are not"
            " contiguous. Choose a smaller K.",
            DegenerateClusteringWarning,
            stacklevel=3,
        )


def _curve_entry(labels: np.ndarray, episodes: np.ndarray, k: int) -> dict[str, float]:
    sets = cluster_sets(labels, episodes)
    j = jaccard_concentration(sets)
    r = cluster_reach(sets, k)
    return {"k": int(k), "J": float(j), "R": float(r), "score": float(criterion_score(j, r))}


@dataclass(frozen=True)
class _KSample:
    """The seeded sample of episodes the K search (and a fixed K's curve) is measured on."""

    episodes: np.ndarray  # sorted ids of the sampled episodes
    in_sample: np.ndarray  # (n_segments,) bool: the segment's episode is sampled
    z: np.ndarray  # the sampled segments' rows of z
    episode_of_segment: np.ndarray  # the sampled segments' episode ids


def _checked_inputs(z: np.ndarray, episode_of_segment: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``z`` as contiguous float32 and the episode ids as int64, after checking their
    shapes, the ids' dtype and that every value of ``z`` is finite."""
    z = np.asarray(z)
    episodes = np.asarray(episode_of_segment)
    if z.ndim != 2 or z.shape[0] == 0 or z.shape[1] == 0:
        raise FeaturesError(f"z must be a non-empty (segments, dims) array, got shape {z.shape}")
    if episodes.ndim != 1 or episodes.shape[0] != z.shape[0]:
        raise FeaturesError(
            f"episode_of_segment must have one entry per row of z ({z.shape[0]}), got shape"
            f" {episodes.shape}"
        )
    if not np.issubdtype(episodes.dtype, np.integer):
        raise FeaturesError(f"episode_of_segment must be integers, got dtype {episodes.dtype}")
    for start in range(0, z.shape[0], _CHECK_CHUNK):  # chunked: no (n, d) temporary
        bad = ~np.isfinite(z[start : start + _CHECK_CHUNK])
        if bad.any():
            row = start + int(np.argwhere(bad)[0][0])
            raise FeaturesError(f"z row {row} contains NaN or inf")
    return np.ascontiguousarray(z, dtype=np.float32), episodes.astype(np.int64, copy=False)


def _draw_k_sample(
    z: np.ndarray,
    episodes: np.ndarray,
    config: PrimitiveConfig,
    *,
    seed: int,
    timings: dict[str, float],
) -> _KSample:
    """The episodes sampled for the K search (:func:`sample_episodes`, with enough
    segments for the largest K), after checking that K fits the segments; records the
    ``"sample"`` time in ``timings``."""
    n_seg = z.shape[0]
    ep_ids, seg_counts = np.unique(episodes, return_counts=True)
    largest = (
        config.k
        if config.k is not None
        else max(config.k_min, config.k_max or 0, max(config.k_list or (0,)))
    )
    if largest > n_seg:
        raise ConfigError(
            f"K={largest} is larger than the number of segments ({n_seg}): choose K <= {n_seg}"
            f" with {_k_flags(config, n_seg)}"
        )
    t0 = time.perf_counter()
    sample = sample_episodes(
        ep_ids,
        seg_counts,
        fraction=config.k_sample,
        min_segments=largest,
        seed=seed,
        min_episodes=config.k_sample_min,
    )
    in_sample = np.isin(episodes, sample)
    drawn = _KSample(
        episodes=sample, in_sample=in_sample, z=z[in_sample], episode_of_segment=episodes[in_sample]
    )
    timings["sample"] = time.perf_counter() - t0
    return drawn


def _search_k(
    sample: _KSample,
    config: PrimitiveConfig,
    *,
    backend: str,
    seed: int,
    progress: Callable[[int, int], None] | None,
    timings: dict[str, float],
) -> tuple[int, list[dict[str, float]]]:
    """K* and the K curve: k-means with every candidate K on the sample, scored by the
    criterion (ties: the smaller K). Records the search times in ``timings``; calls
    ``progress(done, candidates + 1)`` after every fit."""
    ks = candidate_ks(config, int(sample.z.shape[0]))
    total_fits = len(ks) + 1
    logger.info(
        "K search: %d candidates in [%d, %d] on %d episodes / %d segments (%s)",
        len(ks),
        ks[0],
        ks[-1],
        sample.episodes.shape[0],
        sample.z.shape[0],
        backend,
    )
    curve: list[dict[str, float]] = []
    t0 = time.perf_counter()
    t_criterion = 0.0
    for done, k in enumerate(ks, start=1):
        fit = fit_kmeans(
            sample.z,
            k,
            backend=backend,
            seed=_stage_seed(seed, 2, k),
            batch_size=config.batch_size,
        )
        if fit.n_distinct < k:
            logger.info("K=%d: only %d distinct clusters on the sample", k, fit.n_distinct)
        t1 = time.perf_counter()
        entry = _curve_entry(fit.labels, sample.episode_of_segment, k)
        t_criterion += time.perf_counter() - t1
        logger.debug("K=%d J=%.4f R=%.1f score=%.4f", k, entry["J"], entry["R"], entry["score"])
        curve.append(entry)
        if progress is not None:
            progress(done, total_fits)
    timings["k_search"] = time.perf_counter() - t0
    timings["k_search_criterion"] = t_criterion
    best = max(curve, key=lambda e: (e["score"], -e["k"]))  # ties -> smaller K
    k_star = int(best["k"])
    logger.info("K* = %d (score %.4f)", k_star, best["score"])
    return k_star, curve


def discover_primitives(
    z: np.ndarray,
    episode_of_segment: np.ndarray,
    config: PrimitiveConfig,
    *,
    seed: int,
    progress: Callable[[int, int], None] | None = None,
) -> PrimitiveResult:
    """Choose K (unless fixed) and assign every segment of ``z`` to a primitive.

    ``z``: (n_segments, d) reduced features; ``episode_of_segment``: (n_segments,) the
    episode id of each row. ``progress(done, total)`` is called after every k-means fit.
    Same inputs and seed give identical labels.
    """
    backend = resolve_backend(config.kmeans)  # auto: faiss when installed
    z, episodes = _checked_inputs(z, episode_of_segment)
    timings: dict[str, float] = {}
    sample = _draw_k_sample(z, episodes, config, seed=seed, timings=timings)

    curve: list[dict[str, float]] = []
    if config.k is not None:
        k_star = int(config.k)
        total_fits = 1
    else:
        k_star, curve = _search_k(
            sample, config, backend=backend, seed=seed, progress=progress, timings=timings
        )
        total_fits = len(curve) + 1

    t0 = time.perf_counter()
    final = fit_kmeans(
        z,
        k_star,
        backend=backend,
        seed=_stage_seed(seed, 3, k_star),
        batch_size=config.batch_size,
    )
    timings["final_fit"] = time.perf_counter() - t0
    _warn_degenerate(final, k_star, "on all segments")
    if config.k is not None:
        curve = [_curve_entry(final.labels[sample.in_sample], sample.episode_of_segment, k_star)]
    if progress is not None:
        progress(total_fits, total_fits)
    return PrimitiveResult(
        labels=final.labels,
        k=k_star,
        k_curve=curve,
        centers=final.centers,
        sample_episodes=sample.episodes,
        timings=timings,
    )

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
from sieve.stages.configs import PrimitiveConfig
from sieve.stages.criterion import (
    cluster_reach,
    cluster_sets,
    criterion_score,
    jaccard_concentration,
)
from sieve.stages.kmeans import KMeansFit, fit_kmeans, resolve_backend

__all__ = [
    "BOUNDED_MIN_K_MAX",
    "BOUNDED_SAMPLE_EPISODES",
    "DegenerateClusteringWarning",
    "PrimitiveConfig",
    "PrimitiveResult",
    "bounded_candidates",
    "candidate_ks",
    "discover_primitives",
    "sample_episodes",
]

logger = logging.getLogger(__name__)

_CHECK_CHUNK = 65536
_LARGE_DEFAULT_K_MAX = 2000  # above this an exhaustive default K range gets a warning
DEFAULT_K_CANDIDATES = 20  # the exhaustive grid's size when k_candidates is None
#: ``k_search="auto"`` runs the bounded search where the default k_max (sampled segments
#: // 20) is larger than this; below it the exhaustive 20-candidate grid runs unchanged.
BOUNDED_MIN_K_MAX = 400
#: The bounded search samples at most this many episodes (a prefix of the same seeded
#: order as the 10% sample, so a subset of it).
BOUNDED_SAMPLE_EPISODES = 25_000
#: Coarse candidates are spaced by this factor, from k_min up.
BOUNDED_RATIO = 1.5
#: The coarse pass stops after this many candidates in a row below the best score.
BOUNDED_PATIENCE = 4
#: The refinement tries up to this many K values between the best coarse K's neighbours.
BOUNDED_REFINE = 6


class DegenerateClusteringWarning(UserWarning):
    """The clustering found fewer distinct clusters than K (a valid but degenerate result)."""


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
    n_grid = config.k_candidates if config.k_candidates is not None else DEFAULT_K_CANDIDATES
    grid = np.round(np.linspace(config.k_min, k_max, n_grid)).astype(np.int64)
    return sorted({int(v) for v in grid})


def sample_episodes(
    episode_ids: np.ndarray,
    segments_per_episode: np.ndarray,
    *,
    fraction: float,
    min_segments: int,
    seed: int,
    min_episodes: int = 0,
    max_episodes: int | None = None,
) -> np.ndarray:
    """Seeded sample of ``ceil(fraction * n)`` episodes (at least ``min_episodes`` and at
    least 2, at most ``max_episodes`` when given, capped at n), grown in the same random
    order until it holds ``min_segments`` segments. Sorted ids. A capped sample is a
    prefix of the same random order, so a subset of the uncapped one."""
    n = episode_ids.shape[0]
    rng = np.random.default_rng(_stage_seed(seed, 1))
    order = rng.permutation(n)
    want = min(n, max(math.ceil(fraction * n - 1e-9), 2, min_episodes))
    if max_episodes is not None:
        want = min(want, max(2, max_episodes))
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
    bounded: bool = False  # the K search on it is the bounded one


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
    bounded = _use_bounded_search(config, int(np.count_nonzero(in_sample)))
    if bounded and sample.shape[0] > BOUNDED_SAMPLE_EPISODES:
        sample = sample_episodes(
            ep_ids,
            seg_counts,
            fraction=config.k_sample,
            min_segments=largest,
            seed=seed,
            min_episodes=config.k_sample_min,
            max_episodes=BOUNDED_SAMPLE_EPISODES,
        )
        in_sample = np.isin(episodes, sample)
    drawn = _KSample(
        episodes=sample,
        in_sample=in_sample,
        z=z[in_sample],
        episode_of_segment=episodes[in_sample],
        bounded=bounded,
    )
    timings["sample"] = time.perf_counter() - t0
    return drawn


def _use_bounded_search(config: PrimitiveConfig, n_sample_segments: int) -> bool:
    """Whether the K search is the bounded one: forced, or ``"auto"`` with nothing pinning
    the candidates and a default k_max (``n_sample_segments // 20``) above
    :data:`BOUNDED_MIN_K_MAX`. A fixed K never searches."""
    if config.k is not None or config.k_search == "exhaustive":
        return False
    if config.k_search == "bounded":
        return True
    pinned = config.k_max is not None or config.k_list is not None
    if pinned or config.k_candidates is not None:
        return False
    return n_sample_segments // 20 > BOUNDED_MIN_K_MAX


def bounded_candidates(k_min: int, k_max: int, ratio: float = BOUNDED_RATIO) -> list[int]:
    """The bounded search's coarse K values: from ``k_min``, each about ``ratio`` times the
    one before (at least one more), and ``k_max`` last; increasing and distinct."""
    if ratio <= 1.0:
        raise ConfigError(f"ratio must be > 1, got {ratio}")
    ks = [int(k_min)]
    while True:
        nxt = max(ks[-1] + 1, round(ks[-1] * ratio))
        if nxt >= k_max:
            break
        ks.append(nxt)
    if k_max > ks[-1]:
        ks.append(int(k_max))
    return ks


def _score_ceiling(n_sample_segments: int, k: int) -> float:
    """An upper bound of score(K) on a sample of ``n_sample_segments`` segments.

    R is the median of K non-negative reach counts whose sum is at most the number of
    segments S, and a median is at most twice the mean (at least half the values are >= it),
    so R <= 2 S / K and, as 1 - J <= 1, score <= log(2 S / K). A K whose ceiling is below
    the best score so far cannot win."""
    return math.log(max(2.0 * n_sample_segments / k, 1.0))


@dataclass
class _Scorer:
    """Fits k-means with one K on the sample and scores it; keeps the curve and times."""

    sample: _KSample
    config: PrimitiveConfig
    backend: str
    seed: int
    progress: Callable[[int, int], None] | None
    on_candidate: Callable[[int], None] | None
    curve: dict[int, dict[str, float]] = field(default_factory=dict)
    t_criterion: float = 0.0

    def __call__(self, k: int, total_fits: int) -> dict[str, float]:
        """The curve entry of ``k`` (fitted once; a repeat returns the first entry)."""
        if k in self.curve:
            return self.curve[k]
        if self.on_candidate is not None:
            self.on_candidate(k)
        fit = fit_kmeans(
            self.sample.z,
            k,
            backend=self.backend,
            seed=_stage_seed(self.seed, 2, k),
            batch_size=self.config.batch_size,
        )
        if fit.n_distinct < k:
            logger.info("K=%d: only %d distinct clusters on the sample", k, fit.n_distinct)
        t1 = time.perf_counter()
        entry = _curve_entry(fit.labels, self.sample.episode_of_segment, k)
        self.t_criterion += time.perf_counter() - t1
        logger.debug("K=%d J=%.4f R=%.1f score=%.4f", k, entry["J"], entry["R"], entry["score"])
        self.curve[k] = entry
        if self.progress is not None:
            self.progress(len(self.curve), max(total_fits, len(self.curve) + 1))
        return entry

    def best(self) -> dict[str, float]:
        """The best entry so far (ties: the smaller K)."""
        return max(self.curve.values(), key=lambda e: (e["score"], -e["k"]))


def _exhaustive_search(score: _Scorer) -> None:
    """Today's search: every K of :func:`candidate_ks`, in increasing order."""
    ks = candidate_ks(score.config, int(score.sample.z.shape[0]))
    _log_search("exhaustive", ks, score)
    for k in ks:
        score(k, len(ks) + 1)


def _bounded_search(score: _Scorer) -> None:
    """Coarse-to-fine: log-spaced K values from k_min, stopped once
    :data:`BOUNDED_PATIENCE` candidates in a row score below the best or the next K's
    :func:`_score_ceiling` is below it; then up to :data:`BOUNDED_REFINE` K values between
    the best coarse K's neighbours."""
    n_seg = int(score.sample.z.shape[0])
    k_max = max(score.config.k_min, n_seg // 20)  # each cluster: 20 segments on average
    coarse = bounded_candidates(score.config.k_min, k_max)
    _log_search("bounded", coarse, score)
    tried: list[int] = []
    below = 0
    planned = len(coarse) + BOUNDED_REFINE + 1
    for k in coarse:
        if tried and _score_ceiling(n_seg, k) <= score.best()["score"]:
            logger.info("K search: stop before K=%d (its score cannot exceed the best)", k)
            break
        entry = score(k, planned)
        tried.append(k)
        below = below + 1 if entry["k"] != score.best()["k"] else 0
        if below >= BOUNDED_PATIENCE:
            logger.info("K search: stop after K=%d (%d scores below the best)", k, below)
            break
    best = int(score.best()["k"])
    at = tried.index(best)
    lo = tried[at - 1] if at > 0 else best
    hi = tried[at + 1] if at + 1 < len(tried) else best
    grid = np.round(np.linspace(lo, hi, BOUNDED_REFINE + 2)).astype(np.int64)[1:-1]
    refine = [int(k) for k in sorted(set(grid.tolist())) if int(k) not in score.curve]
    for i, k in enumerate(refine):
        score(k, len(score.curve) + len(refine) - i + 1)


def _log_search(kind: str, ks: list[int], score: _Scorer) -> None:
    logger.info(
        "K search (%s): %d candidates in [%d, %d] on %d episodes / %d segments (%s)",
        kind,
        len(ks),
        ks[0],
        ks[-1],
        score.sample.episodes.shape[0],
        score.sample.z.shape[0],
        score.backend,
    )


def _search_k(
    sample: _KSample,
    config: PrimitiveConfig,
    *,
    backend: str,
    seed: int,
    progress: Callable[[int, int], None] | None,
    on_candidate: Callable[[int], None] | None,
    timings: dict[str, float],
) -> tuple[int, list[dict[str, float]]]:
    """K* and the K curve: k-means with every candidate K on the sample, scored by the
    criterion (ties: the smaller K), by the exhaustive or the bounded search. Records the
    search times in ``timings``; calls ``progress(done, planned + 1)`` after every fit
    (``planned`` can shrink as the bounded search stops early) and ``on_candidate(K)``
    before it."""
    score = _Scorer(sample, config, backend, seed, progress, on_candidate)
    t0 = time.perf_counter()
    (_bounded_search if sample.bounded else _exhaustive_search)(score)
    timings["k_search"] = time.perf_counter() - t0
    timings["k_search_criterion"] = score.t_criterion
    best = score.best()
    k_star = int(best["k"])
    logger.info("K* = %d (score %.4f, %d candidates)", k_star, best["score"], len(score.curve))
    return k_star, [score.curve[k] for k in sorted(score.curve)]


def discover_primitives(
    z: np.ndarray,
    episode_of_segment: np.ndarray,
    config: PrimitiveConfig,
    *,
    seed: int,
    progress: Callable[[int, int], None] | None = None,
    on_candidate: Callable[[int], None] | None = None,
) -> PrimitiveResult:
    """Choose K (unless fixed) and assign every segment of ``z`` to a primitive.

    ``z``: (n_segments, d) reduced features; ``episode_of_segment``: (n_segments,) the
    episode id of each row. ``progress(done, total)`` is called after every k-means fit
    (the bounded search's ``total`` is a plan that shrinks when it stops early);
    ``on_candidate(K)`` before every fit of the search. Same inputs and seed give
    identical labels.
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
            sample,
            config,
            backend=backend,
            seed=seed,
            progress=progress,
            on_candidate=on_candidate,
            timings=timings,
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

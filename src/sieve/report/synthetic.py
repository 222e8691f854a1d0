"""A synthetic SIEVE run directory of any size (for trying the report and benchmarking it).

The files are written with :func:`sieve.io.selection_files.write_selection`, exactly as
``sieve select`` writes them. The numbers follow the shape of a real run, not its
algorithm: patterns are drawn from a skewed distribution over primitive sequences,
each bucket's budget grows like the square root of its size (frequent patterns give up
share), episodes within a bucket are ranked by a random distance.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa

__all__ = ["write_synthetic_run"]


def write_synthetic_run(
    out_dir: str | Path,
    *,
    num_episodes: int = 1000,
    num_primitives: int = 12,
    budget: float = 0.1,
    seed: int = 0,
    episode_lengths: Sequence[int] | None = None,
    dataset: str | Path | None = None,
) -> Path:
    """Write ``selection.json``, ``episodes.parquet``, ``segments.parquet``, ``timings.json``.

    ``episode_lengths`` (one per episode) makes the segments fit a real dataset, so its
    frames can be shown in the gallery; ``dataset`` is recorded in selection.json.
    Returns ``out_dir``.
    """
    from sieve.io.selection_files import write_selection
    from sieve.methods.base import MethodResult

    if episode_lengths is not None:
        num_episodes = len(episode_lengths)
    if num_episodes < 1 or num_primitives < 2 or not 0 < budget <= 1:
        raise ValueError("need num_episodes >= 1, num_primitives >= 2 and budget in (0, 1]")
    rng = np.random.default_rng(seed)
    patterns = _draw_patterns(rng, num_episodes, num_primitives)
    buckets = _allocate_buckets(patterns, round(budget * num_episodes))
    distance, rank, selected = _rank_within_buckets(rng, buckets)
    lengths = (
        np.asarray(episode_lengths, dtype=np.int64)
        if episode_lengths is not None
        else rng.integers(60, 200, size=num_episodes)
    )
    episodes = _episodes_table(patterns, buckets, distance, rank, selected)
    segments = _segments_table(patterns, lengths)
    best = num_primitives

    result = MethodResult(
        selected=np.flatnonzero(selected).astype(np.int64),
        episodes=episodes,
        info={
            "k": int(best),
            "k_curve": _k_curve(num_primitives),
            "pattern_distribution": {
                "before": _pattern_distribution(buckets, np.ones_like(selected)),
                "after": _pattern_distribution(buckets, selected),
            },
        },
        segments=segments,
    )
    write_selection(
        out_dir,
        result,
        method="sieve",
        budget=budget,
        seed=seed,
        config={"synthetic": True, "num_primitives": num_primitives},
        dataset={"path": str(dataset)} if dataset is not None else None,
        timings={"segment": 0.8, "embed": 12.5, "k_search": 3.1, "allocate": 0.05, "select": 0.4},
        budget_episodes=int(selected.sum()),
    )
    return Path(out_dir)


def _draw_patterns(
    rng: np.random.Generator, num_episodes: int, num_primitives: int
) -> list[tuple[int, ...]]:
    """Each episode's primitive sequence, drawn from ``rng``.

    A small vocabulary of "task scripts" (primitive sequences) with Zipf-like weights,
    plus rare variants, so the pattern distribution has a head and a long tail.
    """
    n_scripts = max(3, min(400, num_episodes // 20))
    scripts = [
        tuple(int(c) for c in rng.integers(0, num_primitives, size=int(rng.integers(1, 6))))
        for _ in range(n_scripts)
    ]
    weights = 1.0 / np.arange(1, n_scripts + 1) ** 1.1
    weights /= weights.sum()
    choice = rng.choice(n_scripts, size=num_episodes, p=weights)
    patterns: list[tuple[int, ...]] = []
    for s in choice.tolist():
        script = list(scripts[s])
        if rng.random() < 0.05:  # a rare variant: one primitive swapped
            script[int(rng.integers(0, len(script)))] = int(rng.integers(0, num_primitives))
        patterns.append(tuple(script))
    return patterns


@dataclass(frozen=True)
class _Buckets:
    """The episodes grouped by pattern, and each bucket's budget."""

    uniq: dict[tuple[int, ...], int]
    """Pattern -> bucket id, in order of first appearance."""
    bucket: np.ndarray
    """Bucket id of each episode."""
    sizes: np.ndarray
    """Episodes per bucket."""
    alloc: np.ndarray
    """Episodes each bucket keeps."""


def _allocate_buckets(patterns: list[tuple[int, ...]], budget_episodes: int) -> _Buckets:
    """Bucket the episodes by pattern and share ``budget_episodes`` (at least 1) among the
    buckets like the square root of their sizes (largest remainders get the rest)."""
    uniq: dict[tuple[int, ...], int] = {}
    bucket = np.array([uniq.setdefault(p, len(uniq)) for p in patterns], dtype=np.int64)
    sizes = np.bincount(bucket)
    total = max(1, budget_episodes)
    share = np.sqrt(sizes) / np.sqrt(sizes).sum() * total
    alloc = np.minimum(sizes, np.floor(share).astype(np.int64))
    left = total - int(alloc.sum())
    for b in np.argsort(-(share - np.floor(share)), kind="stable"):
        if left <= 0:
            break
        if alloc[b] < sizes[b]:
            alloc[b] += 1
            left -= 1
    return _Buckets(uniq=uniq, bucket=bucket, sizes=sizes, alloc=alloc)


def _rank_within_buckets(
    rng: np.random.Generator, buckets: _Buckets
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A random distance per episode, its rank by distance within its bucket, and whether
    that rank is within the bucket's budget: ``(distance, rank, selected)``."""
    bucket, sizes = buckets.bucket, buckets.sizes
    num_episodes = len(bucket)
    distance = rng.uniform(0.02, 0.6, size=num_episodes)
    rank = np.empty(num_episodes, dtype=np.int64)
    order = np.lexsort((np.arange(num_episodes), distance, bucket))
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    rank[order] = np.arange(num_episodes) - np.repeat(starts, sizes)
    selected = rank < buckets.alloc[bucket]
    return distance, rank, selected


def _episodes_table(
    patterns: list[tuple[int, ...]],
    buckets: _Buckets,
    distance: np.ndarray,
    rank: np.ndarray,
    selected: np.ndarray,
) -> pa.Table:
    """The ``episodes.parquet`` table: one row per episode."""
    bucket = buckets.bucket
    return pa.table(
        {
            "episode_index": pa.array(np.arange(len(patterns)), pa.int64()),
            "pattern": pa.array([list(p) for p in patterns], pa.list_(pa.int64())),
            "bucket": pa.array(bucket, pa.int64()),
            "bucket_size": pa.array(buckets.sizes[bucket], pa.int64()),
            "bucket_budget": pa.array(buckets.alloc[bucket], pa.int64()),
            "rank": pa.array(rank, pa.int64()),
            "distance": pa.array(distance, pa.float64()),
            "selected": pa.array(selected, pa.bool_()),
        }
    )


def _segments_table(patterns: list[tuple[int, ...]], lengths: np.ndarray) -> pa.Table:
    """The ``segments.parquet`` table: each episode's frames cut evenly, one segment per
    primitive of its pattern (every segment at least one frame long)."""
    seg_ep, seg_idx, seg_start, seg_end, seg_prim = [], [], [], [], []
    for ep, (p, length) in enumerate(zip(patterns, lengths.tolist(), strict=True)):
        cuts = np.linspace(0, length, len(p) + 1).round().astype(np.int64)
        for j, c in enumerate(p):
            seg_ep.append(ep)
            seg_idx.append(j)
            seg_start.append(int(cuts[j]))
            seg_end.append(int(max(cuts[j + 1], cuts[j] + 1)))
            seg_prim.append(c)
    return pa.table(
        {
            "episode_index": pa.array(seg_ep, pa.int64()),
            "segment_index": pa.array(seg_idx, pa.int64()),
            "start_frame": pa.array(seg_start, pa.int64()),
            "end_frame": pa.array(seg_end, pa.int64()),
            "primitive": pa.array(seg_prim, pa.int64()),
        }
    )


def _k_curve(num_primitives: int) -> list[dict[str, float]]:
    """A K curve (``k``, ``J``, ``R``, ``score``) that peaks at ``num_primitives``."""
    ks = sorted(
        set(np.linspace(2, 3 * num_primitives, 19).round().astype(int).tolist()) | {num_primitives}
    )
    curve = []
    for k in ks:
        x = (k - num_primitives) / num_primitives
        score = 2.0 - 1.5 * x * x + (0.3 * x if x < 0 else 0.0)
        j = min(0.9, 0.25 + 0.2 * abs(x))
        curve.append({"k": k, "J": j, "R": math.exp(score / (1 - j)), "score": score})
    return curve


def _pattern_distribution(buckets: _Buckets, mask: np.ndarray) -> list[dict[str, object]]:
    """Episodes per pattern among those in ``mask``, most frequent first (zeros left out)."""
    counts = np.bincount(buckets.bucket[mask], minlength=len(buckets.uniq))
    keys = list(buckets.uniq)
    return [
        {"pattern": list(keys[b]), "count": int(counts[b])}
        for b in np.argsort(-counts, kind="stable").tolist()
        if counts[b]
    ]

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
    # A small vocabulary of "task scripts" (primitive sequences) with Zipf-like weights,
    # plus rare variants, so the pattern distribution has a head and a long tail.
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

    uniq: dict[tuple[int, ...], int] = {}
    bucket = np.array([uniq.setdefault(p, len(uniq)) for p in patterns], dtype=np.int64)
    sizes = np.bincount(bucket)
    total = max(1, round(budget * num_episodes))
    share = np.sqrt(sizes) / np.sqrt(sizes).sum() * total
    alloc = np.minimum(sizes, np.floor(share).astype(np.int64))
    left = total - int(alloc.sum())
    for b in np.argsort(-(share - np.floor(share)), kind="stable"):
        if left <= 0:
            break
        if alloc[b] < sizes[b]:
            alloc[b] += 1
            left -= 1
    distance = rng.uniform(0.02, 0.6, size=num_episodes)
    rank = np.empty(num_episodes, dtype=np.int64)
    order = np.lexsort((np.arange(num_episodes), distance, bucket))
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    rank[order] = np.arange(num_episodes) - np.repeat(starts, sizes)
    selected = rank < alloc[bucket]

    lengths = (
        np.asarray(episode_lengths, dtype=np.int64)
        if episode_lengths is not None
        else rng.integers(60, 200, size=num_episodes)
    )
    seg_ep, seg_idx, seg_start, seg_end, seg_prim = [], [], [], [], []
    for ep, (p, length) in enumerate(zip(patterns, lengths.tolist(), strict=True)):
        cuts = np.linspace(0, length, len(p) + 1).round().astype(np.int64)
        for j, c in enumerate(p):
            seg_ep.append(ep)
            seg_idx.append(j)
            seg_start.append(int(cuts[j]))
            seg_end.append(int(max(cuts[j + 1], cuts[j] + 1)))
            seg_prim.append(c)

    episodes = pa.table(
        {
            "episode_index": pa.array(np.arange(num_episodes), pa.int64()),
            "pattern": pa.array([list(p) for p in patterns], pa.list_(pa.int64())),
            "bucket": pa.array(bucket, pa.int64()),
            "bucket_size": pa.array(sizes[bucket], pa.int64()),
            "bucket_budget": pa.array(alloc[bucket], pa.int64()),
            "rank": pa.array(rank, pa.int64()),
            "distance": pa.array(distance, pa.float64()),
            "selected": pa.array(selected, pa.bool_()),
        }
    )
    segments = pa.table(
        {
            "episode_index": pa.array(seg_ep, pa.int64()),
            "segment_index": pa.array(seg_idx, pa.int64()),
            "start_frame": pa.array(seg_start, pa.int64()),
            "end_frame": pa.array(seg_end, pa.int64()),
            "primitive": pa.array(seg_prim, pa.int64()),
        }
    )
    # a K curve that peaks at the number of primitives used above
    ks = sorted(
        set(np.linspace(2, 3 * num_primitives, 19).round().astype(int).tolist()) | {num_primitives}
    )
    curve = []
    for k in ks:
        x = (k - num_primitives) / num_primitives
        score = 2.0 - 1.5 * x * x + (0.3 * x if x < 0 else 0.0)
        j = min(0.9, 0.25 + 0.2 * abs(x))
        curve.append({"k": k, "J": j, "R": math.exp(score / (1 - j)), "score": score})
    best = num_primitives

    def dist(mask: np.ndarray) -> list[dict[str, object]]:
        counts = np.bincount(bucket[mask], minlength=len(uniq))
        keys = list(uniq)
        return [
            {"pattern": list(keys[b]), "count": int(counts[b])}
            for b in np.argsort(-counts, kind="stable").tolist()
            if counts[b]
        ]

    result = MethodResult(
        selected=np.flatnonzero(selected).astype(np.int64),
        episodes=episodes,
        info={
            "k": int(best),
            "k_curve": curve,
            "pattern_distribution": {
                "before": dist(np.ones_like(selected)),
                "after": dist(selected),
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

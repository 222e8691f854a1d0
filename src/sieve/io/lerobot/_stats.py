"""Per-episode and dataset statistics in lerobot's ``stats.json`` shape.

Per feature: ``min``, ``max``, ``mean``, ``std``, ``count`` and the quantiles ``q01``,
``q10``, ``q50``, ``q90``, ``q99``. Dataset stats combine the episodes exactly for
min/max/mean/std (pooled variance) and as count-weighted means for the quantiles (as
lerobot's own aggregation does). Video features hold per-channel stats in [0, 1] with shape
(3, 1, 1).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["QUANTILES", "aggregate_stats", "numeric_stats", "stats_to_json", "video_stats"]

QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}


def numeric_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """Stats of ``(T, d)`` values over the time axis."""
    values = np.asarray(values, dtype=np.float64)
    out = {
        "min": values.min(axis=0),
        "max": values.max(axis=0),
        "mean": values.mean(axis=0),
        "std": values.std(axis=0),
        "count": np.array([len(values)], dtype=np.int64),
    }
    qs = np.quantile(values, list(QUANTILES.values()), axis=0)
    for i, name in enumerate(QUANTILES):
        out[name] = qs[i]
    return out


def video_stats(frames: np.ndarray, *, max_frames: int = 32) -> dict[str, np.ndarray]:
    """Per-channel stats of (a uniform sample of) ``(T, H, W, 3)`` uint8 frames, in [0, 1]."""
    idx = np.linspace(0, len(frames) - 1, num=min(len(frames), max_frames)).round().astype(int)
    sample = frames[np.unique(idx)].astype(np.float64) / 255.0
    pixels = sample.reshape(-1, 3)
    base = numeric_stats(pixels)
    out: dict[str, np.ndarray] = {}
    for key, value in base.items():
        out[key] = value if key == "count" else value.reshape(3, 1, 1)
    out["count"] = np.array([len(frames)], dtype=np.int64)
    return out


def aggregate_stats(per_episode: Sequence[dict[str, dict[str, np.ndarray]]]) -> dict[str, Any]:
    """Combine per-episode stats into dataset stats."""
    out: dict[str, dict[str, np.ndarray]] = {}
    if not per_episode:
        return out
    for feat in per_episode[0]:
        eps = [e[feat] for e in per_episode if feat in e]
        counts = np.array([float(e["count"][0]) for e in eps])
        weights = counts / counts.sum()
        means = np.stack([np.asarray(e["mean"], dtype=np.float64) for e in eps])
        stds = np.stack([np.asarray(e["std"], dtype=np.float64) for e in eps])
        w = weights.reshape((-1,) + (1,) * (means.ndim - 1))
        mean = (w * means).sum(axis=0)
        var = (w * (stds**2 + (means - mean) ** 2)).sum(axis=0)
        agg: dict[str, np.ndarray] = {
            "min": np.min(np.stack([e["min"] for e in eps]), axis=0),
            "max": np.max(np.stack([e["max"] for e in eps]), axis=0),
            "mean": mean,
            "std": np.sqrt(np.maximum(var, 0.0)),
            "count": np.array([int(counts.sum())], dtype=np.int64),
        }
        for q in QUANTILES:
            if q in eps[0]:
                agg[q] = (w * np.stack([np.asarray(e[q], dtype=np.float64) for e in eps])).sum(
                    axis=0
                )
        out[feat] = agg
    return out


def stats_to_json(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, Any]]:
    return {
        feat: {name: np.asarray(value).tolist() for name, value in values.items()}
        for feat, values in stats.items()
    }

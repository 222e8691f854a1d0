"""The ``meta/`` files of a LeRobot v3.0 dataset, written by
:class:`~sieve.io.lerobot.writer.LeRobotV3Writer` once every episode is in.

``meta/tasks.parquet``, ``meta/episodes/chunk-000/file-000.parquet`` (where each episode
lives, and its stats flattened to ``stats/<feature>/<stat>`` columns), ``meta/stats.json``
(the stats aggregated over the dataset) and ``meta/info.json``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sieve.io.lerobot import layout
from sieve.io.lerobot._stats import aggregate_stats, stats_to_json
from sieve.io.lerobot._writer_columns import tasks_table
from sieve.io.lerobot.video import probe_video_info

__all__ = [
    "EpisodeRecord",
    "write_episodes_table",
    "write_info",
    "write_meta",
    "write_stats",
    "write_tasks",
]


@dataclass
class EpisodeRecord:
    """One written episode: its row of the episodes table and its per-feature stats."""

    row: dict[str, Any] = field(default_factory=dict)
    stats: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)


def write_tasks(root: Path, tasks: list[str]) -> None:
    """``meta/tasks.parquet``; ``tasks`` in task-index order."""
    (root / "meta").mkdir(parents=True, exist_ok=True)
    pq.write_table(tasks_table(tasks), root / layout.TASKS_PARQUET)


def write_episodes_table(root: Path, episodes: list[EpisodeRecord]) -> None:
    """``meta/episodes/chunk-000/file-000.parquet``: bookkeeping columns, then the stats."""
    rows = [e.row for e in episodes]
    cols: dict[str, pa.Array] = {}
    for name in rows[0]:
        values = [r[name] for r in rows]
        if name == "tasks":
            cols[name] = pa.array(values, type=pa.list_(pa.string()))
        elif name.endswith("timestamp"):
            cols[name] = pa.array(values, type=pa.float64())
        else:
            cols[name] = pa.array(values, type=pa.int64())
    stat_keys = sorted(set.intersection(*(set(e.stats) for e in episodes)))
    for feat in stat_keys:
        for stat in episodes[0].stats[feat]:
            values = [np.asarray(e.stats[feat][stat]).tolist() for e in episodes]
            cols[f"stats/{feat}/{stat}"] = pa.array(values)
    ep_path = root / layout.episodes_path_v3(0, 0)
    ep_path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(cols), ep_path)


def write_stats(root: Path, episodes: list[EpisodeRecord]) -> None:
    """``meta/stats.json``: every feature's stats over all episodes."""
    stats = aggregate_stats([e.stats for e in episodes])
    (root / layout.STATS_PATH).write_text(json.dumps(stats_to_json(stats), indent=2))


def write_info(
    root: Path,
    *,
    features: Mapping[str, Mapping[str, Any]],
    first_videos: Mapping[str, Path | None],
    robot_type: str | None,
    num_episodes: int,
    total_frames: int,
    num_tasks: int,
    chunks_size: int,
    data_file_size_mb: float,
    video_file_size_mb: float,
    fps: int,
) -> None:
    """``meta/info.json``; each camera's ``info`` is probed from its first mp4."""
    feats = {k: dict(v) for k, v in features.items()}
    for key, first in first_videos.items():
        if first is not None:
            feats[key]["info"] = probe_video_info(first)
    info = {
        "codebase_version": layout.CODEBASE_V3,
        "robot_type": robot_type,
        "total_episodes": num_episodes,
        "total_frames": total_frames,
        "total_tasks": num_tasks,
        "chunks_size": chunks_size,
        "data_files_size_in_mb": max(1, round(data_file_size_mb)),
        "video_files_size_in_mb": max(1, round(video_file_size_mb)),
        "fps": fps,
        "splits": {"train": f"0:{num_episodes}"},
        "data_path": layout.DATA_PATH_V3,
        "video_path": layout.VIDEO_PATH_V3 if first_videos else None,
        "features": feats,
    }
    (root / layout.INFO_PATH).write_text(json.dumps(info, indent=4))


def write_meta(
    root: Path,
    *,
    tasks: list[str],
    episodes: list[EpisodeRecord],
    features: Mapping[str, Mapping[str, Any]],
    first_videos: Mapping[str, Path | None],
    robot_type: str | None,
    total_frames: int,
    chunks_size: int,
    data_file_size_mb: float,
    video_file_size_mb: float,
    fps: int,
) -> None:
    """Every ``meta/`` file. ``first_videos``: {camera: its first mp4}, one entry per camera."""
    write_tasks(root, tasks)
    write_episodes_table(root, episodes)
    write_stats(root, episodes)
    write_info(
        root,
        features=features,
        first_videos=first_videos,
        robot_type=robot_type,
        num_episodes=len(episodes),
        total_frames=total_frames,
        num_tasks=len(tasks),
        chunks_size=chunks_size,
        data_file_size_mb=data_file_size_mb,
        video_file_size_mb=video_file_size_mb,
        fps=fps,
    )

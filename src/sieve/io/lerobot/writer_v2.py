"""Write LeRobot v2.1 datasets (the format lerobot <= 0.3, GR00T and openpi read).

One parquet and one mp4 per episode, in the layout of :mod:`sieve.io.lerobot.layout`::

    meta/info.json             codebase_version "v2.1", the v2 path templates and totals
    meta/episodes.jsonl        {"episode_index", "tasks", "length"} per episode
    meta/tasks.jsonl           {"task_index", "task"} per task
    meta/episodes_stats.jsonl  {"episode_index", "stats"} per episode
    meta/stats.json            the stats over the whole dataset
    data/chunk-000/episode_000000.parquet
    videos/chunk-000/<camera>/episode_000000.mp4

:class:`LeRobotV2Writer` has the interface of
:class:`~sieve.io.lerobot.writer.LeRobotV3Writer` (it is a subclass: the temporary folder,
the marker, the rename and :meth:`add_meta_file` / :meth:`copy_file` are the same). An
episode's video per camera is one of: frames to encode (an array), the packets of an
episode window (:class:`~sieve.io.lerobot.video.PacketRun`, copied into a file of its own)
or a whole mp4 to copy byte for byte (:class:`VideoFileCopy`). Per-episode and dataset
stats come from the rows written, as for v3.0 (:mod:`sieve.io.lerobot._stats`).
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from sieve.io.lerobot import layout
from sieve.io.lerobot._stats import aggregate_stats, stats_to_json, video_stats
from sieve.io.lerobot._writer_meta import EpisodeRecord
from sieve.io.lerobot.video import (
    PacketCopyWriter,
    PacketRun,
    VideoFileEncoder,
    probe_video_info,
)
from sieve.io.lerobot.writer import LeRobotV3Writer

__all__ = ["CODEBASE_V21", "LeRobotV2Writer", "VideoFileCopy", "write_meta_v2"]

CODEBASE_V21 = "v2.1"


@dataclass(frozen=True)
class VideoFileCopy:
    """An episode's own mp4 (a v2.x source's), copied as it is: ``num_frames`` frames."""

    path: Path
    num_frames: int


class LeRobotV2Writer(LeRobotV3Writer):
    """Write a LeRobot v2.1 dataset episode by episode (use as a context manager).

    The parameters are :class:`~sieve.io.lerobot.writer.LeRobotV3Writer`'s; file sizes and
    ``episodes_per_file`` do not apply (every episode has its own files) and
    ``chunks_size`` is the number of episodes per ``chunk-NNN`` folder.
    """

    codebase_version = CODEBASE_V21

    def __init__(self, root: str | Path, **kwargs: Any) -> None:
        super().__init__(root, **kwargs)
        self._first_videos: dict[str, Path] = {}

    def add_episode(
        self,
        data: Mapping[str, np.ndarray],
        *,
        task: str | Sequence[str],
        videos: Mapping[str, np.ndarray | PacketRun | VideoFileCopy] | None = None,
        frame_samples: Mapping[str, np.ndarray] | None = None,
        frame_tasks: np.ndarray | None = None,
    ) -> int:
        """Append one episode; return its index. ``frame_samples`` give the video stats of
        cameras whose video is copied (packets or a whole file), ``task`` and
        ``frame_tasks`` the episode's tasks and each frame's, as for v3.0."""
        tmp = self.tmp_root
        ep, videos, length, table, stats, tasks = self._episode_rows(
            data, task, videos, frame_tasks
        )
        path = tmp / layout.data_path_v2(ep, self.chunks_size)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, path, compression="snappy")
        samples = frame_samples or {}
        for key in self.cameras:
            clip = videos[key]
            self._write_video(tmp / layout.video_path_v2(ep, key, self.chunks_size), key, clip)
            if isinstance(clip, np.ndarray):
                stats[key] = video_stats(clip)
            elif key in samples:
                stats[key] = video_stats(np.asarray(samples[key]))
                stats[key]["count"] = np.array([length], dtype=np.int64)
        row = {"episode_index": ep, "tasks": tasks, "length": length}
        self._episodes.append(EpisodeRecord(row=row, stats=stats))
        self._total_frames += length
        return ep

    def _write_video(
        self, path: Path, key: str, clip: np.ndarray | PacketRun | VideoFileCopy
    ) -> None:
        """One camera's mp4 of one episode at ``path``."""
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(clip, VideoFileCopy):
            shutil.copyfile(clip.path, path)
        elif isinstance(clip, PacketRun):
            copier = PacketCopyWriter(path, clip.stream, fps=self.fps)
            try:
                copier.add_run(clip)
            finally:
                copier.close()
        else:
            h, w, _ = self.features[key]["shape"]
            encoder = VideoFileEncoder(
                path, fps=self.fps, width=w, height=h, vcodec=self.vcodec, crf=self.crf
            )
            try:
                encoder.add_frames(clip)
            finally:
                encoder.close()
        self._first_videos.setdefault(key, path)

    def _write_meta(self, tmp: Path) -> None:
        write_meta_v2(
            tmp,
            tasks=sorted(self._tasks, key=self._tasks.__getitem__),
            episodes=self._episodes,
            features=self.features,
            first_videos=self._first_videos,
            robot_type=self.robot_type,
            total_frames=self._total_frames,
            chunks_size=self.chunks_size,
            fps=self.fps,
        )


def _write_jsonl(path: Path, rows: list[dict[str, Any]]) -> None:
    path.write_text("".join(json.dumps(row) + "\n" for row in rows))


def write_meta_v2(
    root: Path,
    *,
    tasks: list[str],
    episodes: list[EpisodeRecord],
    features: Mapping[str, Mapping[str, Any]],
    first_videos: Mapping[str, Path],
    robot_type: str | None,
    total_frames: int,
    chunks_size: int,
    fps: int,
) -> None:
    """Every ``meta/`` file of a v2.1 dataset; ``first_videos``: {camera: its first mp4}."""
    (root / "meta").mkdir(parents=True, exist_ok=True)
    _write_jsonl(root / layout.EPISODES_JSONL, [e.row for e in episodes])
    _write_jsonl(
        root / layout.TASKS_JSONL, [{"task_index": i, "task": t} for i, t in enumerate(tasks)]
    )
    _write_jsonl(
        root / layout.EPISODES_STATS_JSONL,
        [
            {"episode_index": e.row["episode_index"], "stats": stats_to_json(e.stats)}
            for e in episodes
        ],
    )
    stats = aggregate_stats([e.stats for e in episodes])
    (root / layout.STATS_PATH).write_text(json.dumps(stats_to_json(stats), indent=2))
    feats = {k: dict(v) for k, v in features.items()}
    cameras = [k for k, v in feats.items() if v["dtype"] == "video"]
    for key in cameras:
        feats[key]["info"] = probe_video_info(first_videos[key])
    n = len(episodes)
    info = {
        "codebase_version": CODEBASE_V21,
        "robot_type": robot_type,
        "total_episodes": n,
        "total_frames": total_frames,
        "total_tasks": len(tasks),
        "total_videos": n * len(cameras),
        "total_chunks": (n - 1) // chunks_size + 1 if n else 0,
        "chunks_size": chunks_size,
        "fps": fps,
        "splits": {"train": f"0:{n}"},
        "data_path": layout.DATA_PATH_V2,
        "video_path": layout.VIDEO_PATH_V2 if cameras else None,
        "features": feats,
    }
    (root / layout.INFO_PATH).write_text(json.dumps(info, indent=4))

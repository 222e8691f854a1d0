"""Write LeRobot v3.0 datasets (the format lerobot >= 0.4 reads).

Many episodes share one parquet file (one row group per episode) and one mp4 per camera;
``meta/episodes/chunk-000/file-000.parquet`` says where each episode lives. Everything is
written into a temporary sibling directory and renamed onto ``root`` only when the
``with`` block ends without an error, so a failed write never leaves a half dataset.

Example::

    with LeRobotV3Writer(root, fps=10, features={
        "observation.state": {"dtype": "float32", "shape": [39], "names": None},
        "action": {"dtype": "float32", "shape": [4], "names": None},
        "observation.images.main": {"dtype": "video", "shape": [64, 64, 3],
                                     "names": ["height", "width", "channels"]},
    }) as w:
        w.add_episode({"observation.state": s, "action": a}, task="pick up the puck",
                      videos={"observation.images.main": frames})

The pieces live beside this module: :mod:`sieve.io.lerobot._writer_columns` (features, episode
checks, arrow columns, the tasks table), :mod:`sieve.io.lerobot._writer_files` (the data and
video files being filled and when they roll over) and :mod:`sieve.io.lerobot._writer_meta`
(``meta/info.json``, ``meta/stats.json``, the episodes and tasks tables). This module
orchestrates them and keeps every name importable from here.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from sieve.errors import ConfigError, DatasetFormatError, EpisodeDataError
from sieve.io import names
from sieve.io.atomic import TEMP_SENTINEL, release_temp_dir, remove_tree, write_text_atomic
from sieve.io.lerobot import layout
from sieve.io.lerobot._stats import video_stats
from sieve.io.lerobot._writer_columns import (
    NUMERIC_DTYPES,
    arrow_column,
    check_episode,
    episode_table,
    frame_task_indices,
    normalise_features,
    tasks_table,
)
from sieve.io.lerobot._writer_files import CameraFiles, DataFiles, next_file
from sieve.io.lerobot._writer_meta import EpisodeRecord, write_meta
from sieve.io.lerobot.video import PacketRun
from sieve.io.output_guard import MARKER, check_replaceable_dataset, make_temp_dir, marker_content

__all__ = ["LeRobotV3Writer", "arrow_column", "tasks_table"]

logger = logging.getLogger(__name__)

# The helpers' names from before they moved out of this module.
_NUMERIC_DTYPES = NUMERIC_DTYPES
_normalise_features = normalise_features
_CameraState = CameraFiles
_DataState = DataFiles
_Episode = EpisodeRecord
_next_file = next_file


class LeRobotV3Writer:
    """Write a LeRobot v3.0 dataset episode by episode (use as a context manager).

    Parameters
    ----------
    root:
        The dataset directory to create. It must not exist unless ``overwrite=True``.
    fps:
        Frames per second (an integer, as lerobot requires).
    features:
        ``{name: {"dtype", "shape", "names"}}`` for every per-frame column and camera
        (dtype ``"video"``, shape ``[H, W, 3]``). ``timestamp``, ``frame_index``,
        ``episode_index``, ``index`` and ``task_index`` are added and filled by the writer.
    robot_type:
        Stored in ``meta/info.json``.
    vcodec, crf:
        Encoder for new video (default libx264, CRF 18) and its quality.
    episodes_per_file:
        Start a new data/video file after this many episodes (default: by size only).
    data_file_size_mb, video_file_size_mb:
        Start a new file once the current one reaches this size (lerobot's defaults).
    overwrite:
        Replace an existing ``root`` (only once the new dataset is complete).
    """

    #: the ``codebase_version`` this writer produces (a subclass writes another layout)
    codebase_version = layout.CODEBASE_V3

    def __init__(
        self,
        root: str | os.PathLike[str],
        *,
        fps: int,
        features: Mapping[str, Mapping[str, Any]],
        robot_type: str | None = None,
        vcodec: str | None = None,
        crf: int = 18,
        episodes_per_file: int | None = None,
        data_file_size_mb: float = layout.DEFAULT_DATA_FILE_SIZE_MB,
        video_file_size_mb: float = layout.DEFAULT_VIDEO_FILE_SIZE_MB,
        chunks_size: int = layout.DEFAULT_CHUNK_SIZE,
        overwrite: bool = False,
        command: str = "write",
    ) -> None:
        if int(fps) != fps or fps <= 0:
            raise ConfigError(
                f"fps must be a positive integer (lerobot stores an int), got {fps!r}"
            )
        if episodes_per_file is not None and episodes_per_file < 1:
            raise ConfigError(f"episodes_per_file must be >= 1 or None, got {episodes_per_file!r}")
        if chunks_size < 1:
            raise ConfigError(f"chunks_size must be >= 1, got {chunks_size!r}")
        self.root = Path(root)
        self.command = command  # what the marker says wrote the dataset
        self.fps = int(fps)
        self.features = normalise_features(features)
        self.robot_type = robot_type
        self.vcodec = vcodec
        self.crf = int(crf)
        self.episodes_per_file = episodes_per_file
        self.data_file_size_mb = float(data_file_size_mb)
        self.video_file_size_mb = float(video_file_size_mb)
        self.chunks_size = int(chunks_size)
        self.overwrite = overwrite
        self.cameras = [k for k, v in self.features.items() if v["dtype"] == "video"]
        self.data_columns = [
            k
            for k, v in self.features.items()
            if v["dtype"] != "video" and k not in layout.INDEX_COLUMNS
        ]
        self._tmp: Path | None = None
        self._tasks: dict[str, int] = {}
        self._episodes: list[EpisodeRecord] = []
        self._total_frames = 0
        self._data = DataFiles()
        self._cams = {key: CameraFiles(key) for key in self.cameras}
        self._extra_files: dict[str, bytes] = {}
        self._copied_files: dict[str, Path] = {}
        self._finished = False

    # --- context manager ------------------------------------------------------------
    def __enter__(self) -> LeRobotV3Writer:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.finalize()
        else:
            self.abort()

    def open(self) -> None:
        if self._tmp is not None:
            return
        if self.root.exists() and not self.overwrite:
            raise DatasetFormatError(
                f"{self.root} already exists; choose another path or pass overwrite=True"
            )
        if self.root.exists():
            check_replaceable_dataset(self.root, flag="the output")
        self.root.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = make_temp_dir(self.root.parent, self.root.name)

    @property
    def tmp_root(self) -> Path:
        if self._tmp is None:
            raise DatasetFormatError("the writer is not open: use it as a context manager")
        return self._tmp

    @property
    def num_episodes(self) -> int:
        return len(self._episodes)

    def _episode_rows(
        self,
        data: Mapping[str, np.ndarray],
        task: str | Sequence[str],
        videos: Mapping[str, Any] | None,
        frame_tasks: np.ndarray | None = None,
    ) -> tuple[int, dict[str, Any], int, Any, dict[str, Any], list[str]]:
        """The next episode's index, its videos and length, its parquet rows with their
        stats and its tasks (registered): what every layout writes the same way (checked
        first)."""
        ep = len(self._episodes)
        videos = dict(videos or {})
        length = check_episode(
            ep,
            data,
            videos,
            features=self.features,
            data_columns=self.data_columns,
            cameras=self.cameras,
        )
        tasks, task_index = frame_task_indices(ep, task, frame_tasks, length, self._tasks)
        table, stats = episode_table(
            data,
            length,
            features=self.features,
            data_columns=self.data_columns,
            episode_index=ep,
            task_index=task_index,
            first_index=self._total_frames,
            fps=self.fps,
        )
        return ep, videos, length, table, stats, tasks

    # --- episodes -------------------------------------------------------------------
    def add_episode(
        self,
        data: Mapping[str, np.ndarray],
        *,
        task: str | Sequence[str],
        videos: Mapping[str, np.ndarray | PacketRun] | None = None,
        frame_samples: Mapping[str, np.ndarray] | None = None,
        frame_tasks: np.ndarray | None = None,
    ) -> int:
        """Append one episode; return its index.

        ``task`` is the episode's task, or its tasks in order with ``frame_tasks`` saying
        which one each frame has (``(T,)`` positions in that list; default: the first).
        ``data`` holds every non-video feature as ``(T,)`` or ``(T, *shape)``; ``videos``
        holds every camera as uint8 ``(T, H, W, 3)`` frames (encoded here) or as a
        :class:`~sieve.io.lerobot.video.PacketRun` (copied without re-encoding). For copied
        cameras, ``frame_samples`` may give a few decoded frames for the video stats.
        """
        tmp = self.tmp_root
        ep, videos, length, table, stats, tasks = self._episode_rows(
            data, task, videos, frame_tasks
        )
        chunk, file = self._data.write(
            tmp,
            table,
            file_size_mb=self.data_file_size_mb,
            episodes_per_file=self.episodes_per_file,
            chunks_size=self.chunks_size,
        )

        row: dict[str, Any] = {
            "episode_index": ep,
            "tasks": tasks,
            "length": length,
            "data/chunk_index": chunk,
            "data/file_index": file,
            "dataset_from_index": self._total_frames,
            "dataset_to_index": self._total_frames + length,
        }
        self._write_videos(tmp, videos, frame_samples, length, row=row, stats=stats)
        row["meta/episodes/chunk_index"] = 0
        row["meta/episodes/file_index"] = 0
        self._episodes.append(EpisodeRecord(row=row, stats=stats))
        self._total_frames += length
        logger.debug("wrote episode %d (%d frames) to %s", ep, length, tmp)
        return ep

    def _write_videos(
        self,
        tmp: Path,
        videos: Mapping[str, np.ndarray | PacketRun],
        frame_samples: Mapping[str, np.ndarray] | None,
        length: int,
        *,
        row: dict[str, Any],
        stats: dict[str, dict[str, np.ndarray]],
    ) -> None:
        """Append every camera's clip of the episode to its video file; record where it
        went in the episode's ``row`` and its frame stats in ``stats`` (from the frames,
        or from ``frame_samples`` for copied packets)."""
        for key in self.cameras:
            clip = videos[key]
            cam_chunk, cam_file, t0, t1 = self._cams[key].write(
                tmp,
                clip,
                fps=self.fps,
                shape=self.features[key]["shape"],
                vcodec=self.vcodec,
                crf=self.crf,
                file_size_mb=self.video_file_size_mb,
                episodes_per_file=self.episodes_per_file,
                chunks_size=self.chunks_size,
            )
            row[layout.video_column(key, "chunk_index")] = cam_chunk
            row[layout.video_column(key, "file_index")] = cam_file
            row[layout.video_column(key, "from_timestamp")] = t0
            row[layout.video_column(key, "to_timestamp")] = t1
            if isinstance(clip, np.ndarray):
                stats[key] = video_stats(clip)
            elif frame_samples is not None and key in frame_samples:
                stats[key] = video_stats(np.asarray(frame_samples[key]))
                stats[key]["count"] = np.array([length], dtype=np.int64)

    def add_meta_file(self, relpath: str, content: bytes | str | dict[str, Any]) -> None:
        """Write an extra file (e.g. ``meta/sieve_export.json``) into the dataset."""
        if isinstance(content, dict):
            content = json.dumps(content, indent=2)
        if isinstance(content, str):
            content = content.encode()
        self._extra_files[relpath] = content

    def copy_file(self, relpath: str, source: str | os.PathLike[str]) -> None:
        """Copy the file ``source`` into the dataset as ``relpath`` (when it is finalized).

        ``relpath`` must be a relative path that stays inside the dataset
        (:func:`sieve.io.names.check_relative_path`); ``source`` is read as it is then.
        """
        names.check_relative_path(relpath, "the file to copy", self.root)
        self._copied_files[relpath] = Path(source)

    # --- finishing ------------------------------------------------------------------
    def finalize(self) -> Path:
        """Write the metadata and move the dataset into place; return ``root``."""
        if self._finished:
            return self.root
        tmp = self.tmp_root
        try:
            if not self._episodes:
                raise EpisodeDataError(f"no episodes were added to {self.root}; nothing to write")
            if self._data.writer is not None:
                self._data.writer.close()
            for cam in self._cams.values():
                if cam.sink is not None:
                    cam.sink.close()
            self._write_meta(tmp)
            for relpath, source in self._copied_files.items():
                path = tmp / relpath
                path.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(source, path)
            for relpath, content in self._extra_files.items():
                path = tmp / relpath
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(content)
            # the marker is complete before the sentinel goes, so a kill at any moment leaves
            # a temporary the next run recognises as SIEVE's (one or the other is there)
            files = sorted(
                f.relative_to(tmp).as_posix()
                for f in tmp.rglob("*")
                if not f.is_dir() and f.name != TEMP_SENTINEL
            )
            write_text_atomic(tmp / MARKER, marker_content(self.command, files))
            release_temp_dir(tmp)
            self._move_into_place(tmp)
        except BaseException:
            self.abort()
            raise
        self._finished = True
        logger.info(
            "wrote LeRobot %s dataset %s: %d episodes, %d frames",
            self.codebase_version,
            self.root,
            len(self._episodes),
            self._total_frames,
        )
        return self.root

    def abort(self) -> None:
        """Drop everything written so far (``root`` is left untouched)."""
        if self._data.writer is not None:
            try:
                self._data.writer.close()
            except Exception:  # closing a broken writer must not hide the real error
                logger.debug("closing the parquet writer failed", exc_info=True)
            self._data.writer = None
        for cam in self._cams.values():
            if cam.sink is not None:
                try:
                    cam.sink.close()
                except Exception:
                    logger.debug("closing video %s failed", cam.key, exc_info=True)
                cam.sink = None
        if self._tmp is not None and self._tmp.exists():
            remove_tree(self._tmp)  # its sentinel last (see remove_tree)
        self._finished = True

    def _move_into_place(self, tmp: Path) -> None:
        if self.root.exists():
            if not self.overwrite:
                raise DatasetFormatError(f"{self.root} appeared while writing; not replacing it")
            check_replaceable_dataset(self.root, flag="the output")
            trash = make_temp_dir(self.root.parent, self.root.name, kind="old")
            os.replace(self.root, trash / "old")
            os.replace(tmp, self.root)
            remove_tree(trash)
        else:
            os.replace(tmp, self.root)

    def _write_meta(self, tmp: Path) -> None:
        write_meta(
            tmp,
            tasks=sorted(self._tasks, key=self._tasks.__getitem__),
            episodes=self._episodes,
            features=self.features,
            first_videos={key: self._cams[key].first_path for key in self.cameras},
            robot_type=self.robot_type,
            total_frames=self._total_frames,
            chunks_size=self.chunks_size,
            data_file_size_mb=self.data_file_size_mb,
            video_file_size_mb=self.video_file_size_mb,
            fps=self.fps,
        )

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
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sieve.errors import ConfigError, DatasetFormatError, EpisodeDataError
from sieve.lerobot import layout
from sieve.lerobot._stats import (
    aggregate_stats,
    numeric_stats,
    stats_to_json,
    video_stats,
)
from sieve.lerobot.video import PacketCopyWriter, PacketRun, VideoFileEncoder, probe_video_info
from sieve.outputs import MARKER, make_temp_dir, marker_content

__all__ = ["LeRobotV3Writer", "arrow_column", "tasks_table"]

logger = logging.getLogger(__name__)

_NUMERIC_DTYPES = {
    "float32": pa.float32(),
    "float64": pa.float64(),
    "float16": pa.float16(),
    "int64": pa.int64(),
    "int32": pa.int32(),
    "int16": pa.int16(),
    "int8": pa.int8(),
    "uint8": pa.uint8(),
    "bool": pa.bool_(),
}


def arrow_column(values: np.ndarray, dtype: str, shape: tuple[int, ...]) -> pa.Array:
    """A per-frame column as lerobot stores it: scalars for shape (1,), fixed-size lists else."""
    value_type = _NUMERIC_DTYPES[dtype]
    arr = np.asarray(values).astype(np.dtype(dtype), copy=False)
    if tuple(shape) == (1,):
        return pa.array(arr.reshape(-1), type=value_type)
    flat = pa.array(np.ascontiguousarray(arr).reshape(-1), type=value_type)
    if len(shape) == 1:
        return pa.FixedSizeListArray.from_arrays(flat, int(shape[0]))
    # 2-D+ features: nested fixed-size lists, innermost dimension last.
    out: pa.Array = flat
    for dim in reversed(shape[1:]):
        out = pa.FixedSizeListArray.from_arrays(out, int(dim))
    return pa.FixedSizeListArray.from_arrays(out, int(shape[0]))


def tasks_table(tasks: list[str]) -> pa.Table:
    """``meta/tasks.parquet`` as lerobot (pandas) writes it: the task string is the index."""
    table = pa.table(
        {
            "task_index": pa.array(range(len(tasks)), type=pa.int64()),
            "task": pa.array(tasks, type=pa.string()),
        }
    )
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": "task",
                "field_name": "task",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def _normalise_features(features: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for name, spec in features.items():
        if "dtype" not in spec or "shape" not in spec:
            raise ConfigError(f"feature {name!r} needs 'dtype' and 'shape', got {dict(spec)!r}")
        dtype = str(spec["dtype"])
        shape = [int(d) for d in spec["shape"]]
        if dtype not in _NUMERIC_DTYPES and dtype != "video":
            raise ConfigError(
                f"feature {name!r} has dtype {dtype!r}; the writer supports"
                f" {sorted(_NUMERIC_DTYPES)} and 'video'"
            )
        if dtype == "video" and (len(shape) != 3 or shape[2] != 3):
            raise ConfigError(f"video feature {name!r} needs shape [H, W, 3], got {shape}")
        entry: dict[str, Any] = {"dtype": dtype, "shape": shape, "names": spec.get("names")}
        if dtype == "video" and entry["names"] is None:
            entry["names"] = ["height", "width", "channels"]
        out[name] = entry
    for name, spec in layout.DEFAULT_FEATURES.items():
        out.setdefault(name, dict(spec))
    return out


@dataclass
class _CameraState:
    """The mp4 currently being filled for one camera."""

    key: str
    sink: VideoFileEncoder | PacketCopyWriter | None = None
    chunk_index: int = 0
    file_index: int = -1
    episodes_in_file: int = 0
    codec: str | None = None
    first_path: Path | None = None


@dataclass
class _DataState:
    writer: pq.ParquetWriter | None = None
    chunk_index: int = 0
    file_index: int = -1
    bytes_in_file: int = 0
    episodes_in_file: int = 0
    schema: pa.Schema | None = None


@dataclass
class _Episode:
    row: dict[str, Any] = field(default_factory=dict)
    stats: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)


def _next_file(chunk: int, file: int, chunks_size: int) -> tuple[int, int]:
    file += 1
    if file >= chunks_size:
        return chunk + 1, 0
    return chunk, file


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
        self.fps = int(fps)
        self.features = _normalise_features(features)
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
        self._episodes: list[_Episode] = []
        self._total_frames = 0
        self._data = _DataState()
        self._cams = {key: _CameraState(key) for key in self.cameras}
        self._extra_files: dict[str, bytes] = {}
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

    # --- episodes -------------------------------------------------------------------
    def add_episode(
        self,
        data: Mapping[str, np.ndarray],
        *,
        task: str,
        videos: Mapping[str, np.ndarray | PacketRun] | None = None,
        frame_samples: Mapping[str, np.ndarray] | None = None,
    ) -> int:
        """Append one episode; return its index.

        ``data`` holds every non-video feature as ``(T,)`` or ``(T, *shape)``; ``videos``
        holds every camera as uint8 ``(T, H, W, 3)`` frames (encoded here) or as a
        :class:`~sieve.lerobot.video.PacketRun` (copied without re-encoding). For copied
        cameras, ``frame_samples`` may give a few decoded frames for the video stats.
        """
        tmp = self.tmp_root
        ep = len(self._episodes)
        videos = dict(videos or {})
        length = self._check_episode(ep, data, videos)
        task_index = self._tasks.setdefault(str(task), len(self._tasks))

        # ---- parquet rows
        columns: dict[str, pa.Array] = {}
        stats: dict[str, dict[str, np.ndarray]] = {}
        for name in self.data_columns:
            spec = self.features[name]
            values = np.asarray(data[name])
            columns[name] = arrow_column(values, spec["dtype"], tuple(spec["shape"]))
            stats[name] = numeric_stats(values.reshape(length, -1).astype(np.float64))
        frame_index = np.arange(length, dtype=np.int64)
        index_values: dict[str, np.ndarray] = {
            "timestamp": (frame_index / self.fps).astype(np.float32),
            "frame_index": frame_index,
            "episode_index": np.full(length, ep, dtype=np.int64),
            "index": frame_index + self._total_frames,
            "task_index": np.full(length, task_index, dtype=np.int64),
        }
        for name, values in index_values.items():
            spec = self.features[name]
            columns[name] = arrow_column(values, spec["dtype"], tuple(spec["shape"]))
            stats[name] = numeric_stats(values.reshape(length, 1).astype(np.float64))
        order = [k for k in self.features if k in columns]
        table = pa.table({k: columns[k] for k in order})
        chunk, file = self._write_rows(table)

        row: dict[str, Any] = {
            "episode_index": ep,
            "tasks": [str(task)],
            "length": length,
            "data/chunk_index": chunk,
            "data/file_index": file,
            "dataset_from_index": self._total_frames,
            "dataset_to_index": self._total_frames + length,
        }
        # ---- videos
        for key in self.cameras:
            clip = videos[key]
            cam_chunk, cam_file, t0, t1 = self._write_video(key, clip, length)
            row[layout.video_column(key, "chunk_index")] = cam_chunk
            row[layout.video_column(key, "file_index")] = cam_file
            row[layout.video_column(key, "from_timestamp")] = t0
            row[layout.video_column(key, "to_timestamp")] = t1
            if isinstance(clip, np.ndarray):
                stats[key] = video_stats(clip)
            elif frame_samples is not None and key in frame_samples:
                stats[key] = video_stats(np.asarray(frame_samples[key]))
                stats[key]["count"] = np.array([length], dtype=np.int64)
        row["meta/episodes/chunk_index"] = 0
        row["meta/episodes/file_index"] = 0
        self._episodes.append(_Episode(row=row, stats=stats))
        self._total_frames += length
        logger.debug("wrote episode %d (%d frames) to %s", ep, length, tmp)
        return ep

    def _check_episode(
        self, ep: int, data: Mapping[str, np.ndarray], videos: Mapping[str, Any]
    ) -> int:
        missing = [k for k in self.data_columns if k not in data]
        if missing:
            raise EpisodeDataError(
                f"episode {ep}: missing column(s) {missing}; the features declare"
                f" {self.data_columns}"
            )
        unknown = [k for k in data if k not in self.features or k in layout.INDEX_COLUMNS]
        if unknown:
            raise EpisodeDataError(
                f"episode {ep}: column(s) {unknown} are not declared features (or are written"
                f" by the writer itself); declared: {self.data_columns}"
            )
        lengths = {k: len(np.asarray(data[k])) for k in self.data_columns}
        if not lengths:
            raise EpisodeDataError("the dataset declares no data columns (e.g. observation.state)")
        length = next(iter(lengths.values()))
        if len(set(lengths.values())) != 1:
            raise EpisodeDataError(f"episode {ep}: columns have different lengths {lengths}")
        if length == 0:
            raise EpisodeDataError(f"episode {ep} is empty (0 frames); drop it before writing")
        for k in self.data_columns:
            shape = tuple(self.features[k]["shape"])
            got = np.asarray(data[k]).shape[1:]
            if got != shape and not (shape == (1,) and got == ()):
                raise EpisodeDataError(
                    f"episode {ep}: column {k!r} has per-frame shape {got},"
                    f" the feature says {shape}"
                )
        missing_v = [k for k in self.cameras if k not in videos]
        extra_v = [k for k in videos if k not in self.cameras]
        if missing_v or extra_v:
            raise EpisodeDataError(
                f"episode {ep}: videos for cameras {sorted(videos)} given, the features declare"
                f" {self.cameras}"
            )
        for k in self.cameras:
            clip = videos[k]
            n = clip.num_frames if isinstance(clip, PacketRun) else len(clip)
            if n != length:
                raise EpisodeDataError(
                    f"episode {ep}: camera {k!r} has {n} frames, the data columns have {length}"
                )
            if isinstance(clip, np.ndarray):
                h, w, _ = self.features[k]["shape"]
                if clip.shape[1:] != (h, w, 3) or clip.dtype != np.uint8:
                    raise EpisodeDataError(
                        f"episode {ep}: camera {k!r} frames are {clip.dtype} {clip.shape[1:]},"
                        f" the feature says uint8 {(h, w, 3)}"
                    )
        return length

    def _write_rows(self, table: pa.Table) -> tuple[int, int]:
        state = self._data
        full = state.writer is not None and (
            state.bytes_in_file >= self.data_file_size_mb * 1e6
            or (
                self.episodes_per_file is not None
                and state.episodes_in_file >= self.episodes_per_file
            )
        )
        if state.writer is None or full:
            if state.writer is not None:
                state.writer.close()
            state.chunk_index, state.file_index = (
                (0, 0)
                if state.file_index < 0
                else _next_file(state.chunk_index, state.file_index, self.chunks_size)
            )
            path = self.tmp_root / layout.data_path_v3(state.chunk_index, state.file_index)
            path.parent.mkdir(parents=True, exist_ok=True)
            state.schema = table.schema
            state.writer = pq.ParquetWriter(str(path), table.schema, compression="snappy")
            state.bytes_in_file = 0
            state.episodes_in_file = 0
        state.writer.write_table(table)  # one row group per episode
        state.bytes_in_file += table.nbytes
        state.episodes_in_file += 1
        return state.chunk_index, state.file_index

    def _write_video(
        self, key: str, clip: np.ndarray | PacketRun, length: int
    ) -> tuple[int, int, float, float]:
        cam = self._cams[key]
        sink = cam.sink
        need_new = sink is None
        if sink is not None:
            size_mb = sink.path.stat().st_size / 1e6 if sink.path.exists() else 0.0
            if size_mb >= self.video_file_size_mb or (
                self.episodes_per_file is not None
                and cam.episodes_in_file >= self.episodes_per_file
            ):
                need_new = True
            elif isinstance(clip, PacketRun):
                need_new = not (isinstance(sink, PacketCopyWriter) and sink.accepts(clip))
            else:
                need_new = not isinstance(sink, VideoFileEncoder)
        if need_new:
            if sink is not None:
                sink.close()
            cam.chunk_index, cam.file_index = (
                (0, 0)
                if cam.file_index < 0
                else _next_file(cam.chunk_index, cam.file_index, self.chunks_size)
            )
            path = self.tmp_root / layout.video_path_v3(key, cam.chunk_index, cam.file_index)
            if cam.first_path is None:
                cam.first_path = path
            if isinstance(clip, PacketRun):
                sink = PacketCopyWriter(path, clip.stream, fps=self.fps)
            else:
                h, w, _ = self.features[key]["shape"]
                sink = VideoFileEncoder(
                    path, fps=self.fps, width=w, height=h, vcodec=self.vcodec, crf=self.crf
                )
            cam.sink = sink
            cam.episodes_in_file = 0
        assert sink is not None
        if isinstance(clip, PacketRun):
            assert isinstance(sink, PacketCopyWriter)
            t0, t1 = sink.add_run(clip)
        else:
            assert isinstance(sink, VideoFileEncoder)
            t0, t1 = sink.add_frames(clip)
        cam.episodes_in_file += 1
        return cam.chunk_index, cam.file_index, t0, t1

    def add_meta_file(self, relpath: str, content: bytes | str | dict[str, Any]) -> None:
        """Write an extra file (e.g. ``meta/sieve_export.json``) into the dataset."""
        if isinstance(content, dict):
            content = json.dumps(content, indent=2)
        if isinstance(content, str):
            content = content.encode()
        self._extra_files[relpath] = content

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
            for relpath, content in self._extra_files.items():
                path = tmp / relpath
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(content)
            (tmp / MARKER).write_text(marker_content("write"), encoding="utf-8")
            self._move_into_place(tmp)
        except BaseException:
            self.abort()
            raise
        self._finished = True
        logger.info(
            "wrote LeRobot v3.0 dataset %s: %d episodes, %d frames",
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
            shutil.rmtree(self._tmp, ignore_errors=True)
        self._finished = True

    def _move_into_place(self, tmp: Path) -> None:
        if self.root.exists():
            if not self.overwrite:
                raise DatasetFormatError(f"{self.root} appeared while writing; not replacing it")
            trash = make_temp_dir(self.root.parent, self.root.name, kind="old")
            os.replace(self.root, trash / "old")
            os.replace(tmp, self.root)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.replace(tmp, self.root)

    def _write_meta(self, tmp: Path) -> None:
        tasks = sorted(self._tasks, key=self._tasks.__getitem__)
        (tmp / "meta").mkdir(parents=True, exist_ok=True)
        pq.write_table(tasks_table(tasks), tmp / layout.TASKS_PARQUET)

        # episodes table: bookkeeping columns, then per-episode stats (flattened)
        rows = [e.row for e in self._episodes]
        cols: dict[str, pa.Array] = {}
        for name in rows[0]:
            values = [r[name] for r in rows]
            if name == "tasks":
                cols[name] = pa.array(values, type=pa.list_(pa.string()))
            elif name.endswith("timestamp"):
                cols[name] = pa.array(values, type=pa.float64())
            else:
                cols[name] = pa.array(values, type=pa.int64())
        stat_keys = sorted(set.intersection(*(set(e.stats) for e in self._episodes)))
        for feat in stat_keys:
            for stat in self._episodes[0].stats[feat]:
                values = [np.asarray(e.stats[feat][stat]).tolist() for e in self._episodes]
                cols[f"stats/{feat}/{stat}"] = pa.array(values)
        ep_path = tmp / layout.episodes_path_v3(0, 0)
        ep_path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(cols), ep_path)

        stats = aggregate_stats([e.stats for e in self._episodes])
        (tmp / layout.STATS_PATH).write_text(json.dumps(stats_to_json(stats), indent=2))

        features = {k: dict(v) for k, v in self.features.items()}
        for key in self.cameras:
            first = self._cams[key].first_path
            if first is not None:
                features[key]["info"] = probe_video_info(first)
        info = {
            "codebase_version": layout.CODEBASE_V3,
            "robot_type": self.robot_type,
            "total_episodes": len(self._episodes),
            "total_frames": self._total_frames,
            "total_tasks": len(tasks),
            "chunks_size": self.chunks_size,
            "data_files_size_in_mb": max(1, round(self.data_file_size_mb)),
            "video_files_size_in_mb": max(1, round(self.video_file_size_mb)),
            "fps": self.fps,
            "splits": {"train": f"0:{len(self._episodes)}"},
            "data_path": layout.DATA_PATH_V3,
            "video_path": layout.VIDEO_PATH_V3 if self.cameras else None,
            "features": features,
        }
        (tmp / layout.INFO_PATH).write_text(json.dumps(info, indent=4))

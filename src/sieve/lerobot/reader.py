"""Read LeRobot datasets (v2.0, v2.1, v3.0) episode by episode with pyarrow and PyAV.

``open_dataset(root)`` reads only the metadata (``meta/``). Episode data is read on demand:
for v3.0 only the parquet row groups that hold the asked episode (and only the asked
columns); for v2.x the episode's own parquet file. Video frames are decoded from the
camera's mp4 at the episode-relative frame indices asked for (v3.0: offset by the
episode's ``from_timestamp`` inside the shared file), seeking to the nearest keyframe.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sieve.errors import DatasetFormatError, EpisodeDataError, VideoError
from sieve.lerobot import layout
from sieve.lerobot.video import VideoReaderCache, decode_at_timestamps, read_packet_run

__all__ = ["EpisodeInfo", "FeatureInfo", "LeRobotReader", "VideoRef", "open_dataset"]

logger = logging.getLogger(__name__)

_NUMERIC = {
    "float16",
    "float32",
    "float64",
    "int8",
    "int16",
    "int32",
    "int64",
    "uint8",
    "uint16",
    "uint32",
    "uint64",
    "bool",
}


@dataclass(frozen=True)
class FeatureInfo:
    """One feature of ``meta/info.json``."""

    name: str
    dtype: str
    shape: tuple[int, ...]
    names: Any = None

    @property
    def is_video(self) -> bool:
        return self.dtype == "video"

    @property
    def is_numeric(self) -> bool:
        return self.dtype in _NUMERIC


@dataclass(frozen=True)
class VideoRef:
    """Where one camera's frames of one episode live."""

    path: str  # relative to the dataset root
    from_timestamp: float
    to_timestamp: float | None


@dataclass(frozen=True)
class EpisodeInfo:
    """Where one episode lives on disk."""

    index: int
    length: int
    tasks: tuple[str, ...]
    data_path: str  # relative to the dataset root
    row_start: int  # first row inside data_path
    row_stop: int  # one past the last row
    videos: dict[str, VideoRef] = field(default_factory=dict)


def _load_json(path: Path, what: str) -> Any:
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DatasetFormatError(f"{path} is not valid JSON ({exc}); {what}") from exc


def _load_jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        raise DatasetFormatError(
            f"{path} is missing; a LeRobot v2.x dataset lists its episodes and tasks in"
            f" {layout.EPISODES_JSONL} and {layout.TASKS_JSONL}"
        )
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError as exc:
            raise DatasetFormatError(f"{path}, line {n}: not valid JSON ({exc})") from exc
    return rows


def _column_to_numpy(column: pa.ChunkedArray | pa.Array, name: str, what: str) -> np.ndarray:
    """A parquet column as (T,) or (T, d...) numpy."""
    if isinstance(column, pa.ChunkedArray):
        column = column.combine_chunks() if column.num_chunks != 1 else column.chunk(0)
    if column.null_count:
        raise EpisodeDataError(f"{what}: column {name!r} has {column.null_count} missing values")
    typ = column.type
    if pa.types.is_fixed_size_list(typ) or pa.types.is_list(typ) or pa.types.is_large_list(typ):
        n = len(column)
        inner = _column_to_numpy(column.flatten(), name, what)
        if n == 0:
            return inner.reshape((0, *inner.shape[1:]))
        if len(inner) % n:
            raise EpisodeDataError(f"{what}: column {name!r} has rows of different lengths")
        return inner.reshape((n, len(inner) // n, *inner.shape[1:]))
    if not (pa.types.is_integer(typ) or pa.types.is_floating(typ) or pa.types.is_boolean(typ)):
        raise EpisodeDataError(f"{what}: column {name!r} has type {typ}, not a numeric column")
    return np.asarray(column.to_numpy(zero_copy_only=False))


class LeRobotReader:
    """A LeRobot dataset on disk. Build it with :func:`open_dataset`."""

    def __init__(
        self,
        root: Path,
        *,
        version: str,
        info: dict[str, Any],
        episodes: dict[int, EpisodeInfo],
        tasks: list[str],
        features: dict[str, FeatureInfo],
    ) -> None:
        self.root = root
        self.version = version
        self.info = info
        self.fps = float(info["fps"])
        self.robot_type: str | None = info.get("robot_type")
        self.features = features
        self.tasks = tasks
        self._episodes = episodes
        self.episode_indices = np.array(sorted(episodes), dtype=np.int64)
        self.cameras = [k for k, f in features.items() if f.is_video]
        self.numeric_columns = [
            k for k, f in features.items() if f.is_numeric and k not in layout.INDEX_COLUMNS
        ]
        self._pf_path: Path | None = None
        self._pf: pq.ParquetFile | None = None
        self._pf_offsets: np.ndarray | None = None
        self._videos = VideoReaderCache()
        self._checked_video: set[tuple[int, str]] = set()

    # --- metadata -------------------------------------------------------------------
    @property
    def num_episodes(self) -> int:
        return len(self._episodes)

    @property
    def num_frames(self) -> int:
        return int(sum(e.length for e in self._episodes.values()))

    def episode(self, ep: int) -> EpisodeInfo:
        """The on-disk location of episode ``ep``."""
        try:
            return self._episodes[int(ep)]
        except (KeyError, ValueError, TypeError):
            lo, hi = (
                (int(self.episode_indices[0]), int(self.episode_indices[-1]))
                if len(self.episode_indices)
                else (0, -1)
            )
            raise EpisodeDataError(
                f"episode {ep!r} does not exist in {self.root}: it has {self.num_episodes}"
                f" episodes, indices {lo}..{hi}"
            ) from None

    def episode_length(self, ep: int) -> int:
        return self.episode(ep).length

    def episode_task(self, ep: int) -> str:
        tasks = self.episode(ep).tasks
        return tasks[0] if tasks else ""

    def summary(self) -> dict[str, Any]:
        """A JSON-able description of the dataset."""
        lengths = np.array([e.length for e in self._episodes.values()], dtype=np.int64)
        return {
            "root": str(self.root),
            "version": self.version,
            "fps": self.fps,
            "robot_type": self.robot_type,
            "episodes": self.num_episodes,
            "frames": self.num_frames,
            "episode_length": {
                "min": int(lengths.min()) if len(lengths) else 0,
                "max": int(lengths.max()) if len(lengths) else 0,
                "mean": float(lengths.mean()) if len(lengths) else 0.0,
            },
            "tasks": list(self.tasks),
            "cameras": list(self.cameras),
            "numeric_columns": list(self.numeric_columns),
            "features": {
                k: {"dtype": f.dtype, "shape": list(f.shape), "names": f.names}
                for k, f in self.features.items()
            },
            "fingerprint": self.fingerprint(),
        }

    def fingerprint(self) -> str:
        """A stable hash of the metadata (version, fps, features, episodes, tasks)."""
        payload = {
            "version": self.version,
            "fps": self.fps,
            "features": {k: [f.dtype, list(f.shape)] for k, f in sorted(self.features.items())},
            "episodes": [
                [e.index, e.length, list(e.tasks)] for _, e in sorted(self._episodes.items())
            ],
            "tasks": self.tasks,
        }
        blob = json.dumps(payload, sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()[:20]

    # --- numeric data ---------------------------------------------------------------
    def _parquet(self, rel: str) -> tuple[pq.ParquetFile, np.ndarray]:
        path = self.root / rel
        if self._pf is None or self._pf_path != path:
            if not path.is_file():
                raise DatasetFormatError(
                    f"data file {path} is missing; the dataset is incomplete (re-download it)"
                )
            try:
                pf = pq.ParquetFile(path)
            except (pa.ArrowInvalid, OSError) as exc:
                raise DatasetFormatError(
                    f"data file {path} is not a readable parquet file ({exc})"
                ) from exc
            rows = [pf.metadata.row_group(i).num_rows for i in range(pf.metadata.num_row_groups)]
            self._pf, self._pf_path = pf, path
            self._pf_offsets = np.concatenate([[0], np.cumsum(rows)]).astype(np.int64)
        assert self._pf is not None
        assert self._pf_offsets is not None
        return self._pf, self._pf_offsets

    def _resolve_columns(
        self, ep: int, columns: Sequence[str] | None, schema: pa.Schema
    ) -> list[str]:
        if columns is None:
            return list(self.numeric_columns)
        if isinstance(columns, str):
            columns = [columns]
        present = set(schema.names)
        missing = [c for c in columns if c not in present]
        if missing:
            available = [
                c for c in schema.names if c in self.features and self.features[c].is_numeric
            ]
            raise EpisodeDataError(
                f"episode {ep}: column(s) {missing} do not exist in {self.root}; the numeric"
                f" columns are {available}"
            )
        return list(columns)

    def read_episode(self, ep: int, columns: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """The asked columns (default: :attr:`numeric_columns`) of episode ``ep``.

        Each value is ``(T,)`` for scalar columns or ``(T, d)`` for vector columns.
        """
        info = self.episode(ep)
        what = f"episode {info.index} ({info.data_path})"
        if info.length == 0:
            raise EpisodeDataError(
                f"episode {info.index} is empty (length 0 in the episode metadata); drop it from"
                " the dataset or pass the other episodes explicitly"
            )
        pf, offsets = self._parquet(info.data_path)
        cols = self._resolve_columns(info.index, columns, pf.schema_arrow)
        read_cols = (
            list(dict.fromkeys([*cols, "episode_index"]))
            if "episode_index" in pf.schema_arrow.names
            else cols
        )
        stop = min(info.row_stop, int(offsets[-1]))
        first = int(np.searchsorted(offsets, info.row_start, side="right") - 1)
        last = int(np.searchsorted(offsets, stop, side="left"))
        groups = list(range(max(first, 0), max(last, first + 1)))
        groups = [g for g in groups if g < pf.metadata.num_row_groups]
        table = (
            pf.read_row_groups(groups, columns=read_cols)
            if groups
            else pf.schema_arrow.empty_table()
        )
        base = int(offsets[groups[0]]) if groups else 0
        table = table.slice(info.row_start - base, info.row_stop - info.row_start)
        if "episode_index" in table.column_names:
            ep_col = table.column("episode_index").to_numpy()
            if len(ep_col) != info.length or (len(ep_col) and (ep_col != info.index).any()):
                table = self._read_by_filter(info, read_cols)
        if table.num_rows == 0:
            raise EpisodeDataError(
                f"{what} has no rows in its parquet file; the episode is empty or the"
                " metadata points at the wrong file"
            )
        if table.num_rows != info.length:
            raise EpisodeDataError(
                f"{what}: the parquet holds {table.num_rows} rows, the episode metadata says"
                f" {info.length}; the dataset metadata is out of date"
            )
        return {c: _column_to_numpy(table.column(c), c, what) for c in cols}

    def _read_by_filter(self, info: EpisodeInfo, columns: list[str]) -> pa.Table:
        """Slow path: the row range in the metadata is off, select rows by episode_index."""
        logger.warning(
            "episode %d: rows %d..%d of %s are not this episode; selecting by episode_index",
            info.index,
            info.row_start,
            info.row_stop,
            info.data_path,
        )
        table = pq.read_table(
            self.root / info.data_path,
            columns=columns,
            filters=[("episode_index", "=", info.index)],
        )
        return table

    def iter_episodes(
        self, columns: Sequence[str] | None = None, episodes: Iterable[int] | None = None
    ) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
        """Yield ``(episode_index, columns)`` one episode at a time (sorted unless given)."""
        order = self.episode_indices.tolist() if episodes is None else [int(e) for e in episodes]
        for ep in order:
            yield ep, self.read_episode(ep, columns)

    # --- video ----------------------------------------------------------------------
    def _camera(self, ep: int, camera: str) -> VideoRef:
        info = self.episode(ep)
        if camera not in self.cameras:
            raise EpisodeDataError(
                f"camera {camera!r} does not exist in {self.root}; the cameras are {self.cameras}"
            )
        ref = info.videos.get(camera)
        if ref is None:
            raise DatasetFormatError(
                f"episode {ep}: the episode metadata has no video entry for camera {camera!r}"
            )
        return ref

    def video_path(self, ep: int, camera: str) -> Path:
        return self.root / self._camera(ep, camera).path

    def video_frame_count(self, ep: int, camera: str) -> int:
        """Frames of ``camera`` in episode ``ep`` as the mp4 holds them (demuxed, not decoded)."""
        ref = self._camera(ep, camera)
        path = self.root / ref.path
        container = self._videos.get(path)
        stream = container.streams.video[0]
        if self.version != layout.CODEBASE_V3 and stream.frames:
            return int(stream.frames)
        to_ts = ref.to_timestamp if ref.to_timestamp is not None else float("inf")
        try:
            run = read_packet_run(container, ref.from_timestamp, to_ts, fps=self.fps)
        except Exception as exc:
            self._videos.discard(path)
            raise VideoError(
                f"episode {ep}: cannot demux {path} ({exc}); the mp4 is corrupt"
            ) from exc
        return run.num_frames

    def _check_video(self, ep: int, camera: str) -> None:
        key = (ep, camera)
        if key in self._checked_video:
            return
        n = self.video_frame_count(ep, camera)
        length = self.episode_length(ep)
        if n != length:
            raise VideoError(
                f"episode {ep}, camera {camera!r}: the video {self.video_path(ep, camera)} has {n}"
                f" frames for this episode but the parquet has {length} rows; re-encode the"
                " video or fix the episode metadata"
            )
        self._checked_video.add(key)

    def read_frames(
        self, ep: int, camera: str, frame_indices: Sequence[int] | np.ndarray
    ) -> np.ndarray:
        """Decoded frames ``uint8 (n, H, W, 3)`` at episode-relative ``frame_indices``."""
        ref = self._camera(ep, camera)
        length = self.episode_length(ep)
        if length == 0:
            raise EpisodeDataError(f"episode {ep} is empty (0 frames); it has no video frames")
        idx = np.asarray(frame_indices, dtype=np.int64).reshape(-1)
        bad = idx[(idx < 0) | (idx >= length)]
        if len(bad):
            raise EpisodeDataError(
                f"episode {ep}: frame indices {bad[:5].tolist()} are outside 0..{length - 1}"
            )
        self._check_video(ep, camera)
        path = self.root / ref.path
        container = self._videos.get(path)
        timestamps = ref.from_timestamp + idx / self.fps
        try:
            return decode_at_timestamps(
                container,
                timestamps,
                fps=self.fps,
                what=f"episode {ep}, camera {camera!r} ({path})",
            )
        except VideoError:
            self._videos.discard(path)
            raise

    # --- lifetime -------------------------------------------------------------------
    def close(self) -> None:
        self._videos.close()
        self._pf = None
        self._pf_path = None

    def __enter__(self) -> LeRobotReader:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return (
            f"LeRobotReader({str(self.root)!r}, version={self.version},"
            f" episodes={self.num_episodes},"
            f" frames={self.num_frames}, cameras={self.cameras})"
        )


# --- opening -----------------------------------------------------------------------------


def _features(info: dict[str, Any], info_path: Path) -> dict[str, FeatureInfo]:
    raw = info.get("features")
    if not isinstance(raw, dict) or not raw:
        raise DatasetFormatError(f"{info_path} has no 'features' mapping; the metadata is corrupt")
    out = {}
    for name, spec in raw.items():
        if not isinstance(spec, dict) or "dtype" not in spec:
            raise DatasetFormatError(f"{info_path}: feature {name!r} has no dtype")
        shape = tuple(int(d) for d in spec.get("shape") or (1,))
        out[name] = FeatureInfo(
            name=name, dtype=str(spec["dtype"]), shape=shape, names=spec.get("names")
        )
    return out


def _load_v2(
    root: Path, info: dict[str, Any], cameras: list[str]
) -> tuple[dict[int, EpisodeInfo], list[str]]:
    chunks_size = int(info.get("chunks_size") or layout.DEFAULT_CHUNK_SIZE)
    data_tpl = info.get("data_path") or layout.DATA_PATH_V2
    video_tpl = info.get("video_path") or layout.VIDEO_PATH_V2
    task_rows = _load_jsonl(root / layout.TASKS_JSONL)
    tasks_by_index = {int(r["task_index"]): str(r["task"]) for r in task_rows}
    tasks = [tasks_by_index[i] for i in sorted(tasks_by_index)]
    episodes: dict[int, EpisodeInfo] = {}
    for row in _load_jsonl(root / layout.EPISODES_JSONL):
        try:
            ep = int(row["episode_index"])
            length = int(row["length"])
        except (KeyError, TypeError, ValueError) as exc:
            raise DatasetFormatError(
                f"{root / layout.EPISODES_JSONL}: entry {row!r} lacks episode_index/length"
            ) from exc
        videos = {
            cam: VideoRef(
                path=layout.video_path_v2(ep, cam, chunks_size, video_tpl),
                from_timestamp=0.0,
                to_timestamp=None,
            )
            for cam in cameras
        }
        episodes[ep] = EpisodeInfo(
            index=ep,
            length=length,
            tasks=tuple(str(t) for t in row.get("tasks") or ()),
            data_path=layout.data_path_v2(ep, chunks_size, data_tpl),
            row_start=0,
            row_stop=length,
            videos=videos,
        )
    return episodes, tasks


def _load_tasks_v3(root: Path) -> list[str]:
    path = root / layout.TASKS_PARQUET
    if not path.is_file():
        raise DatasetFormatError(f"{path} is missing; a LeRobot v3.0 dataset lists its tasks there")
    table = pq.read_table(path)
    name = "task" if "task" in table.column_names else None
    if name is None:
        meta = table.schema.pandas_metadata or {}
        idx = [c for c in meta.get("index_columns", []) if isinstance(c, str)]
        name = (
            idx[0]
            if idx
            else ("__index_level_0__" if "__index_level_0__" in table.column_names else None)
        )
    if name is None or "task_index" not in table.column_names:
        raise DatasetFormatError(
            f"{path} has columns {table.column_names}; expected task_index and the task text"
        )
    order = np.argsort(table.column("task_index").to_numpy())
    texts = table.column(name).to_pylist()
    return [str(texts[i]) for i in order]


def _load_v3(
    root: Path, info: dict[str, Any], cameras: list[str]
) -> tuple[dict[int, EpisodeInfo], list[str]]:
    tasks = _load_tasks_v3(root)
    ep_dir = root / layout.EPISODES_DIR_V3
    files = sorted(ep_dir.glob("chunk-*/file-*.parquet"))
    if not files:
        raise DatasetFormatError(
            f"no episode metadata under {ep_dir}; a LeRobot v3.0 dataset lists its episodes in"
            f" {layout.EPISODES_PATH_V3}"
        )
    needed = [
        "episode_index",
        "length",
        "tasks",
        "data/chunk_index",
        "data/file_index",
        "dataset_from_index",
        "dataset_to_index",
    ]
    for cam in cameras:
        needed += [
            layout.video_column(cam, f)
            for f in ("chunk_index", "file_index", "from_timestamp", "to_timestamp")
        ]
    tables = []
    for path in files:
        names = pq.read_schema(path).names
        missing = [c for c in needed if c not in names]
        if missing:
            raise DatasetFormatError(f"{path} lacks the episode columns {missing}")
        tables.append(pq.read_table(path, columns=needed))
    table = pa.concat_tables(tables)
    cols = {c: table.column(c).to_pylist() for c in needed}
    data_tpl = info.get("data_path") or layout.DATA_PATH_V3
    video_tpl = info.get("video_path") or layout.VIDEO_PATH_V3
    # First global row of each data file = smallest dataset_from_index of its episodes.
    file_start: dict[tuple[int, int], int] = {}
    for i in range(table.num_rows):
        key = (int(cols["data/chunk_index"][i]), int(cols["data/file_index"][i]))
        start = int(cols["dataset_from_index"][i])
        file_start[key] = min(file_start.get(key, start), start)
    episodes: dict[int, EpisodeInfo] = {}
    for i in range(table.num_rows):
        ep = int(cols["episode_index"][i])
        key = (int(cols["data/chunk_index"][i]), int(cols["data/file_index"][i]))
        start = int(cols["dataset_from_index"][i]) - file_start[key]
        stop = int(cols["dataset_to_index"][i]) - file_start[key]
        videos = {}
        for cam in cameras:
            videos[cam] = VideoRef(
                path=layout.video_path_v3(
                    cam,
                    int(cols[layout.video_column(cam, "chunk_index")][i]),
                    int(cols[layout.video_column(cam, "file_index")][i]),
                    video_tpl,
                ),
                from_timestamp=float(cols[layout.video_column(cam, "from_timestamp")][i]),
                to_timestamp=float(cols[layout.video_column(cam, "to_timestamp")][i]),
            )
        episodes[ep] = EpisodeInfo(
            index=ep,
            length=int(cols["length"][i]),
            tasks=tuple(str(t) for t in cols["tasks"][i] or ()),
            data_path=layout.data_path_v3(key[0], key[1], data_tpl),
            row_start=start,
            row_stop=stop,
            videos=videos,
        )
    return episodes, tasks


def open_dataset(root: str | os.PathLike[str]) -> LeRobotReader:
    """Open the LeRobot dataset at ``root`` (the directory holding ``meta/``)."""
    root = Path(root).expanduser()
    info_path = root / layout.INFO_PATH
    if not info_path.is_file():
        hint = ""
        if root.is_dir() and (root / "info.json").is_file():
            hint = " (found info.json directly under it: pass the parent directory)"
        raise DatasetFormatError(
            f"{info_path} is missing: {root} is not a LeRobot dataset root{hint}; pass the"
            " directory that contains meta/, data/ and videos/"
        )
    info = _load_json(info_path, "re-download the dataset metadata")
    if not isinstance(info, dict):
        raise DatasetFormatError(f"{info_path} does not hold a JSON object")
    version = str(info.get("codebase_version", ""))
    if version not in layout.SUPPORTED_VERSIONS:
        raise DatasetFormatError(
            f"{info_path}: codebase_version {version or '(missing)'!r} is not supported;"
            f" SIEVE reads {', '.join(layout.SUPPORTED_VERSIONS)} (convert older datasets with"
            " lerobot's conversion scripts)"
        )
    if not info.get("fps") or float(info["fps"]) <= 0:
        raise DatasetFormatError(
            f"{info_path}: fps is missing or not positive ({info.get('fps')!r})"
        )
    features = _features(info, info_path)
    cameras = [k for k, f in features.items() if f.is_video]
    loader = _load_v3 if version == layout.CODEBASE_V3 else _load_v2
    episodes, tasks = loader(root, info, cameras)
    if not episodes:
        raise DatasetFormatError(f"{root} lists no episodes")
    reader = LeRobotReader(
        root, version=version, info=info, episodes=episodes, tasks=tasks, features=features
    )
    logger.debug("opened %r", reader)
    return reader

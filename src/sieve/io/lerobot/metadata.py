"""The metadata of a LeRobot dataset (``meta/``) for v2.0, v2.1 and v3.0.

:func:`load_metadata` reads ``meta/info.json``, detects the version and lists every
episode with where its rows and videos are; :mod:`sieve.io.lerobot.reader` reads the data.
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from sieve.errors import DatasetFormatError
from sieve.io import names
from sieve.io.episodes import EpisodeInfo, FeatureInfo, VideoRef
from sieve.io.lerobot import layout

__all__ = ["DatasetMetadata", "EpisodeInfo", "FeatureInfo", "VideoRef", "load_metadata"]

# the camera mapping of every episode of a dataset without video (read-only, so sharable)
_NO_VIDEOS: Mapping[str, VideoRef] = MappingProxyType({})


def _one_of(
    seen: dict[tuple[str, ...], tuple[str, ...]], tasks: tuple[str, ...]
) -> tuple[str, ...]:
    """The tuple equal to ``tasks`` that an earlier episode already holds, if any."""
    return seen.setdefault(tasks, tasks)


# What a corrupt metadata file raises while it is parsed: turned into a DatasetFormatError
# that names the file, never a traceback.
_PARSE_ERRORS = (
    pa.ArrowException,
    ValueError,  # includes json.JSONDecodeError and UnicodeDecodeError
    TypeError,
    KeyError,
    IndexError,
    OverflowError,
    AttributeError,
)


@contextlib.contextmanager
def reading(path: Path, what: str = "the dataset metadata is corrupt") -> Iterator[None]:
    """Turn a parse failure inside the block into a DatasetFormatError naming ``path``."""
    try:
        yield
    except DatasetFormatError:
        raise
    except _PARSE_ERRORS as exc:
        detail = " ".join(str(exc).split())[:200]
        raise DatasetFormatError(
            f"{path} cannot be read ({type(exc).__name__}: {detail}); {what}: re-download or"
            " re-convert the dataset"
        ) from exc


def _load_json(path: Path, what: str) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as exc:
        raise DatasetFormatError(f"{path} is not a text file ({exc.reason}); {what}") from exc
    except json.JSONDecodeError as exc:
        raise DatasetFormatError(f"{path} is not valid JSON ({exc}); {what}") from exc


def _load_jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        raise DatasetFormatError(
            f"{path} is missing; a LeRobot v2.x dataset lists its episodes and tasks in"
            f" {layout.EPISODES_JSONL} and {layout.TASKS_JSONL}"
        )
    rows = []
    with reading(path):
        text = path.read_text(encoding="utf-8")
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as exc:
            raise DatasetFormatError(f"{path}, line {n}: not valid JSON ({exc})") from exc
        if not isinstance(row, dict):
            raise DatasetFormatError(f"{path}, line {n}: expected a JSON object, got {row!r:.60}")
        rows.append(row)
    return rows


@dataclass(frozen=True)
class DatasetMetadata:
    """What ``meta/`` says about a dataset, checked."""

    root: Path
    version: str
    info: dict[str, Any]
    episodes: dict[int, EpisodeInfo]
    tasks: list[str]
    features: dict[str, FeatureInfo]
    #: the task table as written: ``{task_index: text}`` (``tasks`` is its texts in index
    #: order); the per-frame ``task_index`` column points into it
    task_by_index: dict[int, str] = field(default_factory=dict)


def _features(info: dict[str, Any], info_path: Path) -> dict[str, FeatureInfo]:
    raw = info.get("features")
    if not isinstance(raw, dict) or not raw:
        raise DatasetFormatError(f"{info_path} has no 'features' mapping; the metadata is corrupt")
    out = {}
    for name, spec in raw.items():
        if not isinstance(spec, dict) or "dtype" not in spec:
            raise DatasetFormatError(f"{info_path}: feature {name!r} has no dtype")
        shape_spec = spec.get("shape") or (1,)
        if not isinstance(shape_spec, (list, tuple)) or not all(
            isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape_spec
        ):
            raise DatasetFormatError(
                f"{info_path}: feature {name!r} has shape {shape_spec!r}; expected a list of"
                " non-negative integers"
            )
        if not isinstance(spec["dtype"], str):
            raise DatasetFormatError(
                f"{info_path}: feature {name!r} has dtype {spec['dtype']!r}; expected a string"
            )
        shape = tuple(shape_spec)
        if spec["dtype"] == "video":  # a camera's key is a folder name of its videos
            names.check_component(name, "the camera key", info_path)
        out[name] = FeatureInfo(
            name=name, dtype=str(spec["dtype"]), shape=shape, names=spec.get("names")
        )
    return out


# the integer fields of each version's path templates (``video_key`` is the camera's key)
_V2_FIELDS = ("episode_chunk", "episode_index")
_V3_FIELDS = ("chunk_index", "file_index")
# chunk and file indices above this are not a real dataset's (and make absurd file names)
_MAX_FILE_INDEX = 10**9


def _templates(
    info: dict[str, Any],
    info_path: Path,
    data_default: str,
    video_default: str,
    integers: tuple[str, ...],
) -> tuple[str, str]:
    """The data and video path templates of ``info``, checked (docs/safety.md, names)."""
    data_tpl = info.get("data_path") or data_default
    video_tpl = info.get("video_path") or video_default
    names.check_template(data_tpl, names.trial_fields(integers=integers), "data_path", info_path)
    names.check_template(
        video_tpl,
        names.trial_fields("video_key", integers=integers),
        "video_path",
        info_path,
    )
    return data_tpl, video_tpl


def _chunks_size(info: dict[str, Any], info_path: Path) -> int:
    """``chunks_size`` of a v2.x dataset: a positive integer (episodes per chunk folder)."""
    value = info.get("chunks_size")
    if value is None:
        return layout.DEFAULT_CHUNK_SIZE
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise DatasetFormatError(
            f"{info_path}: chunks_size is {value!r}; expected a positive integer (the episodes"
            " per chunk folder, 1000 in LeRobot's datasets). Fix the metadata"
        )
    return value


def _check_file_indices(ep_dir: Path, table: pa.Table, cameras: list[str]) -> None:
    """Every chunk and file index of the v3.0 episodes table is an integer in range."""
    keys = ["data/chunk_index", "data/file_index"]
    for cam in cameras:
        keys += [layout.video_column(cam, "chunk_index"), layout.video_column(cam, "file_index")]
    for key in keys:
        column = table.column(key)
        if not pa.types.is_integer(column.type):
            raise DatasetFormatError(
                f"{ep_dir}: the column {key} has type {column.type}; expected integers. The"
                " episode metadata is corrupt: re-download or re-convert the dataset"
            )
        values = column.to_numpy(zero_copy_only=False)
        bad = np.flatnonzero((values < 0) | (values >= _MAX_FILE_INDEX))
        if bad.size:
            i = int(bad[0])
            raise DatasetFormatError(
                f"{ep_dir}: episode {table.column('episode_index')[i].as_py()!r} has {key} ="
                f" {values[i]!r}; expected an integer in [0, {_MAX_FILE_INDEX}). The episode"
                " metadata is corrupt: re-download or re-convert the dataset"
            )


def _load_v2(
    root: Path, info: dict[str, Any], cameras: list[str]
) -> tuple[dict[int, EpisodeInfo], dict[int, str]]:
    chunks_size = _chunks_size(info, root / layout.INFO_PATH)
    data_tpl, video_tpl = _templates(
        info, root / layout.INFO_PATH, layout.DATA_PATH_V2, layout.VIDEO_PATH_V2, _V2_FIELDS
    )
    task_rows = _load_jsonl(root / layout.TASKS_JSONL)
    with reading(root / layout.TASKS_JSONL, "each line needs task_index and task"):
        tasks_by_index = {int(r["task_index"]): str(r["task"]) for r in task_rows}
    episodes: dict[int, EpisodeInfo] = {}
    task_lists: dict[tuple[str, ...], tuple[str, ...]] = {}  # one tuple per distinct list
    for row in _load_jsonl(root / layout.EPISODES_JSONL):
        try:
            ep = int(row["episode_index"])
            length = int(row["length"])
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            raise DatasetFormatError(
                f"{root / layout.EPISODES_JSONL}: entry {row!r:.120} lacks episode_index/length"
            ) from exc
        if length < 0 or ep < 0:
            raise DatasetFormatError(
                f"{root / layout.EPISODES_JSONL}: episode {ep} has length {length}; the episode"
                " metadata is corrupt"
            )
        if ep in episodes:
            raise DatasetFormatError(
                f"{root / layout.EPISODES_JSONL}: episode {ep} is listed twice"
            )
        tasks_list = row.get("tasks") or ()
        if not isinstance(tasks_list, (list, tuple)):
            raise DatasetFormatError(
                f"{root / layout.EPISODES_JSONL}: episode {ep} has tasks {tasks_list!r:.60};"
                " expected a list of strings"
            )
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
            tasks=_one_of(task_lists, tuple(str(t) for t in tasks_list)),
            data_path=layout.data_path_v2(ep, chunks_size, data_tpl),
            row_start=0,
            row_stop=length,
            videos=videos if videos else _NO_VIDEOS,
        )
    return episodes, tasks_by_index


def _load_tasks_v3(root: Path) -> dict[int, str]:
    path = root / layout.TASKS_PARQUET
    if not path.is_file():
        raise DatasetFormatError(f"{path} is missing; a LeRobot v3.0 dataset lists its tasks there")
    with reading(path):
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
    with reading(path):
        indices = table.column("task_index").to_pylist()
        texts = table.column(name).to_pylist()
        return {int(i): str(t) for i, t in sorted(zip(indices, texts, strict=True))}


def _load_v3(
    root: Path, info: dict[str, Any], cameras: list[str]
) -> tuple[dict[int, EpisodeInfo], dict[int, str]]:
    tasks = _load_tasks_v3(root)
    ep_dir = root / layout.EPISODES_DIR_V3
    files = sorted(ep_dir.glob("chunk-*/file-*.parquet"))
    if not files and info.get("total_episodes") == 0:
        raise DatasetFormatError(
            f"{root} has 0 episodes (meta/info.json: total_episodes 0); there is nothing to"
            " read: record or download some episodes first"
        )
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
        with reading(path):
            names = pq.read_schema(path).names
        missing = [c for c in needed if c not in names]
        if missing:
            raise DatasetFormatError(f"{path} lacks the episode columns {missing}")
        with reading(path):
            tables.append(pq.read_table(path, columns=needed))
    with reading(ep_dir, "the episode files disagree on their columns"):
        table = pa.concat_tables(tables)
    with reading(ep_dir):
        return _episodes_v3(ep_dir, table, needed, info, cameras), tasks


def _episodes_v3(
    ep_dir: Path,
    table: pa.Table,
    needed: list[str],
    info: dict[str, Any],
    cameras: list[str],
) -> dict[int, EpisodeInfo]:
    data_tpl, video_tpl = _templates(
        info, ep_dir.parent / "info.json", layout.DATA_PATH_V3, layout.VIDEO_PATH_V3, _V3_FIELDS
    )
    _check_file_indices(ep_dir, table, cameras)
    fast = _episodes_v3_arrays(table, cameras, data_tpl, video_tpl)
    if fast is not None:
        return fast
    return _episodes_v3_rows(ep_dir, table, needed, cameras, data_tpl, video_tpl)


_V3_INTEGERS = (
    "episode_index",
    "length",
    "dataset_from_index",
    "dataset_to_index",
    "data/chunk_index",
    "data/file_index",
)


def _episodes_v3_arrays(
    table: pa.Table, cameras: list[str], data_tpl: str, video_tpl: str
) -> dict[int, EpisodeInfo] | None:
    """The episodes of a v3.0 episodes table whose columns check out (integers without
    nulls, no negative length or span, no episode twice, task lists of text), built from
    the columns as arrays: :func:`_episodes_v3_rows`'s rows, in its order, with its shared
    values (at 1,000,000 episodes a fraction of its time). None for any other table: the
    row loop then names what is wrong."""
    ints: dict[str, np.ndarray] = {}
    for name in (*_V3_INTEGERS, *_camera_columns(cameras, ("chunk_index", "file_index"))):
        if (values := _int64_column(table.column(name))) is None:
            return None
        ints[name] = values
    floats: dict[str, np.ndarray] = {}
    for name in _camera_columns(cameras, ("from_timestamp", "to_timestamp")):
        if (values := _float_column(table.column(name))) is None:
            return None
        floats[name] = values
    tasks = _task_tuples(table.column("tasks"))
    if tasks is None:
        return None
    ep, length = ints["episode_index"], ints["length"]
    first, last = ints["dataset_from_index"], ints["dataset_to_index"]
    if (ep < 0).any() or (length < 0).any() or (last < first).any():
        return None
    if not (np.diff(ep) > 0).all() and (np.diff(np.sort(ep)) == 0).any():
        return None  # an episode listed twice
    # a data file's first global row: the smallest dataset_from_index of its episodes
    keys = ints["data/chunk_index"] * _MAX_FILE_INDEX + ints["data/file_index"]
    files, file_of = np.unique(keys, return_inverse=True)
    file_start = np.full(len(files), np.iinfo(np.int64).max, dtype=np.int64)
    np.minimum.at(file_start, file_of, first)
    paths = [
        layout.data_path_v3(int(k // _MAX_FILE_INDEX), int(k % _MAX_FILE_INDEX), data_tpl)
        for k in files.tolist()
    ]
    videos = _video_refs(ints, floats, cameras, video_tpl, len(ep))
    offset = file_start[file_of]
    rows = zip(
        ep.tolist(),
        length.tolist(),
        tasks,
        [paths[i] for i in file_of.tolist()],
        (first - offset).tolist(),
        (last - offset).tolist(),
        videos,
        strict=True,
    )
    return {e: EpisodeInfo(e, n, t, p, a, b, v) for e, n, t, p, a, b, v in rows}


def _camera_columns(cameras: list[str], fields: tuple[str, ...]) -> list[str]:
    return [layout.video_column(cam, f) for cam in cameras for f in fields]


def _int64_column(column: pa.ChunkedArray) -> np.ndarray | None:
    """An integer column without nulls as int64 (None otherwise, or out of range)."""
    if not pa.types.is_integer(column.type) or column.null_count:
        return None
    try:
        return np.asarray(column.cast(pa.int64()).to_numpy(), dtype=np.int64)
    except pa.ArrowInvalid:
        return None


def _float_column(column: pa.ChunkedArray) -> np.ndarray | None:
    """A number column without nulls as float64 (None otherwise)."""
    kind = column.type
    if not (pa.types.is_floating(kind) or pa.types.is_integer(kind)) or column.null_count:
        return None
    return np.asarray(column.to_numpy(), dtype=np.float64)


def _task_tuples(column: pa.ChunkedArray) -> list[tuple[str, ...]] | None:
    """Each row's task list as a tuple of text, one tuple per distinct list (a null list:
    no task); None when the column is not lists of text without nulls."""
    kind = column.type
    if not (pa.types.is_list(kind) or pa.types.is_large_list(kind)):
        return None
    if not pa.types.is_string(kind.value_type) and not pa.types.is_large_string(kind.value_type):
        return None
    lists = column.combine_chunks()
    values = lists.flatten()
    if values.null_count:
        return None
    if not lists.null_count and pc.all(pc.equal(pc.list_value_length(lists), 1)).as_py():
        encoded = pc.dictionary_encode(values)  # one task each: a tuple per distinct text
        shared = [(str(t),) for t in encoded.dictionary.to_pylist()]
        return [shared[i] for i in encoded.indices.to_numpy(zero_copy_only=False).tolist()]
    seen: dict[tuple[str, ...], tuple[str, ...]] = {}
    return [_one_of(seen, tuple(map(str, row or ()))) for row in lists.to_pylist()]


def _video_refs(
    ints: dict[str, np.ndarray],
    floats: dict[str, np.ndarray],
    cameras: list[str],
    video_tpl: str,
    n: int,
) -> list[Mapping[str, VideoRef]]:
    """Each row's camera mapping (the shared empty one without cameras)."""
    if not cameras:
        return [_NO_VIDEOS] * n
    columns = []
    for cam in cameras:
        col = functools.partial(layout.video_column, cam)
        chunk, file = ints[col("chunk_index")].tolist(), ints[col("file_index")].tolist()
        start, stop = floats[col("from_timestamp")].tolist(), floats[col("to_timestamp")].tolist()
        columns.append(
            [
                VideoRef(layout.video_path_v3(cam, c, f, video_tpl), a, b)
                for c, f, a, b in zip(chunk, file, start, stop, strict=True)
            ]
        )
    return [dict(zip(cameras, refs, strict=True)) for refs in zip(*columns, strict=True)]


def _episodes_v3_rows(
    ep_dir: Path,
    table: pa.Table,
    needed: list[str],
    cameras: list[str],
    data_tpl: str,
    video_tpl: str,
) -> dict[int, EpisodeInfo]:
    """The episodes of a v3.0 episodes table, row by row, every value checked as it is
    read: the way for tables :func:`_episodes_v3_arrays` does not take."""
    cols = {c: table.column(c).to_pylist() for c in needed}
    # First global row of each data file = smallest dataset_from_index of its episodes.
    file_start: dict[tuple[int, int], int] = {}
    for i in range(table.num_rows):
        key = (int(cols["data/chunk_index"][i]), int(cols["data/file_index"][i]))
        start = int(cols["dataset_from_index"][i])
        file_start[key] = min(file_start.get(key, start), start)
    episodes: dict[int, EpisodeInfo] = {}
    task_lists: dict[tuple[str, ...], tuple[str, ...]] = {}  # one tuple per distinct list
    path_of: dict[tuple[int, int], str] = {}  # one path string per data file
    for i in range(table.num_rows):
        ep = int(cols["episode_index"][i])
        length = int(cols["length"][i])
        span = int(cols["dataset_to_index"][i]) - int(cols["dataset_from_index"][i])
        # (a span that differs from the length is reported when the episode is read)
        if ep < 0 or length < 0 or span < 0:
            raise DatasetFormatError(
                f"{ep_dir}: episode {ep} has length {length} but rows"
                f" {cols['dataset_from_index'][i]}..{cols['dataset_to_index'][i]}; the episode"
                " metadata is corrupt"
            )
        if ep in episodes:
            raise DatasetFormatError(f"{ep_dir}: episode {ep} is listed twice")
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
        data_path = path_of.get(key)
        if data_path is None:
            data_path = path_of[key] = layout.data_path_v3(key[0], key[1], data_tpl)
        episodes[ep] = EpisodeInfo(
            index=ep,
            length=length,
            tasks=_one_of(task_lists, tuple(map(str, cols["tasks"][i] or ()))),
            data_path=data_path,
            row_start=start,
            row_stop=stop,
            videos=videos if videos else _NO_VIDEOS,
        )
    return episodes


def _check_root(root: Path, info_path: Path) -> None:
    """Refuse a ``root`` that is not a dataset folder with a ``meta/info.json`` file,
    saying what it is instead."""
    if not root.exists():
        raise DatasetFormatError(
            f"dataset {root} does not exist; check the path (it is the directory that holds"
            " meta/, data/ and videos/)"
        )
    if not root.is_dir():
        raise DatasetFormatError(
            f"dataset {root} is a file, not a directory; pass the LeRobot dataset root (the"
            " directory that holds meta/)"
        )
    if info_path.exists() and not info_path.is_file():
        raise DatasetFormatError(
            f"{info_path} cannot be read: it is a directory (or another kind of file), not the"
            " JSON file a LeRobot dataset keeps there; re-download the dataset's meta/ folder"
        )
    if not info_path.is_file():
        hint = ""
        if root.is_dir() and (root / "info.json").is_file():
            hint = " (found info.json directly under it: pass the parent directory)"
        if info_path.is_symlink():
            raise DatasetFormatError(
                f"{info_path} is a link to a missing file ({os.readlink(info_path)}): the"
                " download of this dataset is damaged. Download it again (in the Hugging"
                " Face cache: `huggingface-cli download --repo-type dataset OWNER/NAME`)"
            )
        tfrecords = [*root.glob("*.tfrecord*"), *root.glob("*/*.tfrecord*")][:1]
        if tfrecords:
            raise DatasetFormatError(
                f"{root} holds TFRecord files ({tfrecords[0].name}) but no dataset_info.json"
                " and features.json, so it is neither a LeRobot nor a complete RLDS / TFDS"
                " dataset; pass the TFDS builder folder (<name>/<version>/) that holds all"
                " three, or rebuild it with tfds"
            )
        raise DatasetFormatError(
            f"{info_path} is missing: {root} is not a LeRobot dataset root{hint}; pass the"
            " directory that contains meta/, data/ and videos/"
        )


def load_metadata(root: str | os.PathLike[str]) -> DatasetMetadata:
    """Read and check ``root/meta``: version, features, episodes and tasks."""
    root = Path(root).expanduser()
    info_path = root / layout.INFO_PATH
    _check_root(root, info_path)
    info = _load_json(info_path, "re-download the dataset metadata")
    if not isinstance(info, dict):
        raise DatasetFormatError(f"{info_path} does not hold a JSON object")
    if "codebase_version" not in info:
        found = ", ".join(repr(k) for k in list(info)[:8]) or "nothing"
        raise DatasetFormatError(
            f"{info_path} has no codebase_version, so {root} is not a LeRobot dataset (its"
            f" info.json holds {found:.200}); pass the root of a LeRobot v2.0/v2.1/v3.0 dataset,"
            " an RLDS builder folder or a repo id"
        )
    version = str(info.get("codebase_version", ""))
    if version not in layout.SUPPORTED_VERSIONS:
        raise DatasetFormatError(
            f"{info_path}: codebase_version {version or '(missing)'!r} is not supported;"
            f" SIEVE reads {', '.join(layout.SUPPORTED_VERSIONS)} (convert older datasets with"
            " lerobot's conversion scripts)"
        )
    fps = info.get("fps")
    if (
        isinstance(fps, bool)
        or not isinstance(fps, (int, float))
        or not math.isfinite(fps)
        or fps <= 0
    ):
        raise DatasetFormatError(f"{info_path}: fps is missing or not a positive number ({fps!r})")
    with reading(info_path):
        features = _features(info, info_path)
        cameras = [k for k, f in features.items() if f.is_video]
        loader = _load_v3 if version == layout.CODEBASE_V3 else _load_v2
        episodes, task_by_index = loader(root, info, cameras)
    if not episodes:
        raise DatasetFormatError(
            f"{root} has 0 episodes (its episode metadata lists none); there is nothing to read"
        )
    return DatasetMetadata(
        root=root,
        version=version,
        info=info,
        episodes=episodes,
        tasks=[task_by_index[i] for i in sorted(task_by_index)],
        features=features,
        task_by_index=task_by_index,
    )

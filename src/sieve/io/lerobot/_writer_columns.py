"""Features and per-frame columns for :class:`~sieve.io.lerobot.writer.LeRobotV3Writer`.

What a feature declaration may say (:func:`normalise_features`), what an episode handed to
the writer must hold (:func:`check_episode`), how its arrays become arrow columns
(:func:`arrow_column`, :func:`episode_table`), an episode's tasks and the task of each of
its frames (:func:`frame_task_indices`) and the ``meta/tasks.parquet`` table
(:func:`tasks_table`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pyarrow as pa

from sieve.errors import ConfigError, EpisodeDataError
from sieve.io import names
from sieve.io.lerobot import layout
from sieve.io.lerobot._stats import numeric_stats

__all__ = [
    "NUMERIC_DTYPES",
    "arrow_column",
    "check_episode",
    "episode_table",
    "frame_task_indices",
    "normalise_features",
    "tasks_table",
]

NUMERIC_DTYPES = {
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
    value_type = NUMERIC_DTYPES[dtype]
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


def frame_task_indices(
    ep: int,
    task: str | Sequence[str],
    frame_tasks: np.ndarray | None,
    length: int,
    registry: dict[str, int],
) -> tuple[list[str], np.ndarray]:
    """An episode's tasks and the dataset-wide ``task_index`` of each of its frames.

    ``task`` is one task (every frame's) or the episode's tasks in order; ``frame_tasks``
    (``(T,)`` integers, default all 0) says which of them each frame has. New tasks are
    added to ``registry`` (``{text: task_index}``) in the order given, once the episode
    has checked out.
    """
    tasks = [str(task)] if isinstance(task, str) else [str(t) for t in task]
    tasks = list(dict.fromkeys(tasks))
    if not tasks:
        raise EpisodeDataError(f"episode {ep}: no task given; pass task='...' or a list")
    if frame_tasks is None:
        positions = np.zeros(length, dtype=np.int64)
    else:
        positions = np.asarray(frame_tasks)
        if positions.shape != (length,) or positions.dtype.kind not in "iu":
            raise EpisodeDataError(
                f"episode {ep}: frame_tasks has {positions.size} values of {positions.dtype}"
                f" for {length} frames; pass one integer per frame"
            )
        bad = np.flatnonzero((positions < 0) | (positions >= len(tasks)))
        if bad.size:
            raise EpisodeDataError(
                f"episode {ep}: frame_tasks holds {int(positions[bad[0]])} at frame"
                f" {int(bad[0])}, but the episode has {len(tasks)} task(s) (0..{len(tasks) - 1})"
            )
    for text in tasks:
        registry.setdefault(text, len(registry))
    lookup = np.array([registry[t] for t in tasks], dtype=np.int64)
    return tasks, lookup[positions]


def normalise_features(features: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """The declared features, checked, with video ``names`` and the index columns filled in."""
    out: dict[str, dict[str, Any]] = {}
    for name, spec in features.items():
        if "dtype" not in spec or "shape" not in spec:
            raise ConfigError(f"feature {name!r} needs 'dtype' and 'shape', got {dict(spec)!r}")
        dtype = str(spec["dtype"])
        shape = [int(d) for d in spec["shape"]]
        if dtype not in NUMERIC_DTYPES and dtype != "video":
            raise ConfigError(
                f"feature {name!r} has dtype {dtype!r}; the writer supports"
                f" {sorted(NUMERIC_DTYPES)} and 'video'"
            )
        if dtype == "video":  # its key becomes a folder of the written dataset
            names.check_component(name, "the camera key", "the dataset to write")
        if dtype == "video" and (len(shape) != 3 or shape[2] != 3):
            raise ConfigError(f"video feature {name!r} needs shape [H, W, 3], got {shape}")
        entry: dict[str, Any] = {"dtype": dtype, "shape": shape, "names": spec.get("names")}
        if dtype == "video" and entry["names"] is None:
            entry["names"] = ["height", "width", "channels"]
        out[name] = entry
    for name, spec in layout.DEFAULT_FEATURES.items():
        out.setdefault(name, dict(spec))
    return out


def check_episode(
    ep: int,
    data: Mapping[str, np.ndarray],
    videos: Mapping[str, Any],
    *,
    features: Mapping[str, Mapping[str, Any]],
    data_columns: list[str],
    cameras: list[str],
) -> int:
    """Check one episode against the (normalised) features; return its length in frames."""
    missing = [k for k in data_columns if k not in data]
    if missing:
        raise EpisodeDataError(
            f"episode {ep}: missing column(s) {missing}; the features declare {data_columns}"
        )
    unknown = [k for k in data if k not in features or k in layout.INDEX_COLUMNS]
    if unknown:
        raise EpisodeDataError(
            f"episode {ep}: column(s) {unknown} are not declared features (or are written"
            f" by the writer itself); declared: {data_columns}"
        )
    lengths = {k: len(np.asarray(data[k])) for k in data_columns}
    if not lengths:
        raise EpisodeDataError("the dataset declares no data columns (e.g. observation.state)")
    length = next(iter(lengths.values()))
    if len(set(lengths.values())) != 1:
        raise EpisodeDataError(f"episode {ep}: columns have different lengths {lengths}")
    if length == 0:
        raise EpisodeDataError(f"episode {ep} is empty (0 frames); drop it before writing")
    for k in data_columns:
        shape = tuple(features[k]["shape"])
        got = np.asarray(data[k]).shape[1:]
        if got != shape and not (shape == (1,) and got == ()):
            raise EpisodeDataError(
                f"episode {ep}: column {k!r} has per-frame shape {got}, the feature says {shape}"
            )
    missing_v = [k for k in cameras if k not in videos]
    extra_v = [k for k in videos if k not in cameras]
    if missing_v or extra_v:
        raise EpisodeDataError(
            f"episode {ep}: videos for cameras {sorted(videos)} given, the features declare"
            f" {cameras}"
        )
    for k in cameras:
        clip = videos[k]
        # frames to encode are an array; packets or a whole file to copy say their count
        n = len(clip) if isinstance(clip, np.ndarray) else int(clip.num_frames)
        if n != length:
            raise EpisodeDataError(
                f"episode {ep}: camera {k!r} has {n} frames, the data columns have {length}"
            )
        if isinstance(clip, np.ndarray):
            h, w, _ = features[k]["shape"]
            if clip.shape[1:] != (h, w, 3) or clip.dtype != np.uint8:
                raise EpisodeDataError(
                    f"episode {ep}: camera {k!r} frames are {clip.dtype} {clip.shape[1:]},"
                    f" the feature says uint8 {(h, w, 3)}"
                )
    return length


def episode_table(
    data: Mapping[str, np.ndarray],
    length: int,
    *,
    features: Mapping[str, Mapping[str, Any]],
    data_columns: list[str],
    episode_index: int,
    task_index: int | np.ndarray,
    first_index: int,
    fps: int,
) -> tuple[pa.Table, dict[str, dict[str, np.ndarray]]]:
    """One episode's parquet rows (index columns filled in) and the stats of every column.

    ``first_index`` is the dataset-wide ``index`` of the episode's first frame;
    ``task_index`` is every frame's task, or one per frame.
    """
    columns: dict[str, pa.Array] = {}
    stats: dict[str, dict[str, np.ndarray]] = {}
    for name in data_columns:
        spec = features[name]
        values = np.asarray(data[name])
        columns[name] = arrow_column(values, spec["dtype"], tuple(spec["shape"]))
        stats[name] = numeric_stats(values.reshape(length, -1).astype(np.float64))
    frame_index = np.arange(length, dtype=np.int64)
    index_values: dict[str, np.ndarray] = {
        "timestamp": (frame_index / fps).astype(np.float32),
        "frame_index": frame_index,
        "episode_index": np.full(length, episode_index, dtype=np.int64),
        "index": frame_index + first_index,
        "task_index": np.broadcast_to(np.asarray(task_index, dtype=np.int64), (length,)),
    }
    for name, values in index_values.items():
        spec = features[name]
        columns[name] = arrow_column(values, spec["dtype"], tuple(spec["shape"]))
        stats[name] = numeric_stats(values.reshape(length, 1).astype(np.float64))
    order = [k for k in features if k in columns]
    return pa.table({k: columns[k] for k in order}), stats

"""The episode and task metadata every dataset reader holds: :class:`EpisodeTable`.

A reader is a format's way of getting at the data (LeRobot's parquet files and mp4s,
RLDS's TFRecord examples) around one of these tables, which says what the dataset holds:
its features, its episodes (length, tasks, where each lives) and its task list, and, for a
view made by ``restrict``, the whole dataset it was cut from. Both readers compose one (as
lerobot's ``LeRobotDataset`` composes a ``LeRobotDatasetMetadata``), so that what they
answer about episodes (the error for an episode that does not exist, the summary, the
restriction) is written once.

:class:`FeatureInfo`, :class:`EpisodeInfo` and :class:`VideoRef` are the table's rows; they
live here, below both formats, and :mod:`sieve.io.lerobot.metadata` re-exports them.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sieve.errors import EpisodeDataError

__all__ = [
    "INDEX_COLUMNS",
    "NUMERIC_DTYPES",
    "EpisodeInfo",
    "EpisodeTable",
    "FeatureInfo",
    "VideoRef",
    "fingerprint_of",
]

#: the dtypes of the features a reader gives as numeric columns
NUMERIC_DTYPES = frozenset(
    {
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
)

#: the per-frame bookkeeping columns (LeRobot's default features, see
#: :data:`sieve.io.lerobot.layout.DEFAULT_FEATURES`): never among a reader's numeric columns
INDEX_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")


@dataclass(frozen=True)
class FeatureInfo:
    """One feature of a dataset (LeRobot's ``meta/info.json``, an RLDS step feature)."""

    name: str
    dtype: str
    shape: tuple[int, ...]
    names: Any = None

    @property
    def is_video(self) -> bool:
        return self.dtype == "video"

    @property
    def is_numeric(self) -> bool:
        return self.dtype in NUMERIC_DTYPES


@dataclass(frozen=True, slots=True)
class VideoRef:
    """Where one camera's frames of one episode live."""

    path: str  # relative to the dataset root
    from_timestamp: float
    to_timestamp: float | None


@dataclass(frozen=True, slots=True)
class EpisodeInfo:
    """Where one episode lives on disk.

    A dataset of a million episodes holds a million of these, so they have slots, and the
    loaders share equal values between episodes: one path string per data file, one tuple
    per distinct task list, one empty camera mapping. RLDS: ``data_path`` is the shard,
    rows ``0..length``, no videos.
    """

    index: int
    length: int
    tasks: tuple[str, ...]
    data_path: str  # relative to the dataset root
    row_start: int  # first row inside data_path
    row_stop: int  # one past the last row
    videos: Mapping[str, VideoRef] = field(default_factory=dict)


def fingerprint_of(payload: Mapping[str, Any]) -> str:
    """The 20-hex-digit hash a reader's ``fingerprint()`` gives for its metadata ``payload``."""
    blob = json.dumps(payload, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:20]


class EpisodeTable:
    """A dataset's features, episodes and tasks, and the restriction of a view.

    ``episodes`` maps each episode index to its :class:`EpisodeInfo`; ``tasks`` lists the
    distinct task texts, ``task_by_index`` the task table a per-frame ``task_index`` column
    points into. A table made by :meth:`restrict` keeps the number of episodes
    (:attr:`restricted_from`) and the fingerprint (:attr:`whole_fingerprint`) of the whole
    dataset.
    """

    def __init__(
        self,
        root: Path,
        *,
        fps: float,
        features: dict[str, FeatureInfo],
        episodes: dict[int, EpisodeInfo],
        tasks: list[str],
        task_by_index: dict[int, str] | None = None,
    ) -> None:
        # kept as given, not copied: a million episodes' rows are held once
        self.root = root
        self.fps = float(fps)
        self.features = features
        self.tasks = tasks
        #: ``{task_index: text}``, what a per-frame ``task_index`` column points into
        #: (default: ``tasks`` numbered from 0)
        self.task_by_index = task_by_index if task_by_index is not None else dict(enumerate(tasks))
        self.episodes = episodes
        self.episode_indices = np.array(sorted(self.episodes), dtype=np.int64)
        self.cameras = [k for k, f in self.features.items() if f.is_video]
        self.numeric_columns = [
            k for k, f in self.features.items() if f.is_numeric and k not in INDEX_COLUMNS
        ]
        #: the whole dataset's number of episodes (a view made by :meth:`restrict`), else None
        self.restricted_from: int | None = None
        #: the whole dataset's fingerprint (a view made by :meth:`restrict`), else None
        self.whole_fingerprint: str | None = None

    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    @property
    def num_frames(self) -> int:
        return int(sum(e.length for e in self.episodes.values()))

    def episode(self, ep: int) -> EpisodeInfo:
        """Episode ``ep``'s row; an :class:`EpisodeDataError` naming the dataset's indices
        when it has none."""
        try:
            return self.episodes[int(ep)]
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

    def episode_task(self, ep: int) -> str:
        """The episode's (first) task text; ``""`` when it has none."""
        tasks = self.episode(ep).tasks
        return tasks[0] if tasks else ""

    def restrict(self, episodes: Iterable[int], whole_fingerprint: str) -> EpisodeTable:
        """The table of ``episodes`` only (each checked to exist, at least one), remembering
        the whole dataset: its episode count and ``whole_fingerprint``."""
        wanted = sorted({int(e) for e in episodes})
        for ep in wanted:
            self.episode(ep)  # raises, naming the episode, when it does not exist
        if not wanted:
            raise EpisodeDataError(f"the episode restriction leaves no episode of {self.root}")
        view = EpisodeTable(
            self.root,
            fps=self.fps,
            features=self.features,
            episodes={ep: self.episodes[ep] for ep in wanted},
            tasks=self.tasks,
            task_by_index=self.task_by_index,
        )
        view.restricted_from = self.restricted_from or self.num_episodes
        view.whole_fingerprint = whole_fingerprint
        return view

    def same_restriction(self, episodes: dict[int, EpisodeInfo]) -> EpisodeTable:
        """A table of ``episodes`` (the same dataset opened again) with this one's record
        of the whole dataset."""
        view = EpisodeTable(
            self.root,
            fps=self.fps,
            features=self.features,
            episodes=episodes,
            tasks=self.tasks,
            task_by_index=self.task_by_index,
        )
        view.restricted_from = self.restricted_from
        view.whole_fingerprint = self.whole_fingerprint
        return view

    def summary(self, *, version: str, robot_type: str | None, fingerprint: str) -> dict[str, Any]:
        """A JSON-able description of the dataset (a reader's ``summary()``)."""
        lengths = np.array([e.length for e in self.episodes.values()], dtype=np.int64)
        return {
            "root": str(self.root),
            "version": version,
            "fps": self.fps,
            "robot_type": robot_type,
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
            "fingerprint": fingerprint,
        }

    def __repr__(self) -> str:
        return f"EpisodeTable({str(self.root)!r}, episodes={self.num_episodes})"

"""What a stage, an encoder, the export and the CLI may ask of a dataset reader.

:class:`EpisodeReader` is what the method stages (segmentation, gripper detection, quality)
need: episodes of numeric columns. :class:`DatasetReader` adds what the encoders, the export,
the command line and the baselines use: cameras and frames, the fingerprint, restriction to
some episodes, where the data came from (provenance) and the task per episode. Stages depend
on these protocols, never on a concrete reader module (LeRobot, RLDS), so that a stage imports
no I/O code and the readers can import the stages they use without an import circle.

:class:`sieve.io.lerobot.reader.LeRobotReader` and :class:`sieve.io.rlds.reader.RLDSReader`
implement :class:`DatasetReader`, each around an :class:`sieve.io.episodes.EpisodeTable` (no
inheritance between them), as does :class:`sieve.io.kept_columns.KeptColumnsReader`, which
wraps one. A capability one format lacks is still a member, with a defined "not available"
answer (``None``, ``{}``, ``False``), so that no caller probes a reader for attributes.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from sieve.io.episodes import EpisodeInfo, FeatureInfo
    from sieve.io.lerobot.video import PacketRun

__all__ = [
    "BLOCK_FRAMES",
    "DatasetReader",
    "EpisodeBlock",
    "EpisodeReader",
    "GripperConvention",
    "blocks_from_episodes",
    "concatenate_episodes",
    "iter_blocks",
]

#: Frames per block of :func:`iter_blocks` (about 16 MB of float64 per 8-dim column). The
#: read threads hold a few blocks each and a stage's arithmetic makes several temporaries
#: of a block's size, so this sets most of a pass's working memory: at 1M episodes, 1M-frame
#: blocks took the segmentation to a 1.85 GB peak and 250K-frame ones to 1.52 GB, with the
#: encoder faster rather than slower (docs/scale.md, "Where the memory goes").
BLOCK_FRAMES = 250_000


@dataclass(frozen=True)
class GripperConvention:
    """A dataset format's own end-effector signal: ``spec`` is ``--gripper`` text (e.g.
    ``action[-1]``), ``reason`` says which convention chose it."""

    spec: str
    reason: str


@runtime_checkable
class EpisodeReader(Protocol):
    """A dataset seen as episodes of numeric columns (what a method stage may ask)."""

    @property
    def root(self) -> Path:
        """The dataset's folder."""

    @property
    def numeric_columns(self) -> Sequence[str]:
        """The per-frame numeric columns (bookkeeping columns such as frame_index left out)."""

    @property
    def features(self) -> Mapping[str, FeatureInfo]:
        """Every feature by name (dtype, shape, per-dimension names), cameras included."""

    @property
    def num_episodes(self) -> int:
        """Episodes in the dataset (in the view, after ``restrict``)."""

    @property
    def num_frames(self) -> int:
        """Frames over all its episodes."""

    @property
    def episode_indices(self) -> np.ndarray:
        """The episode indices, sorted, int64."""

    @property
    def restricted_from(self) -> int | None:
        """The whole dataset's episode count for a view made by ``restrict``; else None."""

    def episode_length(self, ep: int) -> int:
        """Frames of episode ``ep`` (an EpisodeDataError naming it when it does not exist)."""

    def read_episode(self, ep: int, columns: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """The asked columns (default: every numeric one) of episode ``ep``, in frame order:
        ``(T,)`` for a scalar column, ``(T, d...)`` for a vector one."""

    def iter_episodes(
        self, columns: Sequence[str] | None = None, episodes: Iterable[int] | None = None
    ) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
        """``(episode, columns)`` for each episode (sorted unless ``episodes`` says)."""

    def iter_blocks(
        self,
        columns: Sequence[str],
        *,
        episodes: Iterable[int] | None = None,
        max_frames: int = BLOCK_FRAMES,
    ) -> Iterator[EpisodeBlock]:
        """The episodes' columns in blocks of about ``max_frames`` rows: the arrays
        :func:`blocks_from_episodes` gives, however the reader decodes them."""

    def block_plan(
        self, episodes: Iterable[int] | None = None, max_frames: int = BLOCK_FRAMES
    ) -> list[np.ndarray] | None:
        """The episodes of each block :meth:`iter_blocks` gives for ``episodes`` and
        ``max_frames``, from the metadata alone; None where the reader cannot say without
        reading (then a copy kept in memory serves only the walk it was kept from)."""

    def holds(self, columns: Sequence[str]) -> bool:
        """Whether a whole walk over ``columns`` is served from memory (a reader that keeps
        them, :mod:`sieve.io.kept_columns`); False for a reader of files."""

    def gripper_convention(self) -> GripperConvention | None:
        """The format's own end-effector signal (RLDS / Open X-Embodiment conventions); None
        where the format has none (LeRobot: detected from names and motion)."""

    def episode_metadata(self, ep: int) -> Mapping[str, Any]:
        """Per-episode metadata fields (RLDS ``episode_metadata/*``; LeRobot: the fields of
        ``meta/episodes`` that name a recording session or date); empty where there are none."""


@runtime_checkable
class DatasetReader(EpisodeReader, Protocol):
    """Everything SIEVE reads of a dataset: :class:`EpisodeReader` and the metadata, the
    frames, the restriction and the provenance the encoders, export and CLI use."""

    # --- metadata -----------------------------------------------------------------------
    @property
    def version(self) -> str:
        """The format version: ``v2.0``, ``v2.1``, ``v3.0`` (LeRobot) or ``rlds``."""

    @property
    def info(self) -> Mapping[str, Any]:
        """The dataset's own description (LeRobot's ``meta/info.json``; RLDS: name, fps)."""

    @property
    def fps(self) -> float:
        """Frames per second (RLDS stores none: the known or assumed control rate)."""

    @property
    def robot_type(self) -> str | None:
        """The robot the dataset names, None when it names none."""

    @property
    def tasks(self) -> Sequence[str]:
        """The distinct task texts."""

    @property
    def task_by_index(self) -> Mapping[int, str]:
        """``{task_index: text}``: the task table a per-frame ``task_index`` column points
        into (the tasks numbered from 0 where the format has no such table)."""

    @property
    def cameras(self) -> Sequence[str]:
        """The camera features (empty: no frames to read)."""

    def episode(self, ep: int) -> EpisodeInfo:
        """Where episode ``ep`` lives (an EpisodeDataError naming it when it does not exist)."""

    def episode_task(self, ep: int) -> str:
        """The episode's (first) task text, ``""`` when it has none."""

    def fingerprint(self) -> str:
        """A stable hash of the metadata (the whole dataset's, for a restricted view)."""

    def summary(self) -> dict[str, Any]:
        """A JSON-able description (``sieve inspect``)."""

    # --- restriction and lifetime -------------------------------------------------------
    def restrict(self, episodes: Iterable[int]) -> DatasetReader:
        """A view with only ``episodes`` (its fingerprint stays the whole dataset's)."""

    def reopen(self) -> DatasetReader:
        """The same dataset and restriction with its own open files (for another thread)."""

    def close(self) -> None:
        """Let the open files go."""

    def __enter__(self) -> DatasetReader: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...

    #: threads a block walk reads with (0: the caller's; RLDS reads in the caller's always)
    read_workers: int

    # --- provenance ---------------------------------------------------------------------
    #: the repo id the dataset was named by (``owner/name@revision``), None for a path
    source_id: str | None
    #: episodes left out by ``--skip-bad`` and why (set by the command line)
    skipped_bad: dict[int, str]

    @property
    def split(self) -> str | None:
        """The split read (RLDS); None for a format without splits (LeRobot)."""

    def tfds_id(self, ep: int) -> str | None:
        """The id TFDS gives the episode's example (RLDS); None for other formats."""

    # --- frames -------------------------------------------------------------------------
    @property
    def frames_are_images(self) -> bool:
        """True when frames are decoded from per-step images (RLDS), not from mp4 files:
        then there is no video file to check or copy and :meth:`video_packets` is None."""

    #: take an episode's frames by index even where the video window's end disagrees with
    #: its length (``sieve export --reencode``); no effect where frames are images
    decode_by_index: bool

    def read_frames(
        self, ep: int, camera: str, frame_indices: Sequence[int] | np.ndarray
    ) -> np.ndarray:
        """Decoded frames ``uint8 (n, H, W, 3)`` at episode-relative ``frame_indices``."""

    def video_frame_count(self, ep: int, camera: str) -> int:
        """Frames of ``camera`` in episode ``ep`` as stored (demuxed or counted, not decoded)."""

    def video_path(self, ep: int, camera: str) -> Path:
        """The file that holds the camera's frames of the episode (mp4, or RLDS shard)."""

    def video_packets(self, ep: int, camera: str) -> PacketRun | None:
        """The compressed packets of the episode's frames by index, for copying them as they
        are (window checked); None where frames are images."""


@dataclass(frozen=True)
class EpisodeBlock:
    """Consecutive episodes' columns, concatenated: episode ``episodes[i]`` is rows
    ``offsets[i]:offsets[i + 1]`` of every array in ``columns``."""

    episodes: np.ndarray  # (B,) int64
    offsets: np.ndarray  # (B + 1,) int64, offsets[0] == 0
    columns: dict[str, np.ndarray]  # name -> (rows, ...) array

    @property
    def lengths(self) -> np.ndarray:
        return np.diff(self.offsets)

    def episode(self, i: int) -> dict[str, np.ndarray]:
        """The columns of the block's ``i``-th episode (views)."""
        lo, hi = int(self.offsets[i]), int(self.offsets[i + 1])
        return {name: values[lo:hi] for name, values in self.columns.items()}


def iter_blocks(
    reader: EpisodeReader,
    columns: Sequence[str],
    *,
    episodes: Iterable[int] | None = None,
    max_frames: int = BLOCK_FRAMES,
) -> Iterator[EpisodeBlock]:
    """The episodes of ``reader`` (all, sorted, unless ``episodes`` says), in blocks of about
    ``max_frames`` rows, for stages that work on many episodes at once.

    The reader makes them (the LeRobot reader decodes each data file's row groups once for
    the whole block; the RLDS one reads its episodes one by one, :func:`blocks_from_episodes`):
    the same arrays either way, and every error an episode's own read raises.
    """
    yield from reader.iter_blocks(columns, episodes=episodes, max_frames=max_frames)


def blocks_from_episodes(
    reader: EpisodeReader,
    columns: Sequence[str],
    *,
    episodes: Iterable[int] | None = None,
    max_frames: int = BLOCK_FRAMES,
) -> Iterator[EpisodeBlock]:
    """Blocks made by reading the episodes one by one and concatenating them."""
    pending: list[tuple[int, dict[str, np.ndarray]]] = []
    frames = 0
    for ep, data in reader.iter_episodes(columns=list(columns), episodes=episodes):
        pending.append((int(ep), data))
        frames += len(next(iter(data.values()))) if data else 0
        if frames >= max_frames:
            yield concatenate_episodes(pending, columns)
            pending, frames = [], 0
    if pending:
        yield concatenate_episodes(pending, columns)


def concatenate_episodes(
    episodes: Sequence[tuple[int, Mapping[str, np.ndarray]]], columns: Sequence[str]
) -> EpisodeBlock:
    """One block from per-episode column dicts (in the given order)."""
    lengths = [len(next(iter(data.values()))) if data else 0 for _, data in episodes]
    offsets = np.zeros(len(episodes) + 1, dtype=np.int64)
    np.cumsum(lengths, out=offsets[1:])
    return EpisodeBlock(
        episodes=np.array([ep for ep, _ in episodes], dtype=np.int64),
        offsets=offsets,
        columns={c: np.concatenate([data[c] for _, data in episodes]) for c in columns},
    )

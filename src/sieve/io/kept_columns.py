"""One read of the numeric columns for every stage of ``sieve select DATASET``.

Segmentation, the proprio encoder's fit, its encoding and the quality stage each walk the
whole dataset block by block (:func:`sieve.io.protocol.iter_blocks`). On files that hold a
row group per episode (what lerobot writes) each walk costs about 40 s at a million
episodes, almost all of it parsing parquet footers and decoding small row groups, so the
same columns were decoded four times.

:class:`KeptColumnsReader` wraps a reader. The first whole walk that asks for some of the
``kept`` columns reads all of them, keeps a copy of each block in memory, and hands the
stage the columns it asked for; a later walk whose columns are all kept is served from
memory. The blocks are the ones the reader itself would give: its block boundaries depend
on the episodes and the block size, never on the columns, so a walk over the same episodes
in the same order and block size gets the kept blocks themselves, and a walk over other
kept episodes or with another block size gets the kept rows cut into the blocks the
reader's :meth:`block_plan` names (the LeRobot reader's, from its metadata alone; a reader
without one is served only the first walk's blocks). Every stage therefore computes exactly
what it computes from the files. Only a walk over every episode of the dataset is kept (the
segmentation's, the encoder's fit): a walk over a sample (the end-effector detection) reads
the files and keeps nothing.

The copy is kept only while it fits ``max_bytes``: the size is estimated from the
dataset's metadata before the first walk, and counted while reading, so a dataset whose
columns do not fit is read from the files as before. :meth:`KeptColumnsReader.release`
drops the copy once the last stage that reads is done. Anything else (episodes, metadata,
videos, single-episode reads) goes to the wrapped reader: the class is a
:class:`sieve.io.protocol.DatasetReader` whose every other member is the wrapped one's.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np

from sieve.io.protocol import BLOCK_FRAMES, DatasetReader, EpisodeBlock, iter_blocks

if TYPE_CHECKING:
    from sieve.io.episodes import EpisodeInfo, FeatureInfo
    from sieve.io.lerobot.video import PacketRun
    from sieve.io.protocol import GripperConvention

__all__ = ["KEPT_COLUMNS_BYTES", "KeptColumnsReader"]

log = logging.getLogger(__name__)

#: Default memory for the kept columns: 1M episodes x 50 frames of an 8-dim state and a
#: 7-dim action in float32 take 3.0 GB.
KEPT_COLUMNS_BYTES = 4 * 2**30

_ITEMSIZE = {"float64": 8, "int64": 8, "uint64": 8, "float16": 2, "int16": 2, "uint16": 2}


def _frame_bytes(reader: DatasetReader, columns: Sequence[str]) -> int | None:
    """Bytes one frame of ``columns`` takes, from the reader's feature metadata (None when
    the metadata does not say)."""
    total = 0
    for name in columns:
        spec = reader.features.get(name)
        if spec is None:
            return None
        shape, dtype = spec.shape, spec.dtype
        width = int(np.prod(shape)) if len(shape) else 1
        total += width * _ITEMSIZE.get(str(dtype), 4 if "32" in str(dtype) else 1)
    return total


def _frozen_copy(values: np.ndarray) -> np.ndarray:
    """A read-only copy (not a view of the file's buffers): a stage that wrote into a
    block would otherwise change what the next stage reads."""
    out = np.array(values, copy=True)
    out.flags.writeable = False
    return out


class KeptColumnsReader:
    """``reader`` whose whole-dataset block walks over ``kept`` columns are read once.

    ``kept``: the columns to keep (those not in the dataset are ignored); ``max_bytes``:
    the memory they may take (0 keeps nothing). ``kept_info`` says what happened, for the run's
    log and ``selection.json``.
    """

    def __init__(
        self, reader: DatasetReader, kept: Iterable[str], max_bytes: int = KEPT_COLUMNS_BYTES
    ):
        numeric = set(reader.numeric_columns)
        self.inner = reader
        self.kept = [c for c in dict.fromkeys(kept) if c in numeric]
        self.max_bytes = int(max_bytes)
        self._blocks: list[EpisodeBlock] | None = None
        self._order: np.ndarray | None = None
        self._max_frames = 0
        # per kept episode (in the kept order): its block, first row and row after its last
        self._where: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._sorted = self._rank = np.zeros(0, dtype=np.int64)
        # the last plan of the wrapped reader asked for: (max_frames, order, plan)
        self._last_plan: tuple[int, np.ndarray, list[np.ndarray]] | None = None
        self._bytes = 0
        self.served = 0  # walks served from memory
        self.kept_info: dict[str, Any] = {"columns": list(self.kept), "max_bytes": self.max_bytes}
        estimate = None
        if self.kept:
            per_frame = _frame_bytes(reader, self.kept)
            if per_frame is not None:
                estimate = per_frame * int(reader.num_frames)
        self.kept_info["estimated_bytes"] = estimate
        # None: not read yet; False: not kept (too large, or nothing to keep)
        self._state: bool | None = None
        if not self.kept or self.max_bytes <= 0 or (estimate is not None and estimate > max_bytes):
            self._state = False
            self.kept_info["kept"] = False

    @property
    def kept_bytes(self) -> int:
        """Bytes of the copy now held."""
        return self._bytes if self._blocks is not None else 0

    def holds(self, columns: Sequence[str]) -> bool:
        """Whether a whole walk over ``columns`` would be served from memory."""
        return self._blocks is not None and set(columns) <= set(self.kept)

    def block_plan(
        self, episodes: Iterable[int] | None = None, max_frames: int = BLOCK_FRAMES
    ) -> list[np.ndarray] | None:
        """The wrapped reader's plan (the blocks this wrapper gives are the same)."""
        return self.inner.block_plan(episodes, max_frames)

    def release(self) -> None:
        """Drop the kept copy (later walks read the files)."""
        if self._blocks is not None:
            log.debug("kept columns released: %.2f GB", self._bytes / 1e9)
        self._blocks = None
        self._order = None
        self._where = None
        self._last_plan = None
        self._bytes = 0
        self._state = False

    def _index(self, blocks: list[EpisodeBlock]) -> None:
        """Where each kept episode's rows are: its block and row range there, found by
        episode through ``_sorted`` (the kept episodes sorted) and ``_rank``."""
        none = [np.zeros(0, dtype=np.int64)]
        block_of = np.concatenate(
            none + [np.full(b.episodes.size, i, dtype=np.int64) for i, b in enumerate(blocks)]
        )
        start = np.concatenate(none + [b.offsets[:-1] for b in blocks])
        stop = np.concatenate(none + [b.offsets[1:] for b in blocks])
        episodes = np.concatenate(none + [b.episodes for b in blocks])
        self._rank = np.argsort(episodes, kind="stable")
        self._sorted = episodes[self._rank]
        self._where = (block_of, start, stop)

    def iter_blocks(
        self,
        columns: Sequence[str],
        *,
        episodes: Iterable[int] | None = None,
        max_frames: int = BLOCK_FRAMES,
    ) -> Iterator[EpisodeBlock]:
        """The blocks :func:`sieve.io.protocol.iter_blocks` gives for the wrapped reader."""
        columns = list(columns)
        order = np.asarray(
            self.inner.episode_indices if episodes is None else [int(e) for e in episodes],
            dtype=np.int64,
        )
        plan = self._plan(columns, order, max_frames)
        if plan is not None:
            self.served += 1
            for block_episodes in plan:
                yield self._gather(block_episodes, columns)
            return
        if self._state is None and set(columns) & set(self.kept) and self._whole(order):
            yield from self._read_and_keep(columns, order, max_frames)
            return
        yield from iter_blocks(self.inner, columns, episodes=order.tolist(), max_frames=max_frames)

    def _whole(self, order: np.ndarray) -> bool:
        """Whether a walk over ``order`` reads every episode of the dataset (once each)."""
        every = np.asarray(self.inner.episode_indices, dtype=np.int64)
        return order.size == every.size and np.array_equal(np.sort(order), every)

    def _plan(
        self, columns: list[str], order: np.ndarray, max_frames: int
    ) -> list[np.ndarray] | None:
        """The episodes of each block of a walk served from memory (the wrapped reader's
        blocks for ``order`` and ``max_frames``), or None where the walk reads the files."""
        if not self.holds(columns) or self._order is None:
            return None
        if max_frames == self._max_frames and np.array_equal(order, self._order):
            return [block.episodes for block in self._blocks or []]
        last = self._last_plan
        if last is not None and last[0] == max_frames and np.array_equal(last[1], order):
            return last[2]
        if not np.isin(order, self._order).all():
            return None
        plan = self.inner.block_plan(order.tolist(), max_frames)
        if plan is not None:  # the next walk over the same episodes (a second pass) reuses it
            for episodes in plan:
                episodes.flags.writeable = False  # each walk's blocks share them
            self._last_plan = (max_frames, order.copy(), plan)
        return plan

    def _gather(self, episodes: np.ndarray, columns: list[str]) -> EpisodeBlock:
        """The kept rows of ``episodes`` (in that order) as one block: views of a kept block
        where they lie one after the other in it, else read-only copies."""
        assert self._blocks is not None
        assert self._where is not None
        block_of, start, stop = self._where
        at = np.searchsorted(self._sorted, episodes)
        at = self._rank[at]
        owner, lo, hi = block_of[at], start[at], stop[at]
        offsets = np.zeros(episodes.size + 1, dtype=np.int64)
        np.cumsum(hi - lo, out=offsets[1:])
        # runs of episodes that follow one another in one kept block: one slice each
        cut = np.flatnonzero((owner[1:] != owner[:-1]) | (lo[1:] != hi[:-1])) + 1
        first, last = np.concatenate(([0], cut)), np.concatenate((cut, [episodes.size])) - 1
        arrays: dict[str, np.ndarray] = {}
        for c in columns:
            pieces = [
                self._blocks[int(owner[a])].columns[c][int(lo[a]) : int(hi[b])]
                for a, b in zip(first.tolist(), last.tolist(), strict=True)
            ]
            if len(pieces) == 1:
                arrays[c] = pieces[0]
            else:
                arrays[c] = np.concatenate(pieces)
                arrays[c].flags.writeable = False
        return EpisodeBlock(np.asarray(episodes, dtype=np.int64), offsets, arrays)

    def _read_and_keep(
        self, columns: list[str], order: np.ndarray, max_frames: int
    ) -> Iterator[EpisodeBlock]:
        """The first walk: read ``columns`` and the kept ones, keep copies of the kept ones
        while they fit, and give the stage ``columns``."""
        read = list(dict.fromkeys(columns + self.kept))
        kept: list[EpisodeBlock] | None = []
        total = 0
        complete = False
        try:
            for block in iter_blocks(
                self.inner, read, episodes=order.tolist(), max_frames=max_frames
            ):
                if kept is not None:
                    copies = {c: _frozen_copy(block.columns[c]) for c in self.kept}
                    total += sum(a.nbytes for a in copies.values())
                    if total <= self.max_bytes:
                        kept.append(EpisodeBlock(block.episodes, block.offsets, copies))
                    else:
                        kept = None
                yield EpisodeBlock(
                    block.episodes, block.offsets, {c: block.columns[c] for c in columns}
                )
            complete = True
        finally:
            if complete and kept is not None:
                self._blocks, self._order, self._max_frames = kept, order, max_frames
                self._index(kept)
                self._bytes = total
                self._state = True
                log.info(
                    "kept %s in memory for the later stages: %.2f GB",
                    ", ".join(self.kept),
                    total / 1e9,
                )
            elif complete:  # too large: every walk reads the files, as without this class
                self._state = False
                log.info(
                    "the columns %s take more than %.1f GB: each stage reads them again",
                    ", ".join(self.kept),
                    self.max_bytes / 1e9,
                )
            # a walk stopped early (or by an error) keeps nothing; the next one tries again
            self.kept_info["kept"] = self._state is True
            self.kept_info["kept_bytes"] = self._bytes if self._state is True else 0

    # --- everything else is the wrapped reader's ---------------------------------------
    @property
    def root(self) -> Path:
        return self.inner.root

    @property
    def version(self) -> str:
        return self.inner.version

    @property
    def info(self) -> Mapping[str, Any]:
        return self.inner.info

    @property
    def fps(self) -> float:
        return self.inner.fps

    @property
    def robot_type(self) -> str | None:
        return self.inner.robot_type

    @property
    def features(self) -> Mapping[str, FeatureInfo]:
        return self.inner.features

    @property
    def numeric_columns(self) -> Sequence[str]:
        return self.inner.numeric_columns

    @property
    def tasks(self) -> Sequence[str]:
        return self.inner.tasks

    @property
    def task_by_index(self) -> Mapping[int, str]:
        return self.inner.task_by_index

    @property
    def cameras(self) -> Sequence[str]:
        return self.inner.cameras

    @property
    def num_episodes(self) -> int:
        return self.inner.num_episodes

    @property
    def num_frames(self) -> int:
        return self.inner.num_frames

    @property
    def episode_indices(self) -> np.ndarray:
        return self.inner.episode_indices

    @property
    def restricted_from(self) -> int | None:
        return self.inner.restricted_from

    @property
    def split(self) -> str | None:
        return self.inner.split

    @property
    def frames_are_images(self) -> bool:
        return self.inner.frames_are_images

    @property
    def read_workers(self) -> int:
        return self.inner.read_workers

    @read_workers.setter
    def read_workers(self, value: int) -> None:
        self.inner.read_workers = value

    @property
    def source_id(self) -> str | None:
        return self.inner.source_id

    @source_id.setter
    def source_id(self, value: str | None) -> None:
        self.inner.source_id = value

    @property
    def skipped_bad(self) -> dict[int, str]:
        return self.inner.skipped_bad

    @skipped_bad.setter
    def skipped_bad(self, value: dict[int, str]) -> None:
        self.inner.skipped_bad = value

    @property
    def decode_by_index(self) -> bool:
        return self.inner.decode_by_index

    @decode_by_index.setter
    def decode_by_index(self, value: bool) -> None:
        self.inner.decode_by_index = value

    def episode(self, ep: int) -> EpisodeInfo:
        return self.inner.episode(ep)

    def episode_length(self, ep: int) -> int:
        return self.inner.episode_length(ep)

    def episode_task(self, ep: int) -> str:
        return self.inner.episode_task(ep)

    def episode_metadata(self, ep: int) -> Mapping[str, Any]:
        return self.inner.episode_metadata(ep)

    def tfds_id(self, ep: int) -> str | None:
        return self.inner.tfds_id(ep)

    def gripper_convention(self) -> GripperConvention | None:
        return self.inner.gripper_convention()

    def fingerprint(self) -> str:
        return self.inner.fingerprint()

    def summary(self) -> dict[str, Any]:
        return self.inner.summary()

    def read_episode(self, ep: int, columns: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        return self.inner.read_episode(ep, columns)

    def iter_episodes(
        self, columns: Sequence[str] | None = None, episodes: Iterable[int] | None = None
    ) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
        return self.inner.iter_episodes(columns, episodes)

    def read_frames(
        self, ep: int, camera: str, frame_indices: Sequence[int] | np.ndarray
    ) -> np.ndarray:
        return self.inner.read_frames(ep, camera, frame_indices)

    def video_frame_count(self, ep: int, camera: str) -> int:
        return self.inner.video_frame_count(ep, camera)

    def video_path(self, ep: int, camera: str) -> Path:
        return self.inner.video_path(ep, camera)

    def video_packets(self, ep: int, camera: str) -> PacketRun | None:
        return self.inner.video_packets(ep, camera)

    def restrict(self, episodes: Iterable[int]) -> DatasetReader:
        """The wrapped reader's view (nothing kept)."""
        return self.inner.restrict(episodes)

    def reopen(self) -> DatasetReader:
        """The wrapped reader opened again (for another thread; nothing kept)."""
        return self.inner.reopen()

    def close(self) -> None:
        self.inner.close()

    def __enter__(self) -> KeptColumnsReader:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"KeptColumnsReader({self.inner!r}, kept={self.kept}, held={self.kept_bytes})"

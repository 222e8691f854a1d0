"""One read of the numeric columns for every stage of ``sieve select DATASET``.

Segmentation, the proprio encoder's fit, its encoding and the quality stage each walk the
whole dataset block by block (:func:`sieve.io.protocol.iter_blocks`). On files that hold a
row group per episode (what lerobot writes) each walk costs about 40 s at a million
episodes, almost all of it parsing parquet footers and decoding small row groups, so the
same columns were decoded four times.

:class:`KeptColumnsReader` wraps a reader. The first whole walk that asks for some of the
``kept`` columns reads all of them, keeps a copy of each block in memory, and hands the
stage the columns it asked for; a later walk over the same episodes, in the same order and
block size, whose columns are all kept, is served from memory. The blocks are the ones the
reader itself would give (its block boundaries depend on the episodes and the block size,
never on the columns), so every stage computes exactly what it computes from the files.

The copy is kept only while it fits ``max_bytes``: the size is estimated from the
dataset's metadata before the first walk, and counted while reading, so a dataset whose
columns do not fit is read from the files as before. :meth:`KeptColumnsReader.release`
drops the copy once the last stage that reads is done. Anything else (episodes, metadata,
videos, single-episode reads) goes to the wrapped reader.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator, Sequence
from typing import Any

import numpy as np

from sieve.io.protocol import BLOCK_FRAMES, EpisodeBlock, iter_blocks

__all__ = ["KEPT_COLUMNS_BYTES", "KeptColumnsReader"]

log = logging.getLogger(__name__)

#: Default memory for the kept columns: 1M episodes x 50 frames of an 8-dim state and a
#: 7-dim action in float32 take 3.0 GB.
KEPT_COLUMNS_BYTES = 4 * 2**30

_ITEMSIZE = {"float64": 8, "int64": 8, "uint64": 8, "float16": 2, "int16": 2, "uint16": 2}


def _frame_bytes(reader: Any, columns: Sequence[str]) -> int | None:
    """Bytes one frame of ``columns`` takes, from the reader's feature metadata (None when
    the metadata does not say)."""
    features = getattr(reader, "features", None)
    if features is None:
        return None
    total = 0
    for name in columns:
        spec = features.get(name)
        shape = getattr(spec, "shape", None)
        dtype = getattr(spec, "dtype", None)
        if shape is None or dtype is None:
            return None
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
    the memory they may take (0 keeps nothing). ``info`` says what happened, for the run's
    log and ``selection.json``.
    """

    def __init__(self, reader: Any, kept: Iterable[str], max_bytes: int = KEPT_COLUMNS_BYTES):
        numeric = set(getattr(reader, "numeric_columns", ()))
        self.inner = reader
        self.kept = [c for c in dict.fromkeys(kept) if c in numeric]
        self.max_bytes = int(max_bytes)
        self._blocks: list[EpisodeBlock] | None = None
        self._order: np.ndarray | None = None
        self._max_frames = 0
        self._bytes = 0
        self.served = 0  # walks served from memory
        self.info: dict[str, Any] = {"columns": list(self.kept), "max_bytes": self.max_bytes}
        estimate = None
        if self.kept:
            per_frame = _frame_bytes(reader, self.kept)
            if per_frame is not None:
                estimate = per_frame * int(getattr(reader, "num_frames", 0))
        self.info["estimated_bytes"] = estimate
        # None: not read yet; False: not kept (too large, or nothing to keep)
        self._state: bool | None = None
        if not self.kept or self.max_bytes <= 0 or (estimate is not None and estimate > max_bytes):
            self._state = False
            self.info["kept"] = False

    def __getattr__(self, name: str) -> Any:  # everything else is the wrapped reader's
        if name == "inner" or name.startswith("__"):  # not set yet (a copy being made)
            raise AttributeError(name)
        return getattr(self.inner, name)

    @property
    def kept_bytes(self) -> int:
        """Bytes of the copy now held."""
        return self._bytes if self._blocks is not None else 0

    def holds(self, columns: Sequence[str]) -> bool:
        """Whether a whole walk over ``columns`` would be served from memory."""
        return self._blocks is not None and set(columns) <= set(self.kept)

    def release(self) -> None:
        """Drop the kept copy (later walks read the files)."""
        if self._blocks is not None:
            log.debug("kept columns released: %.2f GB", self._bytes / 1e9)
        self._blocks = None
        self._order = None
        self._bytes = 0
        self._state = False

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
        if self._hit(columns, order, max_frames):
            self.served += 1
            blocks = self._blocks
            assert blocks is not None
            for block in blocks:
                yield EpisodeBlock(
                    block.episodes, block.offsets, {c: block.columns[c] for c in columns}
                )
            return
        if self._state is None and set(columns) & set(self.kept):
            yield from self._read_and_keep(columns, order, max_frames)
            return
        yield from iter_blocks(self.inner, columns, episodes=order.tolist(), max_frames=max_frames)

    def _hit(self, columns: list[str], order: np.ndarray, max_frames: int) -> bool:
        return (
            self.holds(columns)
            and max_frames == self._max_frames
            and self._order is not None
            and np.array_equal(order, self._order)
        )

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
            self.info["kept"] = self._state is True
            self.info["kept_bytes"] = self._bytes if self._state is True else 0

    def __repr__(self) -> str:
        return f"KeptColumnsReader({self.inner!r}, kept={self.kept}, held={self.kept_bytes})"

"""Read LeRobot datasets (v2.0, v2.1, v3.0) episode by episode with pyarrow and PyAV.

``open_dataset(root)`` reads only the metadata (``meta/``). Episode data is read on demand:
for v3.0 only the parquet row groups that hold the asked episode (and only the asked
columns); for v2.x the episode's own parquet file. Video frames are decoded from the
camera's mp4 at the episode-relative frame indices asked for (v3.0: offset by the
episode's ``from_timestamp`` inside the shared file), seeking to the nearest keyframe.
Each episode's rows come back in frame_index order, whatever order the file stores them
in (see "Row order" below).
"""

from __future__ import annotations

import copy
import logging
import os
import threading
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.dataset as pa_dataset
import pyarrow.parquet as pq

from sieve.errors import DatasetFormatError, EpisodeDataError, VideoError
from sieve.io.episodes import EpisodeInfo, EpisodeTable, FeatureInfo, VideoRef, fingerprint_of
from sieve.io.lerobot import layout
from sieve.io.lerobot.metadata import load_metadata
from sieve.io.lerobot.video import (
    PacketRun,
    VideoReaderCache,
    decode_at_timestamps,
    read_packet_run,
)
from sieve.io.protocol import (
    BLOCK_FRAMES,
    EpisodeBlock,
    GripperConvention,
    concatenate_episodes,
)
from sieve.io.read_ahead import READ_AHEAD_BLOCKS, map_ahead, read_ahead

__all__ = ["EpisodeInfo", "FeatureInfo", "LeRobotReader", "VideoRef", "open_lerobot"]

logger = logging.getLogger(__name__)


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


# Row order. Nothing in LeRobot's format says that the rows of a data file are stored in
# frame order, so every read checks the frame_index column (read with the asked columns)
# and gives each episode's rows sorted by it:
#
# - rows of an episode that are its own but out of order (a v2.x file, or a v3.0 row range
#   that holds exactly the episode) are sorted by frame_index, stably;
# - a v3.0 file whose rows are not grouped by episode (the episode's row range holds rows
#   of other episodes: the file was shuffled, or the episodes table is out of date) is
#   read whole once, its rows ordered by (episode_index, frame_index) with a stable sort,
#   and every episode of that file is taken from that regrouped copy (one file's asked
#   columns in memory, a warning once per file): the rows of one episode need not even be
#   contiguous;
# - an episode whose frame_index values are not 0..T-1, each once (a duplicate or a missing
#   frame), is refused, naming the episode and the file, since no order makes it right.
#
# A file already in order (what lerobot and SIEVE write) pays for decoding frame_index and a
# vectorised comparison of it per block. Where every row group holds one episode (lerobot's
# layout) the footer's statistics of episode_index say which, and episode_index itself is
# no longer decoded in block reads, which pays back most of it.
FRAME_INDEX = "frame_index"


def _frames_in_order(frame_index: np.ndarray, offsets: np.ndarray) -> bool:
    """Whether the frame_index of every episode (rows ``offsets[k]:offsets[k + 1]``) runs
    0, 1, ..., T-1."""
    if len(frame_index) == 0:
        return True
    starts = offsets[:-1]
    if (frame_index[starts] != 0).any():
        return False
    step = np.diff(frame_index)
    step[starts[1:] - 1] = 1  # a new episode starts: its first row was checked above
    return bool((step == 1).all())


def _frame_order(frame_index: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """The rows of every episode (``offsets`` as above) sorted by frame_index (stable)."""
    owner = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    return np.lexsort((frame_index, owner))


def _in_frame_order(arrays: dict[str, np.ndarray], offsets: np.ndarray) -> bool:
    """Sort the rows of ``arrays`` (a block's columns) by frame_index within each episode,
    in place; False where an episode's frames are not 0..T-1 each once (the per-episode
    read then says which)."""
    frames = arrays.get(FRAME_INDEX)
    if frames is None:
        return True
    frames = frames.reshape(len(frames))  # (T,), or (T, 1) stored as a list
    if _frames_in_order(frames, offsets):
        return True
    order = _frame_order(frames, offsets)
    if not _frames_in_order(frames[order], offsets):
        return False
    for name, values in arrays.items():
        arrays[name] = values[order]
    return True


def _with_index_columns(
    columns: list[str], schema: pa.Schema, *, episode_index: bool = True
) -> list[str]:
    """``columns`` and the episode_index (unless not asked for) and frame_index columns the
    file has: which episode each row is, and its place in the episode."""
    extra = [c for c in ("episode_index", FRAME_INDEX) if c in schema.names]
    if not episode_index:
        extra = [c for c in extra if c != "episode_index"]
    return list(dict.fromkeys([*columns, *extra]))


def _frame_problem(frame_index: np.ndarray) -> str:
    """What is wrong with an episode's frame_index (not each of 0..T-1 once)."""
    length = len(frame_index)
    values, counts = np.unique(frame_index, return_counts=True)
    parts = []
    repeated = values[counts > 1]
    if len(repeated):
        parts.append(f"frame(s) {repeated[:5].tolist()} appear more than once")
    missing = np.setdiff1d(np.arange(length), values)
    if len(missing):
        parts.append(f"frame(s) {missing[:5].tolist()} are missing")
    outside = values[(values < 0) | (values >= length)]
    if len(outside):
        parts.append(f"value(s) {outside[:5].tolist()} are outside 0..{length - 1}")
    return "; ".join(parts)


#: LeRobot v2.x (a file per episode): at most this many files make one block.
EPISODE_FILES_PER_BLOCK = 2048

#: Several read threads each read a whole data file: only where no file holds more than
#: this many blocks' rows (else one thread reads ahead, a block at a time).
FILE_UNIT_BLOCKS = 4


def default_read_workers() -> int:
    """Threads to read data files with: the usable cores, at most 4 (each holds one file's
    decoded columns, and a file's parsed footer: ~160 MB for 25,000 row groups)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, min(4, cores))


def _read_files(paths: list[str], schema: pa.Schema, columns: list[str]) -> pa.Table:
    """``columns`` of every file of ``paths`` (a file per episode), one after the other.

    Each file is opened and decoded in the calling thread (no pyarrow thread pool and no
    pre-buffering: for files of a few kilobytes their set-up cost more than the reading,
    so this takes about half the CPU of a dataset scan of the same files; the reader's own
    threads read several blocks at once). Files whose columns are not all of ``schema``'s
    types are read by a dataset scan with that schema instead, as before (it casts them)."""
    tables = []
    for path in paths:
        pf = pq.ParquetFile(path, pre_buffer=False)
        try:
            tables.append(pf.read(columns=columns, use_threads=False))
        finally:
            pf.close()
    want = pa.schema([schema.field(c) for c in columns])
    if all(t.schema.equals(want) for t in tables):
        return pa.concat_tables(tables)
    scan = pa_dataset.dataset(paths, schema=schema, format="parquet")
    return scan.to_table(columns=columns)


class LeRobotReader:
    """A LeRobot dataset on disk, around its :class:`EpisodeTable`; it implements
    :class:`sieve.io.protocol.DatasetReader`. Build it with :func:`open_lerobot` (or
    :func:`sieve.io.dispatch.open_dataset`)."""

    #: take an episode's frames by index (``length`` frames from ``from_timestamp``) even
    #: where ``to_timestamp`` disagrees with the length by more than a frame (export
    #: ``--reencode``); a window off by one frame is always accepted (video_check)
    decode_by_index: bool = False

    def __init__(self, table: EpisodeTable, *, version: str, info: dict[str, Any]) -> None:
        #: the episodes, tasks and features (shared with the views and the threads' twins)
        self.table = table
        self.version = version
        self.info = info
        self.robot_type: str | None = info.get("robot_type")
        self._pf_path: Path | None = None
        self._pf: pq.ParquetFile | None = None
        self._pf_offsets: np.ndarray | None = None
        # the row groups decoded last: consecutive episodes of one large row group (a file
        # rewritten by pandas or a conversion script) decode it once, not once each
        # (key, table), replaced as one value so that a reader shared by threads never
        # pairs one key with another key's table
        self._groups_cache: tuple[tuple[Any, ...], pa.Table] | None = None
        # a data file whose rows are not grouped by episode, read whole and regrouped
        # (see "Row order"): ((path, columns), its rows sorted, their episode_index)
        self._regrouped: tuple[tuple[str, tuple[str, ...]], pa.Table, np.ndarray] | None = None
        self._warned_unsorted: set[str] = set()  # those files (warned about once each)
        # per data file, the one episode each row group holds (from the footer's
        # statistics), or None: see _group_episodes (shared by the threads' twins)
        self._owners: dict[str, np.ndarray | None] = {}
        self._videos = VideoReaderCache()
        self._checked_video: set[tuple[int, str]] = set()
        self._fingerprint: str | None = None  # computed once (a run asks several times)
        #: episodes left out by ``--skip-bad`` and why (set by the command line)
        self.skipped_bad: dict[int, str] = {}
        #: the repo id the dataset was named by (``owner/name@revision``), if it was
        self.source_id: str | None = None
        #: threads :meth:`iter_blocks` reads with: 0 none (the caller's thread), 1 one
        #: thread reading a few blocks ahead, N > 1 threads reading a data file each
        self.read_workers = default_read_workers()
        self._largest_rows: int | None = None
        # episode -> its session fields of meta/episodes, read on first use
        self._session_fields: dict[int, dict[str, Any]] | None = None

    # --- metadata (the table's) -----------------------------------------------------
    @property
    def root(self) -> Path:
        return self.table.root

    @property
    def fps(self) -> float:
        return self.table.fps

    @property
    def features(self) -> dict[str, FeatureInfo]:
        return self.table.features

    @property
    def tasks(self) -> list[str]:
        return self.table.tasks

    @property
    def task_by_index(self) -> Mapping[int, str]:
        return self.table.task_by_index

    @property
    def cameras(self) -> list[str]:
        return self.table.cameras

    @property
    def numeric_columns(self) -> list[str]:
        return self.table.numeric_columns

    @property
    def episode_indices(self) -> np.ndarray:
        return self.table.episode_indices

    @property
    def num_episodes(self) -> int:
        return self.table.num_episodes

    @property
    def num_frames(self) -> int:
        return self.table.num_frames

    @property
    def restricted_from(self) -> int | None:
        """The whole dataset's number of episodes, for a view made by :meth:`restrict`."""
        return self.table.restricted_from

    def episode(self, ep: int) -> EpisodeInfo:
        """The on-disk location of episode ``ep``."""
        return self.table.episode(ep)

    def episode_length(self, ep: int) -> int:
        return self.table.episode(ep).length

    def episode_task(self, ep: int) -> str:
        return self.table.episode_task(ep)

    def episode_metadata(self, ep: int) -> dict[str, Any]:
        """The episode's fields of ``meta/episodes`` that name a recording session or time
        (``session``, ``date``, ``recorded_at``, ...; sieve.io.lerobot.session_fields),
        for the session check of ``sieve select``; empty where the dataset has none."""
        self.episode(ep)  # raises, naming the episode, when it does not exist
        if self._session_fields is None:
            from sieve.io.lerobot.session_fields import read_session_fields

            self._session_fields = read_session_fields(self.root, self.version)
        return dict(self._session_fields.get(int(ep), {}))

    def summary(self) -> dict[str, Any]:
        """A JSON-able description of the dataset."""
        return self.table.summary(
            version=self.version, robot_type=self.robot_type, fingerprint=self.fingerprint()
        )

    def restrict(self, episodes: Iterable[int]) -> LeRobotReader:
        """A view of this dataset with only ``episodes`` (for ``--episodes`` and friends).

        Its :meth:`fingerprint` stays the whole dataset's, so a selection made on the view
        still matches the dataset on export; :attr:`restricted_from` holds the number of
        episodes of the whole dataset.
        """
        view = LeRobotReader(
            self.table.restrict(episodes, self.fingerprint()), version=self.version, info=self.info
        )
        view._session_fields = self._session_fields
        view.read_workers = self.read_workers
        return view

    def fingerprint(self) -> str:
        """A stable hash of the metadata (version, fps, features, episodes, tasks)."""
        if self.table.whole_fingerprint is not None:
            return self.table.whole_fingerprint
        if self._fingerprint is None:
            self._fingerprint = fingerprint_of(self._fingerprint_payload())
        return self._fingerprint

    def _fingerprint_payload(self) -> dict[str, Any]:
        """What :meth:`fingerprint` hashes: at a million episodes a second or so to build
        and encode, hence done once per reader."""
        return {
            "version": self.version,
            "fps": self.fps,
            "features": {k: [f.dtype, list(f.shape)] for k, f in sorted(self.features.items())},
            "episodes": [
                [e.index, e.length, list(e.tasks)] for _, e in sorted(self.table.episodes.items())
            ],
            "tasks": self.tasks,
        }

    # --- what other formats have (protocol members with their "not available" value) --
    @property
    def split(self) -> str | None:
        """LeRobot datasets have no splits."""
        return None

    def tfds_id(self, ep: int) -> str | None:
        """Not a TFDS dataset: no id."""
        return None

    def gripper_convention(self) -> GripperConvention | None:
        """LeRobot has no format convention for the gripper (it is detected)."""
        return None

    def holds(self, columns: Sequence[str]) -> bool:
        """A reader of files holds no columns in memory."""
        return False

    @property
    def frames_are_images(self) -> bool:
        """LeRobot frames come from mp4 files."""
        return False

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
        A data file that cannot be decoded (corrupt pages, wrong column types) raises
        :class:`DatasetFormatError` naming the episode and the file.
        """
        info = self.episode(ep)
        try:
            return self._read_episode(info, columns)
        except (DatasetFormatError, EpisodeDataError):
            raise
        except (pa.ArrowException, OSError, ValueError, TypeError, IndexError) as exc:
            if isinstance(exc, OSError) and exc.errno is not None:
                raise  # a real I/O problem (permissions, disk), not a corrupt file
            detail = " ".join(str(exc).split())[:200]
            raise DatasetFormatError(
                f"episode {info.index}: data file {self.root / info.data_path} cannot be read"
                f" ({type(exc).__name__}: {detail}); the file is corrupt: re-download it, or"
                f" leave the episode out with --exclude-episodes {info.index}"
            ) from exc

    def _read_episode(
        self, info: EpisodeInfo, columns: Sequence[str] | None
    ) -> dict[str, np.ndarray]:
        what = f"episode {info.index} ({info.data_path})"
        if info.length == 0:
            raise EpisodeDataError(
                f"episode {info.index} is empty (length 0 in the episode metadata); leave it out"
                f" with --exclude-episodes {info.index}"
            )
        pf, offsets = self._parquet(info.data_path)
        cols = self._resolve_columns(info.index, columns, pf.schema_arrow)
        read_cols = _with_index_columns(cols, pf.schema_arrow)
        table = self._regrouped_rows(info, read_cols, known_only=True)
        if table is None:
            table = self._range_rows(info, pf, offsets, read_cols)
            if "episode_index" in table.column_names:
                ep_col = table.column("episode_index").to_numpy()
                if len(ep_col) != info.length or (len(ep_col) and (ep_col != info.index).any()):
                    table = self._regrouped_rows(info, read_cols, known_only=False)
                    assert table is not None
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
        if FRAME_INDEX in table.column_names:
            table = self._sorted_by_frame(table, info, what)
        return {c: _column_to_numpy(table.column(c), c, what) for c in cols}

    def _range_rows(
        self, info: EpisodeInfo, pf: pq.ParquetFile, offsets: np.ndarray, read_cols: list[str]
    ) -> pa.Table:
        """The rows of the episode's row range (columns ``read_cols``), whatever they hold."""
        stop = min(info.row_stop, int(offsets[-1]))
        first = int(np.searchsorted(offsets, info.row_start, side="right") - 1)
        last = int(np.searchsorted(offsets, stop, side="left"))
        groups = list(range(max(first, 0), max(last, first + 1)))
        groups = [g for g in groups if g < pf.metadata.num_row_groups]
        table = self._decode_groups(
            info.data_path, pf, offsets, groups, read_cols, info.row_stop - info.row_start
        )
        base = int(offsets[groups[0]]) if groups else 0
        return table.slice(info.row_start - base, info.row_stop - info.row_start)

    def _regrouped_rows(
        self, info: EpisodeInfo, read_cols: list[str], *, known_only: bool
    ) -> pa.Table | None:
        """The episode's rows found by episode_index in its whole data file, regrouped (see
        "Row order" above): the file is read and sorted once, and kept for the next
        episodes of the file. ``known_only``: only from a file already regrouped (else
        None)."""
        key = (info.data_path, tuple(read_cols))
        cached = self._regrouped
        if cached is None or cached[0] != key:
            if known_only:
                return None
            if info.data_path not in self._warned_unsorted:
                self._warned_unsorted.add(info.data_path)
                logger.warning(
                    "episode %d: rows %d..%d of %s are not this episode (the file's rows are"
                    " not grouped by episode, or the episodes table is out of date); reading"
                    " the file whole and finding each episode's rows by episode_index, which"
                    " is slower: rewrite it sorted by episode_index, frame_index",
                    info.index,
                    info.row_start,
                    info.row_stop,
                    info.data_path,
                )
            table, owners = self._regroup_file(info.data_path, read_cols)
            cached = self._regrouped = (key, table, owners)
        _, table, owners = cached
        lo, hi = np.searchsorted(owners, [info.index, info.index + 1])
        return table.slice(int(lo), int(hi - lo))

    def _regroup_file(self, rel: str, read_cols: list[str]) -> tuple[pa.Table, np.ndarray]:
        """Data file ``rel`` (columns ``read_cols``) with its rows sorted by (episode_index,
        frame_index), stably, and the sorted episode_index."""
        whole = self._parquet(rel)[0].read(columns=read_cols)
        n = whole.num_rows
        owners = _column_to_numpy(whole.column("episode_index"), "episode_index", rel)
        owners = owners.reshape(n)
        if FRAME_INDEX in whole.column_names:
            frames = _column_to_numpy(whole.column(FRAME_INDEX), FRAME_INDEX, rel).reshape(n)
            order = np.lexsort((frames, owners))
        else:
            order = np.argsort(owners, kind="stable")
        return whole.take(order), owners[order]

    @staticmethod
    def _sorted_by_frame(table: pa.Table, info: EpisodeInfo, what: str) -> pa.Table:
        """The episode's rows sorted by frame_index; refuses frames that are not 0..T-1 once."""
        frames = _column_to_numpy(table.column(FRAME_INDEX), FRAME_INDEX, what)
        frames = frames.reshape(len(frames))
        whole = np.array([0, len(frames)], dtype=np.int64)
        if _frames_in_order(frames, whole):
            return table
        order = np.argsort(frames, kind="stable")
        if not _frames_in_order(frames[order], whole):
            raise EpisodeDataError(
                f"{what}: frame_index should hold each of 0..{len(frames) - 1} once, but"
                f" {_frame_problem(frames)}; the data file is corrupt: re-download it, or"
                f" leave the episode out with --exclude-episodes {info.index}"
            )
        return table.take(order)

    def iter_episodes(
        self, columns: Sequence[str] | None = None, episodes: Iterable[int] | None = None
    ) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
        """Yield ``(episode_index, columns)`` one episode at a time (sorted unless given)."""
        order = self.episode_indices.tolist() if episodes is None else [int(e) for e in episodes]
        for ep in order:
            yield ep, self.read_episode(ep, columns)

    def iter_blocks(
        self,
        columns: Sequence[str],
        *,
        episodes: Iterable[int] | None = None,
        max_frames: int = BLOCK_FRAMES,
    ) -> Iterator[EpisodeBlock]:
        """The episodes (sorted unless given) in blocks of consecutive episodes of one data
        file, each block's rows decoded once (:func:`sieve.io.protocol.iter_blocks`).

        A block whose rows do not check out (an episode_index that is not the metadata's, an
        empty episode, nulls, a column that does not decode) is read again episode by
        episode, so that every error and warning is the one :meth:`read_episode` gives.
        Blocks are read by :attr:`read_workers` background threads (each with its own open
        files) while the caller works on the current one: the same blocks, in the same
        order, whatever the number of threads."""
        order = self.episode_indices.tolist() if episodes is None else [int(e) for e in episodes]
        if self.read_workers <= 0:
            yield from self._blocks_in_order(order, columns, max_frames)
        elif self.read_workers == 1 or self._largest_file_rows() > FILE_UNIT_BLOCKS * max_frames:
            # one thread: a file this large read whole by each of several threads would hold
            # several files' columns at once
            twin = self._data_twin()
            yield from read_ahead(
                twin._blocks_in_order(order, columns, max_frames), READ_AHEAD_BLOCKS
            )
        else:
            yield from self._blocks_from_threads(order, columns, max_frames)

    def block_plan(
        self, episodes: Iterable[int] | None = None, max_frames: int = BLOCK_FRAMES
    ) -> list[np.ndarray]:
        """The episodes of each block :meth:`iter_blocks` gives for ``episodes`` and
        ``max_frames``, from the metadata alone (what serves a walk from columns kept in
        memory with the blocks the files would give, :mod:`sieve.io.kept_columns`)."""
        order = self.episode_indices.tolist() if episodes is None else [int(e) for e in episodes]
        return [
            np.array([info.index for info in group], dtype=np.int64)
            for unit in self._file_units(order, max_frames)
            for group in unit
        ]

    def _largest_file_rows(self) -> int:
        """Rows of the largest data file (from the episode metadata; computed once)."""
        if self._largest_rows is None:
            self._largest_rows = max((e.row_stop for e in self.table.episodes.values()), default=0)
        return self._largest_rows

    def _data_twin(self) -> LeRobotReader:
        """This reader with its own (not yet opened) data files, for another thread."""
        twin = copy.copy(self)
        twin._pf = twin._pf_path = twin._pf_offsets = None
        twin._groups_cache = twin._regrouped = None
        twin._videos = VideoReaderCache()
        twin._checked_video = set()
        return twin

    def _file_units(self, order: list[int], max_frames: int) -> Iterator[list[list[EpisodeInfo]]]:
        """The blocks of :meth:`iter_blocks` (each a list of episodes), grouped by run of
        consecutive blocks in one data file."""
        # LeRobot v2.x: a file per episode, so a block spans many files (each of its own
        # unit: one thread reads a block); v3.0: a block stays inside one data file
        per_file = self.version != layout.CODEBASE_V3
        unit: list[list[EpisodeInfo]] = []
        group: list[EpisodeInfo] = []
        frames = 0
        for ep in order:
            info = self.episode(ep)
            new_file = bool(group) and info.data_path != group[-1].data_path
            full = frames >= max_frames or (per_file and len(group) >= EPISODE_FILES_PER_BLOCK)
            if group and ((new_file and not per_file) or full):
                unit.append(group)
                if new_file:
                    yield unit
                    unit = []
                group, frames = [], 0
            group.append(info)
            frames += info.length
        if group:
            unit.append(group)
        if unit:
            yield unit

    def _blocks_in_order(
        self, order: list[int], columns: Sequence[str], max_frames: int
    ) -> Iterator[EpisodeBlock]:
        try:
            for unit in self._file_units(order, max_frames):
                for group in unit:
                    yield self._read_block(group, columns)
        finally:
            # the pass is over: free the last large group (or regrouped file)
            self._groups_cache = self._regrouped = None

    def _blocks_from_threads(
        self, order: list[int], columns: Sequence[str], max_frames: int
    ) -> Iterator[EpisodeBlock]:
        """:meth:`_blocks_in_order` with :attr:`read_workers` threads, each reading a data
        file's blocks at a time (with its own open files); the same blocks in the same order,
        and an error after the blocks read before it."""
        twins = threading.local()

        def read_unit(
            unit: list[list[EpisodeInfo]],
        ) -> tuple[list[EpisodeBlock], BaseException | None]:
            twin = getattr(twins, "reader", None)
            if twin is None:
                twin = twins.reader = self._data_twin()
            blocks: list[EpisodeBlock] = []
            try:
                for group in unit:
                    blocks.append(twin._read_block(group, columns))
                return blocks, None
            except Exception as exc:  # raised by the caller after the blocks before it
                return blocks, exc
            finally:  # let the file (and its parsed footer) go
                twin._groups_cache = twin._regrouped = None
                twin._pf = twin._pf_path = twin._pf_offsets = None

        units = self._file_units(order, max_frames)
        for blocks, error in map_ahead(read_unit, units, self.read_workers):
            yield from blocks
            if error is not None:
                raise error

    def _group_episodes(self, rel: str) -> np.ndarray | None:
        """The episode each row group of data file ``rel`` holds by the footer's statistics
        of episode_index (min = max), -1 for a group that holds several or says nothing;
        None when no group holds one episode. Computed once per file and kept (a few
        microseconds and 8 bytes a row group), so that later passes decode frame_index in
        place of episode_index rather than beside it."""
        if rel in self._owners:
            return self._owners[rel]
        meta = self._parquet(rel)[0].metadata
        owners: np.ndarray | None = None
        # the column paths from a row group's metadata, not from ``meta.schema``: pyarrow
        # keeps a file's parsed footer alive for good once its schema object has been made
        # (about 150 MB for 25,000 row groups: at 1M episodes in 40 such files, segmentation
        # peaked at 5.35 GB, not 1.8 GB; benchmarks/bench_targets.py)
        first = meta.row_group(0) if meta.num_row_groups else None
        paths = [first.column(k).path_in_schema for k in range(first.num_columns)] if first else []
        if "episode_index" in paths:
            column = paths.index("episode_index")
            owners = np.full(meta.num_row_groups, -1, dtype=np.int64)
            for group in range(meta.num_row_groups):
                stats = meta.row_group(group).column(column).statistics
                if stats is not None and stats.has_min_max and stats.min == stats.max:
                    owners[group] = int(stats.min)
            if not (owners >= 0).any():
                owners = None
        self._owners[rel] = owners
        return owners

    def _decode_groups(
        self,
        rel: str,
        pf: pq.ParquetFile,
        offsets: np.ndarray,
        groups: list[int],
        read_cols: list[str],
        rows_wanted: int,
    ) -> pa.Table:
        """Row groups ``groups`` of data file ``rel`` (columns ``read_cols``), decoded once
        for consecutive reads: a single group holding more than the ``rows_wanted`` rows of
        this read (other episodes too) is kept for the next read, episode or block."""
        key = (rel, tuple(groups), tuple(read_cols))
        cached = self._groups_cache
        if cached is not None and cached[0] == key:
            return cached[1]
        if not groups:
            return pf.schema_arrow.empty_table()
        table = pf.read_row_groups(groups, columns=read_cols)
        if len(groups) == 1 and int(offsets[groups[0] + 1] - offsets[groups[0]]) > rows_wanted:
            self._groups_cache = (key, table)
        return table

    def _read_block(self, infos: list[EpisodeInfo], columns: Sequence[str]) -> EpisodeBlock:
        regrouped = self._regrouped is not None and self._regrouped[0][0] == infos[0].data_path
        try:
            if regrouped:  # rows not grouped by episode: read_episode finds them
                block = None
            elif len(infos) > 1 and infos[0].data_path != infos[1].data_path:
                block = self._read_files_fast(infos, columns)
            else:
                block = self._read_block_fast(infos, columns)
        except (DatasetFormatError, EpisodeDataError, pa.ArrowException, ValueError, TypeError):
            block = None
        except OSError as exc:
            if exc.errno is not None:
                raise  # a real I/O problem (permissions, disk), as in read_episode
            block = None  # a corrupt file: read_episode names the episode and the file
        if block is None:  # the careful path: each episode read (and checked) on its own
            return concatenate_episodes(
                [(info.index, self.read_episode(info.index, columns)) for info in infos], columns
            )
        return block

    def _read_block_fast(
        self, infos: list[EpisodeInfo], columns: Sequence[str]
    ) -> EpisodeBlock | None:
        """Episodes of one data file whose rows lie in increasing order, decoded at once;
        None when the block needs the per-episode path."""
        starts = np.array([i.row_start for i in infos], dtype=np.int64)
        stops = np.array([i.row_stop for i in infos], dtype=np.int64)
        lengths = np.array([i.length for i in infos], dtype=np.int64)
        if (lengths <= 0).any() or ((stops - starts) != lengths).any():
            return None
        if len(infos) > 1 and (starts[1:] < stops[:-1]).any():
            return None
        pf, offsets = self._parquet(infos[0].data_path)
        cols = self._resolve_columns(infos[0].index, columns, pf.schema_arrow)
        if "episode_index" not in pf.schema_arrow.names:
            return None
        lo, hi = int(starts[0]), int(stops[-1])
        if hi > int(offsets[-1]):
            return None
        first = int(np.searchsorted(offsets, lo, side="right") - 1)
        last = int(np.searchsorted(offsets, hi, side="left"))
        groups = list(range(first, last))
        # the episode of every row from the footer where each row group holds one episode
        # (what lerobot writes): episode_index is not decoded, frame_index is
        owners = None if "episode_index" in cols else self._group_episodes(infos[0].data_path)
        if owners is not None and not (owners[first:last] >= 0).all():
            owners = None
        read_cols = _with_index_columns(cols, pf.schema_arrow, episode_index=owners is None)
        table = self._decode_groups(infos[0].data_path, pf, offsets, groups, read_cols, hi - lo)
        table = table.slice(lo - int(offsets[first]), hi - lo)
        what = f"episodes {infos[0].index}..{infos[-1].index} ({infos[0].data_path})"
        arrays = {c: _column_to_numpy(table.column(c), c, what) for c in read_cols}
        if owners is not None:
            rows_per_group = np.diff(offsets[first : last + 1])
            skip = lo - int(offsets[first])
            arrays["episode_index"] = np.repeat(owners[first:last], rows_per_group)[
                skip : skip + hi - lo
            ]
        block_offsets = np.zeros(len(infos) + 1, dtype=np.int64)
        np.cumsum(lengths, out=block_offsets[1:])
        if hi - lo != int(block_offsets[-1]):  # gaps between the episodes: keep their rows
            rows = np.repeat(starts - lo - block_offsets[:-1], lengths) + np.arange(
                int(block_offsets[-1])
            )
            arrays = {c: v[rows] for c, v in arrays.items()}
        episodes = np.array([i.index for i in infos], dtype=np.int64)
        if not np.array_equal(arrays["episode_index"], np.repeat(episodes, lengths)):
            return None
        if not _in_frame_order(arrays, block_offsets):
            return None
        return EpisodeBlock(
            episodes=episodes,
            offsets=block_offsets,
            columns={c: arrays[c] for c in cols},
        )

    def _read_files_fast(
        self, infos: list[EpisodeInfo], columns: Sequence[str]
    ) -> EpisodeBlock | None:
        """Episodes of as many data files, one episode each (LeRobot v2.x), each file
        decoded in this thread (see :func:`_read_files`); None when anything does not check
        out, for the per-episode path to explain."""
        lengths = np.array([i.length for i in infos], dtype=np.int64)
        if (lengths <= 0).any() or any(i.row_start != 0 for i in infos):
            return None
        if len({i.data_path for i in infos}) != len(infos):
            return None
        try:
            schema = self._parquet(infos[0].data_path)[0].schema_arrow
            cols = self._resolve_columns(infos[0].index, columns, schema)
            if "episode_index" not in schema.names:
                return None
            read_cols = _with_index_columns(cols, schema)
            table = _read_files([str(self.root / i.data_path) for i in infos], schema, read_cols)
        except (OSError, pa.ArrowException, ValueError, TypeError):
            return None  # a missing or corrupt file: read_episode names it
        episodes = np.array([i.index for i in infos], dtype=np.int64)
        what = f"episodes {infos[0].index}..{infos[-1].index} ({len(infos)} data files)"
        if table.num_rows != int(lengths.sum()):
            return None
        arrays = {c: _column_to_numpy(table.column(c), c, what) for c in read_cols}
        if not np.array_equal(arrays["episode_index"], np.repeat(episodes, lengths)):
            return None
        offsets = np.zeros(len(infos) + 1, dtype=np.int64)
        np.cumsum(lengths, out=offsets[1:])
        if not _in_frame_order(arrays, offsets):
            return None
        return EpisodeBlock(
            episodes=episodes, offsets=offsets, columns={c: arrays[c] for c in cols}
        )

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
        """Refuse a video window that disagrees with the episode's length by more than a
        frame (unless :attr:`decode_by_index`) or whose frames by index reach into the
        next episode's (see :mod:`sieve.io.lerobot.video_check`)."""
        from sieve.io.lerobot import video_check as vc

        key = (ep, camera)
        if key in self._checked_video:
            return
        ref = self._camera(ep, camera)
        length = self.episode_length(ep)
        header = vc.header_of(self._videos.get(self.root / ref.path))
        problem = vc.window_problem(ep, camera, ref, length, self.fps, file_frames=header.frames)
        if problem is not None and problem.kind == "window" and self.decode_by_index:
            problem = None
        problem = problem or vc.end_problem(ep, camera, ref, length, self.fps, header)
        problem = problem or vc.overlap_problem(self, ep, camera, ref, length)
        if problem is not None:
            raise VideoError(f"episode {ep}, camera {camera!r}: {problem.detail}")
        self._checked_video.add(key)

    def frame_window(self, ep: int, camera: str) -> tuple[Path, float, float]:
        """The mp4 of ``camera`` in episode ``ep`` and the time range ``[start, stop)`` of
        its frames by index (``length`` frames from ``from_timestamp``), checked."""
        self._check_video(ep, camera)
        ref = self._camera(ep, camera)
        start = ref.from_timestamp
        return self.root / ref.path, start, start + self.episode_length(ep) / self.fps

    def video_packets(self, ep: int, camera: str) -> PacketRun | None:
        """The packets of :meth:`frame_window` in the camera's mp4 (demuxed, not decoded)."""
        path, start, stop = self.frame_window(ep, camera)
        return read_packet_run(self._videos.get(path), start, stop, fps=self.fps)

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
    def reopen(self) -> LeRobotReader:
        """The same dataset (and episode restriction) with its own open files (a thread's)."""
        fresh = open_lerobot(self.root)
        if self.restricted_from is None:
            return fresh
        view = fresh.restrict(self.episode_indices.tolist())
        view.table.restricted_from = self.restricted_from
        view.table.whole_fingerprint = self.table.whole_fingerprint
        return view

    def close(self) -> None:
        self._videos.close()
        self._pf = None
        self._pf_path = None
        self._groups_cache = self._regrouped = None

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


def open_lerobot(root: str | os.PathLike[str]) -> LeRobotReader:
    """Open the LeRobot dataset at ``root`` (the directory holding ``meta/``). For any
    dataset SIEVE reads (RLDS too) use :func:`sieve.io.dispatch.open_dataset`."""
    meta = load_metadata(root)
    table = EpisodeTable(
        meta.root,
        fps=float(meta.info["fps"]),
        features=meta.features,
        episodes=meta.episodes,
        tasks=meta.tasks,
        task_by_index=meta.task_by_index,
    )
    reader = LeRobotReader(table, version=meta.version, info=meta.info)
    logger.debug("opened %r", reader)
    return reader

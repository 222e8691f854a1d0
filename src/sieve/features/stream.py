"""Segment features read block by block, never all at once.

A features parquet or an embedding store can hold more than this machine's memory:
1,000,000 episodes x 3 segments x 3072 dims (V-JEPA 2 ViT-L) is 37 GB of float32.
Selection needs the full-width vectors only for the PCA (:mod:`sieve.stages.reduction`), which
reads them twice: once to accumulate the covariance, once to project every row to 256
dims. :class:`StreamedFeatures` serves those two passes from disk. It keeps in memory
only the per-row episode and segment indices (16 bytes a segment); the vectors arrive
in fixed-size row blocks, so memory stays O(block rows x dim) whatever the pool size.

Rows may be stored in any order (shards of an interrupted embedding run, a file written
by another tool). Each block comes with the sorted positions of its rows, so the
projection lands in (episode, segment) order. When the stored order is already sorted,
which is how SIEVE writes features, the blocks are the same row ranges the in-memory
:class:`~sieve.features.table.SegmentFeatures` yields, and the PCA, hence the selection, is
bit-for-bit the same as reading the whole file into memory.

The checks are those of :class:`~sieve.features.table.SegmentFeatures`. The index columns are
checked when the features are opened: a missing column, nulls, duplicated pairs, segment
gaps. The vectors are checked during the first pass that reads them all (nulls, ragged
rows, NaN/inf): the PCA's fit, or its projection when the fit read only a sample of whole
row groups (:meth:`StreamedFeatures.row_group_sample`). Every error names the episode and
the segment.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import os
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from sieve.errors import FeaturesError
from sieve.features import _plain_pages, _row_groups
from sieve.features.table import (
    FEATURE_COLUMNS,
    FEATURES_METADATA_KEY,
    FEATURES_WRITE_OPTIONS,
    SegmentFeatures,
    SegmentIndexViews,
    _as_index,
    check_segment_index,
)
from sieve.io.read_ahead import READ_AHEAD_BLOCKS, read_ahead

__all__ = ["StreamedFeatures", "write_features_parquet"]

#: Blocks decoded ahead of the caller (:func:`~sieve.io.read_ahead.read_ahead`).
_AHEAD = READ_AHEAD_BLOCKS

logger = logging.getLogger(__name__)

#: A file at least this large whose vectors pyarrow must decode is worth a hint.
_SLOW_LAYOUT_HINT_BYTES = 1 << 30


#: What pyarrow raises on a damaged file: its own errors, I/O errors, and a footer whose
#: column names no longer decode as UTF-8.
_READ_ERRORS = (pa.ArrowException, OSError, UnicodeDecodeError)

#: Rows decoded per parquet read (before re-blocking); bounded by bytes for wide rows.
_READ_BYTES = 8 * 1024**2


class StreamedFeatures(SegmentIndexViews):
    """Segment features on disk: indices in memory, vectors read in blocks.

    Build with :meth:`from_parquet` or :meth:`from_files` (the shards of an embedding
    store). Offers the index views of :class:`~sieve.features.table.SegmentFeatures`
    (``episodes``, ``offsets``, ``lengths``, ...), :meth:`subset`, and :meth:`blocks`,
    which is what :func:`sieve.stages.reduction.reduce_features` reads.
    """

    def __init__(
        self,
        files: Sequence[Path],
        raw_episode: np.ndarray,
        raw_segment: np.ndarray,
        dim: int,
        *,
        source: str,
        keep: np.ndarray | None = None,
        footers: Sequence[pq.FileMetaData] | None = None,
    ) -> None:
        self.files = list(files)
        self.source = source
        self._raw_ep = raw_episode  # per stored row, in storage order
        self._raw_seg = raw_segment
        self._keep = keep  # None: every stored row
        self._dim = int(dim)
        self._footers = None if footers is None else list(footers)  # parsed once, kept
        self._groups: list[_row_groups.RowGroup] | None = None  # listed on first read
        self._hinted: set[Path] = set()  # files said to be in a slow layout
        kept = np.arange(raw_episode.size) if keep is None else np.flatnonzero(keep)
        if kept.size == 0:
            raise FeaturesError(f"{source} holds no segment of the episodes asked for")
        ep, seg = raw_episode[kept], raw_segment[kept]
        order, starts = check_segment_index(ep, seg)
        # dest[stored row] = its sorted position (-1: not kept)
        self._dest: np.ndarray | None = None
        self._contiguous = order is None and keep is None
        if not self._contiguous:
            dest = np.full(raw_episode.size, -1, dtype=np.int64)
            dest[kept if order is None else kept[order]] = np.arange(kept.size, dtype=np.int64)
            self._dest = dest
        if order is not None:
            ep, seg = ep[order], seg[order]
        self.episode_index = ep
        self.segment_index = seg
        self._starts = starts

    # ---- construction -------------------------------------------------------------------

    @classmethod
    def from_parquet(cls, path: str | os.PathLike[str]) -> StreamedFeatures:
        """Open a features parquet (columns ``episode_index``, ``segment_index``,
        ``feature``; any row order) without reading its vectors."""
        p = Path(path)
        if not p.exists():
            raise FeaturesError(f"features file {p} does not exist")
        return cls.from_files([p], source=f"features parquet {p}")

    @classmethod
    def from_files(
        cls,
        paths: Iterable[str | os.PathLike[str]],
        *,
        source: str,
        episodes: Iterable[int] | None = None,
    ) -> StreamedFeatures:
        """Open parquet files that together hold the features (e.g. store shards), read
        in the order given. ``episodes``: keep only these."""
        files = [Path(p) for p in paths]
        if not files:
            raise FeaturesError(f"{source} has no files")
        eps, segs, footers = [], [], []
        dim: int | None = None
        for f in files:
            ep, seg, d, footer = _read_index(f)
            footers.append(footer)
            if dim is None:
                dim = d
            elif d is not None and d != dim:
                raise FeaturesError(
                    f"{source}: {f} holds {d}-dim features, {files[0]} holds {dim}; all "
                    "vectors must have the same length"
                )
            eps.append(ep)
            segs.append(seg)
        raw_ep = np.concatenate(eps)
        raw_seg = np.concatenate(segs)
        if raw_ep.size == 0 or dim is None:
            raise FeaturesError(f"{source} is empty: it has no segments")
        keep = None
        if episodes is not None:
            wanted = (
                episodes.astype(np.int64, copy=False)
                if isinstance(episodes, np.ndarray)
                else np.fromiter((int(e) for e in episodes), dtype=np.int64)
            )
            keep = np.isin(raw_ep, wanted)
            if keep.all():
                keep = None
        return cls(files, raw_ep, raw_seg, dim, source=source, keep=keep, footers=footers)

    def subset(self, episodes: np.ndarray | list[int]) -> StreamedFeatures:
        """The features of ``episodes`` only (those without features are ignored)."""
        keep = np.isin(self._raw_ep, np.asarray(episodes, dtype=np.int64))
        if self._keep is not None:
            keep &= self._keep
        return StreamedFeatures(
            self.files,
            self._raw_ep,
            self._raw_seg,
            self._dim,
            source=self.source,
            keep=None if keep.all() else keep,
            footers=self._footers,
        )

    # ---- views (as SegmentFeatures) -------------------------------------------------------

    @property
    def num_segments(self) -> int:
        return int(self.episode_index.size)

    @property
    def dim(self) -> int:
        return self._dim

    @property
    def nbytes(self) -> int:
        """Size of the vectors as float32 (what loading them all would take)."""
        return self.num_segments * self._dim * 4

    def __repr__(self) -> str:
        return (
            f"StreamedFeatures({self.num_episodes} episodes, {self.num_segments} segments, "
            f"dim {self.dim}, {len(self.files)} file(s))"
        )

    # ---- reading --------------------------------------------------------------------------

    #: :meth:`blocks` takes ``shift`` (the PCA's projection centres the rows that way).
    subtracts_shift = True

    def blocks(
        self, rows: int, *, check: bool = False, shift: np.ndarray | None = None
    ) -> Iterator[tuple[slice | np.ndarray, np.ndarray]]:
        """``(positions, block)``: every kept row once, ``rows`` at a time (the last block
        may be shorter), ``block`` float32 ``(m, dim)`` and ``positions`` the rows' sorted
        positions (a slice when they are consecutive). The block's memory is reused by the
        next one: consume it before advancing. ``check``: validate the vectors (nulls,
        length, NaN/inf) and raise naming the episode and segment. ``shift``: a float32
        ``(dim,)`` vector subtracted from every row while it is read (the floats of
        ``np.subtract(block, shift)``, without a pass of its own).
        """
        next_sorted = 0  # contiguous case: sorted position of the next row
        if shift is not None:
            shift = np.ascontiguousarray(shift, dtype=np.float32)
            if shift.shape != (self._dim,):
                raise ValueError(f"shift must have shape ({self._dim},), got {shift.shape}")
        pieces = self._pieces(self._all_groups(), check, rows, shift)
        for pos, block in _reblocked(pieces, rows, self._dim):
            m = block.shape[0]
            if pos is None:
                yield slice(next_sorted, next_sorted + m), block
            elif pos[-1] - pos[0] == m - 1 and np.all(np.diff(pos) == 1):
                yield slice(int(pos[0]), int(pos[0]) + m), block
            else:
                yield pos.copy(), block
            next_sorted += m

    def row_group_sample(
        self, fit_rows: int, seed: int, *, min_rows: int = 1
    ) -> _RowGroupSample | None:
        """Whole row groups holding about ``fit_rows`` of the kept rows, drawn (seeded)
        from every stretch of the files (:func:`~sieve.features._row_groups.spread_sample`),
        for a PCA fit that reads only its sample. None when the files have too few row
        groups for that (or the sample would hold fewer than ``min_rows`` rows): sample
        rows instead."""
        groups = self._all_groups()
        kept = np.array([self._kept_in(g) for g in groups], dtype=np.int64)
        picked = _row_groups.spread_sample(kept, int(fit_rows), int(seed))
        sampled = 0 if picked is None else int(kept[picked].sum())
        if picked is None or sampled < min_rows:
            return None
        return _RowGroupSample(self, [groups[i] for i in picked], sampled)

    def _all_groups(self) -> list[_row_groups.RowGroup]:
        if self._groups is None:
            try:
                self._groups = _row_groups.list_row_groups(self.files, self._footers)
            except _READ_ERRORS as exc:
                raise FeaturesError(f"{self.source} cannot be read: {exc}") from exc
        return self._groups

    def _kept_in(self, group: _row_groups.RowGroup) -> int:
        if self._keep is None:
            return group.rows
        return int(np.count_nonzero(self._keep[group.first_row : group.first_row + group.rows]))

    def _pieces(
        self,
        groups: list[_row_groups.RowGroup],
        check: bool,
        rows: int,
        shift: np.ndarray | None = None,
    ) -> Iterator[tuple[np.ndarray, np.ndarray | None]]:
        """``(values, sorted positions or None)`` of the kept rows of ``groups``, in storage
        order; None: the rows follow the previous piece's (no reordering, nothing left out).
        Decoding runs ahead in a thread (:func:`~sieve.io.read_ahead.read_ahead`), so
        reading overlaps with the caller's work on the previous block."""
        wanted = [g for g in groups if self._kept_in(g)]
        for r, values in read_ahead(self._batches(wanted, check, rows, shift), _AHEAD):
            if self._dest is None:
                yield values, None
                continue
            dest = self._dest[r : r + values.shape[0]]
            sel = dest >= 0
            if sel.all():
                yield values, dest
            elif sel.any():
                yield values[sel], dest[sel]

    def _batches(
        self,
        groups: list[_row_groups.RowGroup],
        check: bool,
        rows: int,
        shift: np.ndarray | None,
    ) -> Iterator[tuple[int, np.ndarray]]:
        """``(first stored row, float32 values)`` per decoded batch of ``groups``, in
        order, a row group at a time (so that an error names where it happened); each
        file is opened once, its footer parsed once. Groups in the layout SIEVE writes are
        copied from their data pages (:mod:`sieve.features._plain_pages`), the kernel
        asked to read the next group meanwhile; any other group is decoded by pyarrow."""
        batch = max(1, _READ_BYTES // (4 * self._dim))
        # Blocks alive at once: the caller's, those queued by read_ahead and the one being
        # made (the next is begun only once the caller has taken a queued one, and so let
        # go of its last). Pages are copied into these buffers in turn.
        ring = _plain_pages.BlockRing(_AHEAD + 2)
        for path, run in itertools.groupby(groups, key=lambda g: g.path):
            in_file = list(run)
            footer = in_file[0].metadata
            with self._naming_failures(in_file[0]):
                pf = pq.ParquetFile(path, metadata=footer, page_checksum_verification=True)
                leaf = _plain_pages.plain_feature_leaf(footer)
                pages = (
                    None
                    if leaf is None
                    else _plain_pages.PlainPageReader(path, footer, leaf, self._dim, ring=ring)
                )
            with pf, pages if pages is not None else contextlib.nullcontext():
                asked = 0  # groups of this file whose reading the kernel was asked for
                for k, group in enumerate(in_file):
                    r = group.first_row
                    direct = None
                    if pages is not None:
                        asked = pages.prefetch_ahead([g.index for g in in_file], k, asked)
                        try:
                            direct = pages.batches(group.index, rows, verify=check, shift=shift)
                        except _plain_pages.DamagedPage as exc:
                            raise FeaturesError(
                                f"{self.source}: {group.path.name} is damaged near episode"
                                f" {self._episode_at(group.first_row)} ({exc}); re-create the"
                                " file (sieve embed --force) or leave that episode out"
                                " (--exclude-episodes)"
                            ) from exc
                    if direct is not None:
                        for values in direct:
                            if check:
                                self._check_finite(values, r)
                            yield r, values
                            r += values.shape[0]
                        self._check_count(group, r)
                        continue
                    self._hint_slow_layout(path, footer)
                    with self._naming_failures(group):
                        for rb in pf.iter_batches(
                            batch_size=batch, row_groups=[group.index], columns=["feature"]
                        ):
                            col = rb.column(0)
                            values = (
                                _vectors(col, self._dim) if not check else self._checked(col, r)
                            )
                            if shift is not None:
                                values = np.subtract(values, shift)
                            yield r, values
                            r += values.shape[0]
                    self._check_count(group, r)

    def _check_count(self, group: _row_groups.RowGroup, end: int) -> None:
        """Raise unless reading ``group`` gave as many rows as its footer lists."""
        if end - group.first_row != group.rows:
            raise FeaturesError(
                f"{self.source}: {group.path.name} is damaged near episode"
                f" {self._episode_at(group.first_row)}: a row group gave"
                f" {end - group.first_row} vectors where its footer lists {group.rows};"
                " re-create the file (sieve embed --force)"
            )

    def _hint_slow_layout(self, path: Path, footer: pq.FileMetaData) -> None:
        """Say once per file, for a large one, that its vectors take the slow path."""
        if path in self._hinted:
            return
        self._hinted.add(path)
        size = sum(footer.row_group(i).total_byte_size for i in range(footer.num_row_groups))
        if size >= _SLOW_LAYOUT_HINT_BYTES:
            logger.info(
                "%s: its feature column is not stored as plain floats (a dictionary, a"
                " codec or another page layout), so pyarrow decodes it, several times"
                " slower per pass; rewrite it once with"
                " sieve.features.stream.write_features_parquet to read it straight from"
                " the file",
                path,
            )

    @contextlib.contextmanager
    def _naming_failures(self, group: _row_groups.RowGroup) -> Iterator[None]:
        """Turn a read error inside ``group`` into one that names its file and episode."""
        try:
            yield
        except _READ_ERRORS as exc:
            raise FeaturesError(
                f"{self.source}: {group.path.name} cannot be read near episode"
                f" {self._episode_at(group.first_row)} ({str(exc).strip()}); re-create the file"
                " (sieve embed --force) or leave that episode out (--exclude-episodes)"
            ) from exc

    def _episode_at(self, raw_row: int) -> str:
        if 0 <= raw_row < self._raw_ep.size:
            return str(int(self._raw_ep[raw_row]))
        return "?"

    def _where(self, raw_row: int) -> str:
        return f"episode {int(self._raw_ep[raw_row])} segment {int(self._raw_seg[raw_row])}"

    def _checked(self, col: pa.Array, r: int) -> np.ndarray:
        d = self._dim
        if col.null_count:
            row = int(np.argmax(np.asarray(col.is_null().to_numpy(zero_copy_only=False))))
            raise FeaturesError(
                f"{self.source}: {self._where(r + row)} has no feature (null); every segment"
                " needs a vector"
            )
        lengths = np.asarray(pc.list_value_length(col).to_numpy(zero_copy_only=False))
        if np.any(lengths != d):
            row = int(np.argmax(lengths != d))
            raise FeaturesError(
                f"{self.source}: ragged features: {self._where(r + row)} has"
                f" {int(lengths[row])} values where the others have {d}; all vectors must"
                " have the same length"
            )
        flat = col.flatten()
        if flat.null_count:
            at = int(np.argmax(np.asarray(flat.is_null().to_numpy(zero_copy_only=False))))
            raise FeaturesError(
                f"{self.source}: {self._where(r + at // d)} has a null value inside its"
                " feature vector"
            )
        values = _vectors(col, d)
        self._check_finite(values, r)
        return values

    def _check_finite(self, values: np.ndarray, r: int) -> None:
        finite = np.isfinite(values).all(axis=1)
        if not finite.all():
            row = int(np.argmin(finite))
            raise FeaturesError(
                f"{self.source}: features of {self._where(r + row)} contain NaN or inf;"
                " recompute or drop these segments"
            )


class _RowGroupSample:
    """Whole row groups of a :class:`StreamedFeatures`, as the rows a PCA is fitted on
    (:meth:`StreamedFeatures.row_group_sample`). Only these groups are read, so the fit
    does not check the other rows: the projection, which reads every row, does."""

    reads_every_row = False

    def __init__(
        self, features: StreamedFeatures, groups: list[_row_groups.RowGroup], rows: int
    ) -> None:
        self.features = features
        self.groups = groups
        self._rows = rows

    @property
    def num_segments(self) -> int:
        return self._rows

    @property
    def dim(self) -> int:
        return self.features.dim

    def blocks(
        self, rows: int, *, check: bool = False
    ) -> Iterator[tuple[slice | np.ndarray, np.ndarray]]:
        """The sampled rows in storage order, ``rows`` at a time; positions count the
        sample's rows (a fit does not use them)."""
        done = 0
        pieces = self.features._pieces(self.groups, check, rows)
        for _, block in _reblocked(((v, None) for v, _ in pieces), rows, self.dim):
            yield slice(done, done + block.shape[0]), block
            done += block.shape[0]


def _reblocked(
    pieces: Iterable[tuple[np.ndarray, np.ndarray | None]], rows: int, dim: int
) -> Iterator[tuple[np.ndarray | None, np.ndarray]]:
    """``pieces`` of any sizes (values, their positions or None) regrouped into blocks of
    exactly ``rows`` rows (the last may be shorter), in one reused buffer, or the piece
    itself when it is a whole block: ``(positions, block)``, positions None when no piece
    had any."""
    if rows < 1:
        raise ValueError(f"rows must be >= 1, got {rows}")
    buf = np.empty((rows, dim), dtype=np.float32)
    pos = np.empty(rows, dtype=np.int64)
    fill = 0
    positioned = False
    for values, dest in pieces:
        positioned = positioned or dest is not None
        if fill == 0 and values.shape[0] == rows and (dest is not None or not positioned):
            yield dest, values  # a whole block already: no copy
            continue
        a = 0
        while a < values.shape[0]:
            b = min(values.shape[0], a + rows - fill)
            buf[fill : fill + b - a] = values[a:b]
            if dest is not None:
                pos[fill : fill + b - a] = dest[a:b]
            fill += b - a
            a = b
            if fill == rows:
                yield (pos if positioned else None), buf
                fill = 0
    if fill:
        yield (pos[:fill] if positioned else None), buf[:fill]


def _vectors(col: pa.Array, d: int) -> np.ndarray:
    """A list column of equal-length rows as float32 ``(rows, d)`` (no copy when float32)."""
    flat = col.flatten()
    arr = np.asarray(flat.to_numpy(zero_copy_only=False))
    if arr.dtype != np.float32:
        arr = arr.astype(np.float32)
    if arr.size != len(col) * d:
        raise FeaturesError(
            f"a feature batch holds {arr.size} values for {len(col)} rows of {d}; the file's"
            " vectors are ragged (open it with check on to find the row)"
        )
    return arr.reshape(len(col), d)


def _read_index(path: Path) -> tuple[np.ndarray, np.ndarray, int | None, pq.FileMetaData]:
    """The index columns of one parquet file, its vector length (None: no rows) and its
    parsed footer."""
    source = f"features parquet {path}"
    try:
        # pre_buffer: the small index chunks of every row group are read at once,
        # concurrently, not one after another over the whole file
        pf = pq.ParquetFile(path, page_checksum_verification=True, pre_buffer=True)
    except _READ_ERRORS as exc:
        raise FeaturesError(f"cannot read features parquet {path}: {exc}") from exc
    names = pf.schema_arrow.names
    missing = [c for c in FEATURE_COLUMNS if c not in names]
    if missing:
        raise FeaturesError(
            f"{source} lacks the column(s) {missing}; it has {names}. Expected one row per"
            " segment with episode_index (int), segment_index (int) and feature (list of float)"
        )
    ftype = pf.schema_arrow.field("feature").type
    if not (
        pa.types.is_list(ftype)
        or pa.types.is_large_list(ftype)
        or pa.types.is_fixed_size_list(ftype)
    ):
        raise FeaturesError(
            f"{source}: column 'feature' must be a list of floats, got type {ftype}"
        )
    if not (pa.types.is_floating(ftype.value_type) or pa.types.is_integer(ftype.value_type)):
        raise FeaturesError(
            f"{source}: column 'feature' must hold floats, got list<{ftype.value_type}>"
        )
    try:
        table = pf.read(columns=["episode_index", "segment_index"])
    except _READ_ERRORS as exc:
        raise FeaturesError(f"cannot read features parquet {path}: {exc}") from exc
    out = []
    for name in ("episode_index", "segment_index"):
        col = table.column(name)
        if col.null_count:
            raise FeaturesError(f"{source}: column {name} has {col.null_count} null value(s)")
        out.append(_as_index(np.asarray(col.to_numpy()), name))
    if table.num_rows == 0:
        return out[0], out[1], None, pf.metadata
    try:
        # from the first group that has rows only: a scan over every group read many
        # groups' vectors before the first batch (3.4-3.7 s cold at 1M x 3 x 3072)
        group = next(g for g in range(pf.num_row_groups) if pf.metadata.row_group(g).num_rows)
        first = next(pf.iter_batches(batch_size=1, columns=["feature"], row_groups=[group])).column(
            0
        )
    except _READ_ERRORS as exc:
        raise FeaturesError(f"cannot read features parquet {path}: {exc}") from exc
    if first.null_count:
        raise FeaturesError(
            f"{source}: episode {int(out[0][0])} segment {int(out[1][0])} has no feature"
            " (null); every segment needs a vector"
        )
    dim = int(pc.list_value_length(first)[0].as_py())
    if dim == 0:
        raise FeaturesError(f"{source}: the feature vectors have length 0")
    return out[0], out[1], dim, pf.metadata


def write_features_parquet(
    features: SegmentFeatures | StreamedFeatures,
    path: str | os.PathLike[str],
    *,
    provenance: dict[str, object] | None = None,
) -> Path:
    """Write a features parquet block by block, atomically (temp file, then rename).

    Memory stays one block whatever the pool; every row group has its own list offsets,
    so no column ever needs more than 32-bit offsets. Rows keep the order the features
    are stored in (sorted for a store filled in episode order). ``provenance`` goes into
    the schema metadata, as :meth:`SegmentFeatures.to_parquet` does.
    """
    import json

    from sieve.io.atomic import atomic_path
    from sieve.stages.reduction import block_rows

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    schema = pa.schema(
        [
            ("episode_index", pa.int64()),
            ("segment_index", pa.int64()),
            ("feature", pa.list_(pa.float32())),
        ]
    )
    if provenance:
        schema = schema.with_metadata(
            {FEATURES_METADATA_KEY: json.dumps(provenance, sort_keys=True, default=str)}
        )
    d = features.dim
    rows = max(1, min(block_rows(d), (1 << 30) // (4 * d)))
    with (
        atomic_path(p) as tmp,
        pq.ParquetWriter(tmp, schema, **FEATURES_WRITE_OPTIONS) as writer,
    ):
        for pos, block in features.blocks(rows, check=True):
            m = block.shape[0]
            offsets = pa.array(np.arange(0, m * d + 1, d, dtype=np.int32), type=pa.int32())
            flat = pa.array(np.ascontiguousarray(block).reshape(-1), type=pa.float32())
            table = pa.table(
                {
                    "episode_index": pa.array(features.episode_index[pos], type=pa.int64()),
                    "segment_index": pa.array(features.segment_index[pos], type=pa.int64()),
                    "feature": pa.ListArray.from_arrays(offsets, flat),
                },
                schema=schema,
            )
            writer.write_table(table)
    return p

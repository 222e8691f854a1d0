"""Segment features: one fixed-length float vector per (episode, segment), validated.

This is the hand-off between encoding and selection. An encoder run produces it
(``sieve.encoders.embed.embed_segments``); users who computed embeddings elsewhere bring
it as a parquet file (``sieve select --features SEGMENTS.parquet``) with one row per
segment and the columns

- ``episode_index`` (integer),
- ``segment_index`` (integer, the segment's position in its episode: 0, 1, ..., L-1),
- ``feature`` (list of float, the same length on every row).

Rows may come in any order; they are sorted by (episode, segment). Construction rejects,
with a :class:`~sieve.errors.FeaturesError` naming the episode and segment, an empty
table, NaN/inf values, rows of different lengths, duplicated (episode, segment) pairs and
segment indices that are not 0..L-1 within an episode.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from sieve.errors import FeaturesError

__all__ = ["FEATURES_METADATA_KEY", "FEATURE_COLUMNS", "SegmentFeatures", "check_segment_index"]

#: Key of the JSON provenance (dataset fingerprint, encoder) in a features parquet's
#: schema metadata, written by ``sieve embed`` (also importable from ``sieve.io.input_checks``).
FEATURES_METADATA_KEY = b"sieve.provenance"

FEATURE_COLUMNS = ("episode_index", "segment_index", "feature")
#: How SIEVE writes a features file. The index columns are small and compress well; the
#: vectors are written as plain floats: float features barely compress (snappy saves
#: nothing, zstd about 8% at 3072 dims), and every selection reads them at least once.
#: Plain, uncompressed, dictionary-free pages let a pass copy the values straight from the
#: file (:mod:`sieve.features._plain_pages`): 0.2 s for 60K rows x 3072 where pyarrow's
#: decoding takes 1.1 s (snappy, the codec used before) and zstd's 2.1 s, on the 2-core VM.
FEATURES_WRITE_OPTIONS: dict[str, Any] = {
    "compression": {"episode_index": "snappy", "segment_index": "snappy", "feature": "none"},
    "use_dictionary": ["episode_index", "segment_index"],
    "write_statistics": ["episode_index", "segment_index"],
    "data_page_version": "1.0",
    # a CRC-32 per page, checked whenever the vectors are checked (3.4 GB/s here: about
    # 11 s of one core for 37 GB), so that a damaged file is an error, not other numbers
    "write_page_checksum": True,
}


def _as_index(values: object, name: str) -> np.ndarray:
    arr = np.asarray(values)
    if arr.ndim != 1:
        raise FeaturesError(f"{name} must be one-dimensional, got shape {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        if not np.issubdtype(arr.dtype, np.floating) or not np.all(np.isfinite(arr)):
            raise FeaturesError(f"{name} must hold integers, got dtype {arr.dtype}")
        if np.any(arr != np.round(arr)):
            bad = arr[arr != np.round(arr)][0]
            raise FeaturesError(f"{name} must hold integers, found {bad!r}")
    out = arr.astype(np.int64, copy=False)
    if out.size and out.min() < 0:
        raise FeaturesError(f"{name} must be >= 0, found {int(out.min())}")
    return out


def check_segment_index(ep: np.ndarray, seg: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
    """Validate per-row (episode, segment) indices: ``(order, starts)``.

    ``order`` sorts the rows by (episode, segment), or is ``None`` when they already are;
    ``starts`` are the first sorted row of every episode. Raises a
    :class:`~sieve.errors.FeaturesError` naming the episode for a duplicated pair or
    segment indices that are not 0..L-1.
    """
    n = int(ep.size)
    order: np.ndarray | None = None
    key_sorted = bool(np.all((ep[1:] > ep[:-1]) | ((ep[1:] == ep[:-1]) & (seg[1:] > seg[:-1]))))
    if not key_sorted:
        order = np.lexsort((seg, ep))
        ep, seg = ep[order], seg[order]
    dup = (ep[1:] == ep[:-1]) & (seg[1:] == seg[:-1])
    if dup.any():
        row = int(np.argmax(dup)) + 1
        raise FeaturesError(
            f"episode {int(ep[row])} segment {int(seg[row])} appears more than once; "
            "each (episode_index, segment_index) pair must be unique"
        )
    starts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]])
    position = np.arange(n, dtype=np.int64) - np.repeat(starts, np.diff(np.r_[starts, n]))
    wrong = seg != position
    if wrong.any():
        row = int(np.argmax(wrong))
        episode = int(ep[row])
        have = seg[ep == episode]
        present = set(have.tolist())
        # the first gaps lie within len(have) + 10 of 0, however large the indices are
        upto = min(int(have.max()), have.size + 10)
        missing = [k for k in range(upto + 1) if k not in present]
        raise FeaturesError(
            f"episode {episode} has segment indices {have.tolist()[:10]}"
            f"{'...' if have.size > 10 else ''}; they must be 0..L-1 without gaps"
            f" (missing: {missing[:10]})"
        )
    return order, starts


def check_covers_episodes(have: np.ndarray, expected: np.ndarray | list[int]) -> None:
    """Raise unless the sorted episodes ``have`` are exactly the ``expected`` ones."""
    given = np.asarray(expected, dtype=np.int64)
    if np.array_equal(given, have):  # the common case, without sorting a million twice
        return
    want = np.unique(given)
    missing = np.setdiff1d(want, have)
    extra = np.setdiff1d(have, want)
    if missing.size:
        raise FeaturesError(
            f"no features for episode(s) {missing[:10].tolist()}"
            f"{'...' if missing.size > 10 else ''} ({missing.size} of {want.size}); "
            "re-run the encoder on the whole dataset"
        )
    if extra.size:
        raise FeaturesError(
            f"features for episode(s) {extra[:10].tolist()} that are not in the dataset"
        )


#: The most values a list<float> column can hold (int32 offsets); beyond it, large_list.
_INT32_OFFSETS_MAX = 2**31 - 1


class SegmentIndexViews:
    """Per-episode views shared by in-memory and streamed features; subclasses set
    ``episode_index`` (sorted), ``_starts`` (first row of every episode) and
    ``num_segments``."""

    episode_index: np.ndarray
    _starts: np.ndarray

    @property
    def num_segments(self) -> int:
        raise NotImplementedError

    @property
    def episodes(self) -> np.ndarray:
        """Sorted unique episode indices."""
        out: np.ndarray = self.episode_index[self._starts]
        return out

    @property
    def num_episodes(self) -> int:
        return int(self._starts.size)

    @property
    def offsets(self) -> np.ndarray:
        """``(num_episodes + 1,)`` row offsets: episode k owns rows offsets[k]:offsets[k+1]."""
        out: np.ndarray = np.r_[self._starts, self.num_segments].astype(np.int64)
        return out

    @property
    def lengths(self) -> np.ndarray:
        """Number of segments per episode, aligned with :attr:`episodes`."""
        return np.diff(self.offsets)

    def check_episodes(self, expected: np.ndarray | list[int]) -> None:
        """Raise unless the features cover exactly the ``expected`` episodes."""
        check_covers_episodes(self.episodes, expected)


@dataclass(eq=False)
class SegmentFeatures(SegmentIndexViews):
    """Validated segment features, sorted by (episode_index, segment_index).

    ``values`` is float32 of shape ``(n_segments, dim)``; row r belongs to segment
    ``segment_index[r]`` of episode ``episode_index[r]``.
    """

    episode_index: np.ndarray
    segment_index: np.ndarray
    values: np.ndarray

    def __post_init__(self) -> None:
        ep = _as_index(self.episode_index, "episode_index")
        seg = _as_index(self.segment_index, "segment_index")
        values = self.values
        if isinstance(values, (list, tuple)):
            lengths = {np.asarray(v).shape for v in values}
            if len(lengths) > 1:
                first = np.asarray(values[0]).shape
                row = next(i for i, v in enumerate(values) if np.asarray(v).shape != first)
                raise FeaturesError(
                    f"ragged features: row {row} has shape {np.asarray(values[row]).shape}, "
                    f"row 0 has {first}; every segment needs a vector of the same length"
                )
        values = np.asarray(values)
        if values.ndim != 2:
            raise FeaturesError(
                f"values must be a 2-D array (n_segments, dim), got shape {values.shape}"
            )
        n = values.shape[0]
        if n == 0:
            raise FeaturesError("the features table is empty: it has no segments")
        if values.shape[1] == 0:
            raise FeaturesError("the feature vectors have length 0")
        if ep.size != n or seg.size != n:
            raise FeaturesError(
                f"episode_index ({ep.size}), segment_index ({seg.size}) and values ({n}) "
                "must have one entry per segment"
            )
        if not np.issubdtype(values.dtype, np.number) or np.issubdtype(
            values.dtype, np.complexfloating
        ):
            raise FeaturesError(f"values must be real numbers, got dtype {values.dtype}")
        values = values.astype(np.float32, copy=False)

        order, starts = check_segment_index(ep, seg)
        if order is not None:  # sort by (episode, segment) unless already sorted (no copy)
            ep, seg, values = ep[order], seg[order], values[order]

        finite = np.empty(n, dtype=bool)
        step = max(1, (1 << 24) // values.shape[1])  # bounded temporary memory
        for a in range(0, n, step):
            finite[a : a + step] = np.isfinite(values[a : a + step]).all(axis=1)
        if not finite.all():
            row = int(np.argmin(finite))
            count = int((~finite).sum())
            raise FeaturesError(
                f"features of episode {int(ep[row])} segment {int(seg[row])} contain NaN or "
                f"inf ({count} segment(s) affected); recompute or drop these segments"
            )
        self.episode_index = ep
        self.segment_index = seg
        self.values = values
        self._starts = starts

    # ---- construction -------------------------------------------------------------------

    @classmethod
    def from_arrays(
        cls, values: object, episode_index: object, segment_index: object
    ) -> SegmentFeatures:
        """Build from a ``(n, d)`` array (or a list of equal-length vectors) and indices."""
        return cls(
            episode_index=np.asarray(episode_index),
            segment_index=np.asarray(segment_index),
            values=values,  # type: ignore[arg-type]
        )

    @classmethod
    def from_table(cls, table: pa.Table, *, source: str = "the features table") -> SegmentFeatures:
        """Build from a table with columns ``episode_index``, ``segment_index``, ``feature``."""
        missing = [c for c in FEATURE_COLUMNS if c not in table.column_names]
        if missing:
            raise FeaturesError(
                f"{source} lacks the column(s) {missing}; it has {table.column_names}. "
                "Expected one row per segment with episode_index (int), segment_index (int) "
                "and feature (list of float)"
            )
        if table.num_rows == 0:
            raise FeaturesError(f"{source} is empty: it has no segments")
        ep = table.column("episode_index")
        seg = table.column("segment_index")
        for name, col in (("episode_index", ep), ("segment_index", seg)):
            if col.null_count:
                raise FeaturesError(f"{source}: column {name} has {col.null_count} null value(s)")
        ep_np = np.asarray(ep.to_numpy())
        seg_np = np.asarray(seg.to_numpy())
        column = table.column("feature")
        ftype = column.type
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
        # Chunk by chunk, into one preallocated array: no chunk is ever combined, so a
        # column past 2^31 values (int32 list offsets) reads as well as a small one.
        values: np.ndarray | None = None
        dim = 0
        row0 = 0
        for feat in column.chunks:
            if len(feat) == 0:
                continue
            if feat.null_count:
                at = row0 + int(
                    np.argmax(np.asarray(feat.is_null().to_numpy(zero_copy_only=False)))
                )
                raise FeaturesError(
                    f"{source}: episode {int(ep_np[at])} segment {int(seg_np[at])} has no"
                    " feature (null); every segment needs a vector"
                )
            lengths = np.asarray(pc.list_value_length(feat).to_numpy(zero_copy_only=False))
            if values is None:
                dim = int(lengths[0])
                values = np.empty((table.num_rows, dim), dtype=np.float32)
            if np.any(lengths != dim):
                at = row0 + int(np.argmax(lengths != dim))
                raise FeaturesError(
                    f"{source}: ragged features: episode {int(ep_np[at])} segment "
                    f"{int(seg_np[at])} has {int(lengths[at - row0])} values, episode"
                    f" {int(ep_np[0])} segment {int(seg_np[0])} has {dim}; all vectors must"
                    " have the same length"
                )
            flat = feat.flatten()
            if flat.null_count:
                null_pos = int(np.argmax(np.asarray(flat.is_null().to_numpy(zero_copy_only=False))))
                at = row0 + null_pos // max(dim, 1)
                raise FeaturesError(
                    f"{source}: episode {int(ep_np[at])} segment {int(seg_np[at])} has a null "
                    "value inside its feature vector"
                )
            m = len(feat)
            if dim:
                values[row0 : row0 + m] = np.asarray(flat.to_numpy(zero_copy_only=False)).reshape(
                    m, dim
                )
            row0 += m
        if values is None:
            values = np.empty((table.num_rows, 0), dtype=np.float32)
        return cls(episode_index=ep_np, segment_index=seg_np, values=values)

    @classmethod
    def from_parquet(cls, path: str | os.PathLike[str]) -> SegmentFeatures:
        """Read a features parquet (see the module docstring for the columns)."""
        p = Path(path)
        if not p.exists():
            raise FeaturesError(f"features file {p} does not exist")
        try:
            table = pq.read_table(p, columns=list(FEATURE_COLUMNS), page_checksum_verification=True)
        except (pa.ArrowInvalid, KeyError) as exc:
            try:
                names = pq.read_schema(p).names
            except Exception:  # a corrupt file: report the original error
                raise FeaturesError(f"cannot read features parquet {p}: {exc}") from exc
            missing = [c for c in FEATURE_COLUMNS if c not in names]
            raise FeaturesError(
                f"features parquet {p} lacks the column(s) {missing}; it has {names}"
            ) from exc
        except (pa.ArrowException, OSError, UnicodeDecodeError) as exc:  # a damaged file
            raise FeaturesError(f"cannot read features parquet {p}: {exc}") from exc
        return cls.from_table(table, source=f"features parquet {p}")

    # ---- output ---------------------------------------------------------------------------

    def to_table(self) -> pa.Table:
        """The table form; ``feature`` is list<float> or, past 2^31 values (e.g. 233K
        episodes x 3 segments x 3072 dims), large_list<float> with 64-bit offsets."""
        n, d = self.values.shape
        flat = pa.array(np.ascontiguousarray(self.values).reshape(-1), type=pa.float32())
        if n * d > _INT32_OFFSETS_MAX:
            offsets64 = pa.array(np.arange(0, n * d + 1, d, dtype=np.int64), type=pa.int64())
            feature: pa.Array = pa.LargeListArray.from_arrays(offsets64, flat)
        else:
            offsets = pa.array(np.arange(0, n * d + 1, d, dtype=np.int32), type=pa.int32())
            feature = pa.ListArray.from_arrays(offsets, flat)
        return pa.table(
            {
                "episode_index": pa.array(self.episode_index, type=pa.int64()),
                "segment_index": pa.array(self.segment_index, type=pa.int64()),
                "feature": feature,
            }
        )

    def to_parquet(
        self, path: str | os.PathLike[str], *, provenance: dict[str, Any] | None = None
    ) -> Path:
        """Write the features parquet atomically (temp file, then rename).

        ``provenance`` (JSON-able: the dataset fingerprint, the encoder) is stored in the
        schema metadata, so ``sieve select --features F DATASET`` can check F against
        DATASET.
        """
        from sieve.io.atomic import atomic_path

        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        table = self.to_table()
        if provenance:
            table = table.replace_schema_metadata(
                {FEATURES_METADATA_KEY: json.dumps(provenance, sort_keys=True, default=str)}
            )
        with atomic_path(p) as tmp:
            pq.write_table(table, tmp, **FEATURES_WRITE_OPTIONS)
        return p

    # ---- views ----------------------------------------------------------------------------

    def blocks(
        self, rows: int, *, check: bool = False
    ) -> Iterator[tuple[slice | np.ndarray, np.ndarray]]:
        """``(positions, block)`` over the rows in order, ``rows`` at a time (the last may be
        shorter): the interface :func:`sieve.stages.reduction.reduce_features` reads, shared with
        :class:`sieve.features.stream.StreamedFeatures`. ``check`` is accepted for that
        interface; values held here were validated on construction."""
        del check
        n = self.num_segments
        for a in range(0, n, rows):
            yield slice(a, min(a + rows, n)), self.values[a : a + rows]

    @property
    def num_segments(self) -> int:
        return int(self.values.shape[0])

    @property
    def dim(self) -> int:
        return int(self.values.shape[1])

    def episode_rows(self, episode: int) -> np.ndarray:
        """The feature rows of one episode, in segment order."""
        pos = int(np.searchsorted(self.episodes, episode))
        if pos >= self.num_episodes or int(self.episodes[pos]) != episode:
            raise FeaturesError(f"episode {episode} has no features")
        o = self.offsets
        return self.values[o[pos] : o[pos + 1]]

    def subset(self, episodes: np.ndarray | list[int]) -> SegmentFeatures:
        """The features of ``episodes`` only (those without features are ignored)."""
        keep = np.isin(self.episode_index, np.asarray(episodes, dtype=np.int64))
        return SegmentFeatures(
            episode_index=self.episode_index[keep],
            segment_index=self.segment_index[keep],
            values=self.values[keep],
        )

    def __repr__(self) -> str:
        return (
            f"SegmentFeatures({self.num_episodes} episodes, {self.num_segments} segments, "
            f"dim {self.dim})"
        )

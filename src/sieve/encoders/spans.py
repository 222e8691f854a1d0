"""Segment spans by episode, as a dict and as flat arrays.

:func:`spans_by_episode` turns a segments table into ``{episode: [(start, end), ...]}``.
Encoders and the embedding store read it a block of episodes at a time, so the mapping it
returns, a :class:`SpanMap`, also holds the same spans as flat int64 arrays (sorted
episodes, offsets into the segment rows, starts and ends): a block's spans are then a
slice of those arrays instead of a Python loop over its episodes. A ``SpanMap`` cannot be
changed after it is built (a changed entry would no longer match the arrays).
"""

from __future__ import annotations

import contextlib
import gc
import itertools
from collections.abc import Iterator, Mapping, Sequence
from typing import Any, NoReturn

import numpy as np
import pyarrow as pa

from sieve.encoders.base import SegmentSpan
from sieve.errors import ConfigError

__all__ = ["SEGMENT_COLUMNS", "SpanArrays", "SpanMap", "span_arrays", "spans_by_episode"]

SEGMENT_COLUMNS = ("episode_index", "segment_index", "start_frame", "end_frame")


class SpanArrays:
    """Spans as flat arrays: episode ``episodes[i]`` owns segment rows
    ``offsets[i]:offsets[i + 1]`` of ``starts`` and ``ends`` (episodes sorted)."""

    __slots__ = ("ends", "episodes", "offsets", "starts")

    def __init__(
        self, episodes: np.ndarray, offsets: np.ndarray, starts: np.ndarray, ends: np.ndarray
    ) -> None:
        self.episodes, self.offsets, self.starts, self.ends = episodes, offsets, starts, ends

    @property
    def counts(self) -> np.ndarray:
        return np.diff(self.offsets)

    def rows_of(self, episodes: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The segment rows of ``episodes`` (in that order) and each one's number of
        segments; None if one of them has no entry."""
        pos = np.searchsorted(self.episodes, episodes)
        if len(pos) and (
            int(pos.max()) >= len(self.episodes) or not np.array_equal(self.episodes[pos], episodes)
        ):
            return None
        lo, hi = self.offsets[pos], self.offsets[pos + 1]
        counts = hi - lo
        if len(pos) and np.array_equal(lo[1:], hi[:-1]):  # one run of rows
            return np.arange(int(lo[0]), int(hi[-1])), counts
        firsts = np.cumsum(counts) - counts
        rows = np.arange(int(counts.sum())) + np.repeat(lo - firsts, counts)
        return rows, counts


class SpanMap(dict[int, list[SegmentSpan]]):
    """``{episode: [(start, end), ...]}`` that also holds its spans as :class:`SpanArrays`
    (``.arrays``); read-only."""

    arrays: SpanArrays

    def _read_only(self, *args: Any, **kwargs: Any) -> NoReturn:
        raise TypeError("a SpanMap is read-only: copy it with dict(spans) to change it")

    __setitem__ = __delitem__ = _read_only
    pop = popitem = clear = update = setdefault = _read_only

    def __ior__(self, other: Any) -> NoReturn:  # type: ignore[misc]
        self._read_only()

    @classmethod
    def of(cls, arrays: SpanArrays) -> SpanMap:
        """The mapping of ``arrays``. Its millions of small tuples and lists are built with
        the cyclic garbage collector paused (none of them can form a cycle): at a million
        episodes 0.8 s instead of 1.7 s, most of which went to collections."""
        with _gc_paused():
            pairs = list(zip(arrays.starts.tolist(), arrays.ends.tolist(), strict=True))
            bounds = arrays.offsets.tolist()
            out = cls(
                zip(
                    arrays.episodes.tolist(),
                    (pairs[a:b] for a, b in itertools.pairwise(bounds)),
                    strict=True,
                )
            )
        out.arrays = arrays
        return out


@contextlib.contextmanager
def _gc_paused() -> Iterator[None]:
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def span_arrays(spans: Mapping[int, Sequence[SegmentSpan]]) -> SpanArrays:
    """``spans`` as :class:`SpanArrays` (those of a :class:`SpanMap` as they are)."""
    if isinstance(spans, SpanMap):
        return spans.arrays
    episodes = np.array(sorted(int(e) for e in spans), dtype=np.int64)
    counts = np.fromiter((len(spans[e]) for e in episodes.tolist()), np.int64, len(episodes))
    offsets = np.zeros(len(episodes) + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    flat = np.fromiter(
        (int(x) for e in episodes.tolist() for span in spans[e] for x in span),
        np.int64,
        2 * int(offsets[-1]),
    ).reshape(-1, 2)
    return SpanArrays(episodes, offsets, flat[:, 0].copy(), flat[:, 1].copy())


def spans_by_episode(segments: pa.Table) -> SpanMap:
    """Group a segments table into ``{episode: [(start, end), ...]}`` in segment order.

    Checks that the columns exist, that segment indices run 0..L-1 within each episode and
    that every span is non-empty.
    """
    missing = [c for c in SEGMENT_COLUMNS if c not in segments.column_names]
    if missing:
        raise ConfigError(
            f"segments table lacks column(s) {missing}; expected {list(SEGMENT_COLUMNS)}"
            " (see sieve.stages.segmentation.segment_dataset)"
        )
    cols = {c: np.asarray(segments.column(c).to_numpy(), dtype=np.int64) for c in SEGMENT_COLUMNS}
    order = np.lexsort((cols["segment_index"], cols["episode_index"]))
    ep, seg, start, end = (cols[c][order] for c in SEGMENT_COLUMNS)
    first = np.ones(len(ep), bool)
    first[1:] = ep[1:] != ep[:-1]
    heads = np.flatnonzero(first)
    offsets = np.append(heads, len(ep)).astype(np.int64)
    expected = np.arange(len(ep)) - np.repeat(heads, np.diff(offsets))
    wrong_index = seg != expected
    empty = ~((start >= 0) & (start < end))
    bad = np.flatnonzero(wrong_index | empty)
    if len(bad):  # the first bad row in (episode, segment) order, as a loop would find it
        i = int(bad[0])
        if wrong_index[i]:
            raise ConfigError(
                f"episode {ep[i]}: segment indices must run 0..L-1 without gaps or repeats,"
                f" found segment_index {seg[i]} where {expected[i]} was expected"
            )
        raise ConfigError(
            f"episode {ep[i]} segment {seg[i]}: empty or negative span [{start[i]}, {end[i]});"
            " end_frame is exclusive and must exceed start_frame"
        )
    return SpanMap.of(SpanArrays(ep[heads], offsets, start, end))

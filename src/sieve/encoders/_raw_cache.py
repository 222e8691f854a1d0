"""The proprio encoder's raw features kept from ``fit`` for the encoding pass.

Fitting computes every segment's raw features to get the dataset's mean and scale;
encoding needs the same raw features again. Keeping them saves a second read and a second
computation, but at a million episodes they are most of the memory the selection holds,
so they are kept the way they were computed: one matrix per block of episodes, with the
block's episode numbers, row offsets and frame spans as int64 arrays, not one
small array per episode with its own header, tuple of spans and dict entry (some 450 bytes
an episode beside its 1.8 KB of values, by count). Each block is freed as soon as its last
episode is taken, so the cache shrinks while the encoded features grow. A block's columns
that float32 holds exactly (the segment's start, middle and end values of float32 state
and action data: 45 of the 77 columns of the default encoder) are kept as float32, the
others as float64, and put back together as the float64 values they were.

An episode can be taken once; a second request, or a request with other spans than the
ones the rows were computed for, is a miss and the encoder computes it again. A pickled
cache (an encoder sent to worker processes) arrives empty.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from sieve.encoders.base import SegmentSpan

__all__ = ["CachedBlock", "RawFeatureCache"]


@dataclass
class CachedBlock:
    """One block's raw features and what they were computed for."""

    episodes: np.ndarray  # (n,) int64
    offsets: np.ndarray  # (n + 1,) int64: episode i owns rows offsets[i]:offsets[i + 1]
    spans: np.ndarray  # (rows, 2) int64: the (start, end) each row was computed for
    narrow: np.ndarray  # (rows, n32) float32: the columns float32 holds exactly
    wide: np.ndarray  # (rows, dim - n32) float64: the others
    exact32: np.ndarray  # (dim,) bool: which columns are in ``narrow``
    left: int  # episodes not taken yet

    @classmethod
    def of(
        cls,
        episodes: np.ndarray,
        offsets: np.ndarray,
        spans: np.ndarray,
        raw: np.ndarray,
        *,
        guess: np.ndarray | None = None,
    ) -> CachedBlock:
        """A block holding ``raw`` (float64): a column whose every value float32 holds
        exactly (a state or action value copied from float32 data, as the start, middle
        and end values of a segment are) is kept as float32, the rest as float64.

        ``guess``: the columns found exact in the block before. Only they are checked
        (those columns converted and compared, not every column twice); when one of them
        is not exact here, every column is checked as without a guess. A column left out
        of the guess stays float64 (the same values, a few more bytes)."""
        if guess is not None and guess.shape == (raw.shape[1],) and guess.any():
            picked = raw[:, guess]
            narrow = picked.astype(np.float32)
            if np.array_equal(narrow, picked):
                wide = np.ascontiguousarray(raw[:, ~guess])
                return cls(episodes, offsets, spans, narrow, wide, guess, len(episodes))
        raw32 = raw.astype(np.float32)
        exact32 = (raw32.astype(np.float64) == raw).all(axis=0)
        narrow = np.ascontiguousarray(raw32[:, exact32])
        wide = np.ascontiguousarray(raw[:, ~exact32])
        return cls(episodes, offsets, spans, narrow, wide, exact32, len(episodes))

    @property
    def nbytes(self) -> int:
        return int(self.narrow.nbytes + self.wide.nbytes)

    def raw(self, lo: int = 0, hi: int | None = None) -> np.ndarray:
        """Rows ``lo:hi`` as the float64 raw features they were (the same values)."""
        hi = self.narrow.shape[0] if hi is None else hi
        out = np.empty((hi - lo, self.exact32.size), np.float64)
        out[:, self.exact32] = self.narrow[lo:hi]
        out[:, ~self.exact32] = self.wide[lo:hi]
        return out


class RawFeatureCache:
    """Raw features by block, up to ``max_bytes`` of them (see the module docstring)."""

    def __init__(self, max_bytes: int = 0) -> None:
        self.max_bytes = int(max_bytes)
        self.clear()

    def clear(self) -> None:
        """Forget everything (the encoder then reads and computes every episode)."""
        self._blocks: list[CachedBlock | None] = []
        self.nbytes = 0
        self._sealed = False
        self._episodes = np.zeros(0, np.int64)  # sorted
        self._block_of = np.zeros(0, np.int64)
        self._position = np.zeros(0, np.int64)  # the episode's position within its block
        self._taken = np.zeros(0, bool)
        self._overflowed = False

    def __reduce__(self) -> tuple[type[RawFeatureCache], tuple[int]]:
        # An encoder sent to other processes (the Ray engine's workers) goes without its
        # cache: gigabytes to copy, and what a copy takes would not be freed here.
        return (RawFeatureCache, (self.max_bytes,))

    def __len__(self) -> int:
        """Episodes held and not taken."""
        return sum(b.left for b in self._blocks if b is not None)

    def add(
        self,
        episodes: np.ndarray,
        spans: Sequence[tuple[SegmentSpan, ...]] | np.ndarray,
        counts: np.ndarray,
        raw: np.ndarray,
    ) -> bool:
        """Keep one block's raw features (rows in episode order), computed for ``spans``:
        each episode's spans, or all of them as one ``(rows, 2)`` int64 array. False when
        they do not fit in what is left of ``max_bytes``: the cache then lets go of every
        block and keeps none of those that follow."""
        if self._sealed:
            raise RuntimeError("RawFeatureCache.add after the cache was sealed")
        if self._overflowed or len(episodes) == 0:
            return False
        rows = int(np.sum(counts))
        if isinstance(spans, np.ndarray):
            flat = np.asarray(spans, np.int64).reshape(rows, 2)
        else:
            flat = np.fromiter(
                (int(x) for ep_spans in spans for span in ep_spans for x in span),
                np.int64,
                2 * rows,
            ).reshape(rows, 2)
        offsets = np.zeros(len(counts) + 1, np.int64)
        np.cumsum(counts, out=offsets[1:])
        guess = self._blocks[-1].exact32 if self._blocks and self._blocks[-1] else None
        block = CachedBlock.of(
            np.asarray(episodes, np.int64).copy(), offsets, flat, raw, guess=guess
        )
        if self.nbytes + block.nbytes > self.max_bytes:
            # The encoding pass reads everything again unless it is all held, so a
            # part would only take memory: give it all back.
            self.clear()
            self._overflowed = True
            return False
        self._blocks.append(block)
        self.nbytes += block.nbytes
        return True

    def seal(self) -> None:
        """Build the episode index (after the last ``add``)."""
        live = [(i, b) for i, b in enumerate(self._blocks) if b is not None]
        if live:
            eps = np.concatenate([b.episodes for _, b in live])
            block_of = np.concatenate([np.full(len(b.episodes), i, np.int64) for i, b in live])
            position = np.concatenate([np.arange(len(b.episodes), dtype=np.int64) for _, b in live])
            order = np.argsort(eps, kind="stable")
            self._episodes, self._block_of, self._position = (
                eps[order],
                block_of[order],
                position[order],
            )
            self._taken = np.zeros(len(eps), bool)
        self._sealed = True

    def _find(self, episode: int) -> int:
        i = int(np.searchsorted(self._episodes, episode))
        if i < len(self._episodes) and self._episodes[i] == episode and not self._taken[i]:
            return i
        return -1

    def __contains__(self, episode: object) -> bool:
        return isinstance(episode, (int, np.integer)) and self._find(int(episode)) >= 0

    def take(self, episode: int, spans: Sequence[SegmentSpan]) -> np.ndarray | None:
        """The raw rows of ``episode`` if held for exactly these ``spans``, else None. Either
        way the episode is no longer held."""
        i = self._find(int(episode))
        if i < 0:
            return None
        self._taken[i] = True
        b_id, pos = int(self._block_of[i]), int(self._position[i])
        block = self._blocks[b_id]
        assert block is not None
        lo, hi = int(block.offsets[pos]), int(block.offsets[pos + 1])
        same = block.spans[lo:hi].tolist() == [[int(s), int(e)] for s, e in spans]
        rows = block.raw(lo, hi) if same else None  # put back together only when used
        self._release(b_id, block, 1)
        return rows

    def take_in_order(self, episodes: Sequence[int] | np.ndarray) -> Iterator[CachedBlock]:
        """Every block held, in the order added (each is freed here; the caller's reference
        is the last one), when ``episodes`` is exactly the held episodes in that order and
        none was taken; nothing otherwise (check :meth:`covers_in_order` first)."""
        if not self.covers_in_order(episodes):
            return
        for b_id, block in enumerate(self._blocks):
            if block is None:
                continue
            self._taken[np.searchsorted(self._episodes, block.episodes)] = True
            self._release(b_id, block, block.left)
            yield block

    def covers_in_order(self, episodes: Sequence[int] | np.ndarray) -> bool:
        live = [b for b in self._blocks if b is not None]
        if not live or self._taken.any():
            return False
        held = np.concatenate([b.episodes for b in live])
        order = np.asarray(episodes, np.int64)
        return held.shape == order.shape and bool(np.array_equal(held, order))

    def _release(self, b_id: int, block: CachedBlock, n: int) -> None:
        block.left -= n
        if block.left <= 0:
            self._blocks[b_id] = None
            self.nbytes -= block.nbytes

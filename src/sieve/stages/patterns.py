"""Composition patterns, transitions and pattern buckets (docs/method.md, section 4).

Each episode's pattern is the ordered list of the primitive ids of its segments
(consecutive repeats kept). Adjacent pairs are its transitions; a single-segment episode
has the one terminal transition ``(c -> END)``. Episodes with the same pattern share a
bucket.

Bucket ids are the ranks of the unique patterns in lexicographic order of their primitive
id tuples (a prefix sorts before its extensions: ``(1,) < (1, 0) < (2,)``). They depend
only on the set of patterns, not on episode order; "the smaller pattern id" in the
allocation's tie rule means this order.

Occurrence matrices (scipy.sparse CSR, int64, one row per bucket):

- ``m_c[l, c]``: how many times primitive c occurs in pattern l;
- ``m_e[l, e]``: how many times transition e occurs in pattern l, with the transition
  columns ordered by (from, to) and END (encoded as ``-1`` in :attr:`Patterns.transitions`)
  sorting after every primitive id.

``q_c`` / ``q_e``: the number of unique patterns containing each primitive / transition.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from sieve.errors import FeaturesError

__all__ = ["END", "Patterns", "build_patterns"]

log = logging.getLogger(__name__)

#: The terminal state of a single-primitive episode's transition ``(c -> END)``.
END = -1


@dataclass(eq=False)
class Patterns:
    """Patterns and buckets of a pool of episodes (see the module docstring)."""

    episodes: np.ndarray  # (N,) int64 sorted episode indices
    bucket_of_episode: np.ndarray  # (N,) int64 bucket id of each episode
    patterns: list[tuple[int, ...]]  # (P,) the unique patterns, in bucket-id order
    bucket_sizes: np.ndarray  # (P,) int64 episodes per bucket
    num_primitives: int  # K: primitive ids are 0..K-1
    transitions: np.ndarray  # (E, 2) int64 (from, to) pairs, to == END for terminal ones
    m_c: sp.csr_matrix  # (P, K) occurrences of each primitive in each pattern
    m_e: sp.csr_matrix  # (P, E) occurrences of each transition in each pattern
    q_c: np.ndarray  # (K,) int64 patterns containing each primitive
    q_e: np.ndarray  # (E,) int64 patterns containing each transition

    @property
    def num_patterns(self) -> int:
        return len(self.patterns)

    def pattern_of(self, episode_position: int) -> tuple[int, ...]:
        """The pattern of the episode at position ``episode_position`` of :attr:`episodes`."""
        return self.patterns[int(self.bucket_of_episode[episode_position])]

    def distribution(self, counts: np.ndarray | None = None) -> list[dict[str, object]]:
        """``[{bucket, pattern, count}]`` per bucket; ``counts`` defaults to the bucket sizes."""
        values = self.bucket_sizes if counts is None else np.asarray(counts)
        return [
            {"bucket": b, "pattern": list(p), "count": int(values[b])}
            for b, p in enumerate(self.patterns)
        ]


def _unique_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique rows of a 2-D array of ints >= 0 in lexicographic order, and the inverse map.

    Where every row fits one int64 as a number in base (largest value + 1), the rows are
    those numbers, whose order is the rows' lexicographic order, and one 1-D unique does
    it (at 1M episodes of 3 segments: 0.1 s, against 2.6 s for numpy's unique over rows).
    """
    n, length = rows.shape
    base = int(rows.max()) + 1 if rows.size else 1
    if n == 0 or length * math.log2(max(base, 2)) >= 62:
        uniq, inverse = np.unique(rows, axis=0, return_inverse=True)
        return uniq, inverse.reshape(-1)
    key = np.zeros(n, dtype=np.int64)
    for j in range(length):
        key *= base
        key += rows[:, j]
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    return rows[first], inverse.reshape(-1)


def _checked_lengths(labels: np.ndarray, offsets: np.ndarray, episodes: np.ndarray) -> np.ndarray:
    """The number of segments of each episode, after checking the pool is well-formed."""
    n = episodes.size
    if n == 0:
        raise FeaturesError("no episodes: cannot build composition patterns of an empty pool")
    if offsets.shape != (n + 1,) or offsets[0] != 0 or offsets[-1] != labels.size:
        raise FeaturesError(
            f"offsets must have {n + 1} entries from 0 to {labels.size}, got shape {offsets.shape}"
        )
    lengths = np.diff(offsets)
    if np.any(lengths < 1):
        bad = int(episodes[np.argmax(lengths < 1)])
        raise FeaturesError(f"episode {bad} has no segments")
    return lengths


def _checked_num_primitives(labels: np.ndarray, num_primitives: int | None) -> int:
    """K (max label + 1 unless given), after checking every label is in 0..K-1."""
    if labels.size and labels.min() < 0:
        raise FeaturesError(f"primitive ids must be >= 0, found {int(labels.min())}")
    k = int(labels.max()) + 1 if num_primitives is None else int(num_primitives)
    if labels.size and labels.max() >= k:
        raise FeaturesError(f"primitive id {int(labels.max())} >= num_primitives {k}")
    return k


def _sorted_patterns(
    labels: np.ndarray, offsets: np.ndarray, lengths: np.ndarray
) -> tuple[list[tuple[int, ...]], np.ndarray]:
    """The unique patterns in lexicographic order, and the bucket id of each episode."""
    n = lengths.size
    # Unique patterns per length, then one global lexicographic order over all lengths.
    local_bucket = np.empty(n, dtype=np.int64)
    groups: list[tuple[np.ndarray, np.ndarray]] = []  # (episode positions, unique rows)
    for length in np.unique(lengths):
        pos = np.flatnonzero(lengths == length)
        rows = labels[offsets[pos][:, None] + np.arange(length)[None, :]]
        uniq, inverse = _unique_rows(rows)
        local_bucket[pos] = inverse
        groups.append((pos, uniq))
    all_patterns: list[tuple[int, ...]] = []
    group_base: list[int] = []
    for _, uniq in groups:
        group_base.append(len(all_patterns))
        all_patterns.extend(tuple(int(v) for v in row) for row in uniq)
    order = sorted(range(len(all_patterns)), key=all_patterns.__getitem__)
    rank = np.empty(len(all_patterns), dtype=np.int64)
    rank[np.asarray(order, dtype=np.int64)] = np.arange(len(all_patterns), dtype=np.int64)
    patterns = [all_patterns[i] for i in order]
    bucket_of_episode = np.empty(n, dtype=np.int64)
    for (pos, _), base in zip(groups, group_base, strict=True):
        bucket_of_episode[pos] = rank[base + local_bucket[pos]]
    return patterns, bucket_of_episode


@dataclass
class _FlatPatterns:
    """All patterns' primitive ids end to end, with the pattern (row) each one belongs to."""

    plen: np.ndarray  # (P,) int64 length of each pattern
    flat: np.ndarray  # (sum plen,) int64 primitive ids, pattern after pattern
    row_of: np.ndarray  # (sum plen,) int64 pattern id of each entry of ``flat``


def _flatten(patterns: list[tuple[int, ...]]) -> _FlatPatterns:
    """The patterns as one flat array of primitive ids plus their pattern ids."""
    num_p = len(patterns)
    plen = np.fromiter((len(p) for p in patterns), dtype=np.int64, count=num_p)
    flat = np.fromiter((c for p in patterns for c in p), dtype=np.int64, count=int(plen.sum()))
    row_of = np.repeat(np.arange(num_p, dtype=np.int64), plen)
    return _FlatPatterns(plen, flat, row_of)


def _primitive_matrix(fp: _FlatPatterns, num_p: int, k: int) -> sp.csr_matrix:
    """``m_c``: occurrences of each primitive in each pattern (P, K)."""
    m_c = sp.csr_matrix(
        (np.ones(fp.flat.size, dtype=np.int64), (fp.row_of, fp.flat)), shape=(num_p, k)
    )
    m_c.sum_duplicates()
    m_c.sort_indices()
    return m_c


def _transition_matrix(
    fp: _FlatPatterns, num_p: int, k: int
) -> tuple[sp.csr_matrix, np.ndarray, int]:
    """``m_e`` (P, E), the (E, 2) transitions with END as ``-1``, and E."""
    plen, flat, row_of = fp.plen, fp.flat, fp.row_of
    # Transitions: pairs (a, b) with b = k standing in for END so that END sorts last.
    starts = np.r_[0, np.cumsum(plen)[:-1]]
    is_last = np.zeros(flat.size, dtype=bool)
    is_last[starts + plen - 1] = True
    src = flat
    dst = np.where(is_last, k, np.r_[flat[1:], 0])
    keep = ~is_last | (plen[row_of] == 1)  # the last element starts a transition only if alone
    codes = src[keep] * (k + 1) + dst[keep]
    e_rows = row_of[keep]
    uniq_codes, e_cols = np.unique(codes, return_inverse=True)
    m_e = sp.csr_matrix(
        (np.ones(e_cols.size, dtype=np.int64), (e_rows, e_cols.reshape(-1))),
        shape=(num_p, uniq_codes.size),
    )
    m_e.sum_duplicates()
    m_e.sort_indices()
    transitions = np.stack([uniq_codes // (k + 1), uniq_codes % (k + 1)], axis=1)
    transitions[transitions[:, 1] == k, 1] = END
    return m_e, transitions, int(uniq_codes.size)


def build_patterns(
    labels: np.ndarray,
    offsets: np.ndarray,
    episodes: np.ndarray,
    *,
    num_primitives: int | None = None,
) -> Patterns:
    """Patterns of episodes whose segments are rows ``offsets[i]:offsets[i+1]`` of ``labels``.

    ``labels``: (n_segments,) primitive id per segment, grouped by episode and in segment
    order (as :class:`sieve.features.table.SegmentFeatures` stores them); ``offsets``: (N+1,);
    ``episodes``: (N,) the episode indices. ``num_primitives`` defaults to max label + 1.
    """
    labels = np.asarray(labels, dtype=np.int64)
    offsets = np.asarray(offsets, dtype=np.int64)
    episodes = np.asarray(episodes, dtype=np.int64)
    n = episodes.size
    lengths = _checked_lengths(labels, offsets, episodes)
    k = _checked_num_primitives(labels, num_primitives)

    patterns, bucket_of_episode = _sorted_patterns(labels, offsets, lengths)
    num_p = len(patterns)
    bucket_sizes = np.bincount(bucket_of_episode, minlength=num_p).astype(np.int64)

    # Occurrence matrices, built from (row, column) pairs of all patterns at once.
    fp = _flatten(patterns)
    m_c = _primitive_matrix(fp, num_p, k)
    m_e, transitions, num_transitions = _transition_matrix(fp, num_p, k)
    q_c = np.bincount(m_c.indices, minlength=k).astype(np.int64)
    q_e = np.bincount(m_e.indices, minlength=num_transitions).astype(np.int64)
    log.info(
        "%d episodes -> %d patterns over %d primitives, %d transitions",
        n,
        num_p,
        k,
        num_transitions,
    )
    return Patterns(
        episodes=episodes,
        bucket_of_episode=bucket_of_episode,
        patterns=patterns,
        bucket_sizes=bucket_sizes,
        num_primitives=k,
        transitions=transitions.astype(np.int64),
        m_c=m_c,
        m_e=m_e,
        q_c=q_c,
        q_e=q_e,
    )

"""Which episodes a bucket keeps: medoid-distance ranking (docs/method.md, section 6).

An episode's vector is the concatenation of its segments' reduced features,
``x_i = [z_i^1; ...; z_i^L]`` (all episodes of a bucket have the same L). With unit
vectors ``u_i = x_i / |x_i|`` the aggregate cosine similarity of episode i to the rest of
its bucket is ``S_i = u_i . (sum_j u_j) - 1``: one pass over the bucket (the sum is
accumulated in float64), instead of the pairwise O(n^2) matrix. The medoid maximises S
(ties, to 10 decimals: the smaller episode index); every episode's distance is
``d_i = 1 - u_i . u_med``
(clipped at 0) and its rank orders the bucket by (d, episode index). A bucket with budget
b keeps its ranks 0..b-1.

Ablations (``method``): ``"random"`` ranks a bucket in a seeded random order;
``"most-dissimilar"`` ranks by the lowest S first (ties: smaller episode index). Both still
report the distance to the medoid. An all-zero episode vector has no direction: its u is
0, so S = -1 and d = 1.

:func:`rank_within_buckets_pairwise` is the O(n^2) reference used by tests and benchmarks.

SIEVE+ re-orders a ranked bucket (``--method sieve-plus``): :func:`dedup_ranks` defers
near-duplicates of the episodes already taken (``dedup``), :func:`demote` puts the
episodes a quality stage flagged after the others.
"""

from __future__ import annotations

import itertools
import logging
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from sieve._threads import numeric_threads
from sieve.errors import ConfigError
from sieve.stages.configs import WITHIN_METHODS

__all__ = [
    "WITHIN_METHODS",
    "WithinBucketResult",
    "dedup_ranks",
    "demote",
    "rank_within_buckets",
    "rank_within_buckets_pairwise",
    "unit_episode_vectors",
]

log = logging.getLogger(__name__)

#: Work on at most this many float64 values of episode vectors at once (~64 MB, shared
#: out between the threads). A block holds its unit vectors twice (float32 gathered,
#: float64 scaled), so this sets the stage's working memory: 256 MB blocks took 0.9 GB at
#: 1M episodes. Bucket sums and dot products give the same values for any size.
_BLOCK_VALUES = 8 * 1024 * 1024
#: Similarities (scaled to [-1, 1]) and distances equal to this many decimals are ties,
#: broken by the smaller episode index: float rounding (~1e-16 per term) must not decide.
_TIE_DECIMALS = 10
#: Rows of one bucket from which their dot products with the bucket's vector are one
#: einsum call rather than part of a gathered batch (see :func:`_row_dots`).
_RUN_ROWS = 16


@dataclass(eq=False)
class WithinBucketResult:
    """Per-episode ranking (arrays aligned with the episode positions 0..N-1)."""

    rank: np.ndarray  # (N,) int64 rank within the bucket, 0 = kept first
    distance: np.ndarray  # (N,) float64 1 - cos(x_i, x_medoid)
    similarity: np.ndarray  # (N,) float64 S_i = sum_{j != i} cos(x_i, x_j)
    medoid: np.ndarray  # (P,) int64 episode position of each bucket's medoid


def _check(
    z: np.ndarray, offsets: np.ndarray, bucket_of_episode: np.ndarray, method: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    if method not in WITHIN_METHODS:
        raise ConfigError(f"within-bucket method must be one of {WITHIN_METHODS}, got {method!r}")
    z = np.asarray(z)
    offsets = np.asarray(offsets, dtype=np.int64)
    bucket = np.asarray(bucket_of_episode, dtype=np.int64)
    n = bucket.size
    if z.ndim != 2 or offsets.shape != (n + 1,) or offsets[-1] != z.shape[0]:
        raise ConfigError(
            f"z {z.shape}, offsets {offsets.shape} and {n} episodes do not fit together"
        )
    lengths = np.diff(offsets)
    num_p = int(bucket.max()) + 1 if n else 0
    first = np.full(num_p, -1, dtype=np.int64)
    first[bucket[::-1]] = lengths[::-1]
    if np.any(lengths != first[bucket]):
        raise ConfigError("episodes of one bucket must have the same number of segments")
    return z, offsets, bucket, lengths


def _row_norm2(z: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Squared norm of every episode's concatenated vector, float64."""
    n_seg = z.shape[0]
    out = np.empty(n_seg, dtype=np.float64)
    step = max(1, _BLOCK_VALUES // max(1, z.shape[1]))
    for a in range(0, n_seg, step):
        block = z[a : a + step]
        out[a : a + step] = np.einsum("ij,ij->i", block, block, dtype=np.float64)
    return np.add.reduceat(out, offsets[:-1])


def _rank(primary: np.ndarray, bucket: np.ndarray) -> np.ndarray:
    """Rank within bucket by (primary asc, position asc)."""
    n = bucket.size
    pos = np.arange(n, dtype=np.int64)
    order = np.lexsort((pos, primary, bucket))
    sorted_b = bucket[order]
    run_start = np.r_[0, np.flatnonzero(sorted_b[1:] != sorted_b[:-1]) + 1]
    run_len = np.diff(np.r_[run_start, n])
    rank = np.empty(n, dtype=np.int64)
    rank[order] = pos - np.repeat(run_start, run_len)
    return rank


def _tie_key_s(similarity: np.ndarray, bucket_size: np.ndarray) -> np.ndarray:
    """S scaled to [-1, 1] and rounded, so that float noise cannot break a true tie."""
    out: np.ndarray = np.round(similarity / np.maximum(bucket_size - 1, 1), _TIE_DECIMALS)
    return out


def _rank_by(
    method: str, distance: np.ndarray, similarity: np.ndarray, bucket: np.ndarray, seed: int
) -> np.ndarray:
    if method == "medoid":
        return _rank(np.round(distance, _TIE_DECIMALS), bucket)
    if method == "most-dissimilar":
        sizes = np.bincount(bucket)[bucket]
        return _rank(_tie_key_s(similarity, sizes), bucket)
    return _rank(np.random.default_rng(seed).random(bucket.size), bucket)


def _row_dots(u: np.ndarray, vectors: np.ndarray, local: np.ndarray) -> np.ndarray:
    """``u[i] . vectors[local[i]]`` for every row (``local`` sorted), each row's value
    summed by einsum's own loop over that row alone, so it does not depend on the other
    rows of the call (a BLAS product per bucket would round differently where a bucket's
    rows are split between two chunks).

    A run of at least :data:`_RUN_ROWS` rows with one vector is one einsum against that
    vector; the other rows gather their vectors first. Both sum a row's products in the
    same order (tests check the bits), and the runs need no gathered copy of the vectors:
    at 1M episodes the copies were half of this stage's time."""
    n = local.size
    out = np.empty(n, dtype=np.float64)
    if n == 0:
        return out
    starts = np.r_[0, np.flatnonzero(local[1:] != local[:-1]) + 1]
    ends = np.r_[starts[1:], n]
    long = (ends - starts) >= _RUN_ROWS
    for s, e in zip(starts[long].tolist(), ends[long].tolist(), strict=True):
        np.einsum("ij,j->i", u[s:e], vectors[local[s]], out=out[s:e])
    if not long.all():
        short = np.repeat(~long, ends - starts)
        rows = np.flatnonzero(short)
        out[rows] = np.einsum("ij,ij->i", u[rows], vectors[local[rows]])
    return out


def _ordered_sums(group: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """(groups, width) sums of ``rows`` by ``group`` (sorted, 0-based), each group's rows
    added in order: a sparse 0/1 matrix product, which adds a row's terms one by one."""
    member = sp.csr_matrix(
        (np.ones(group.size), (group, np.arange(group.size))),
        shape=(int(group[-1]) + 1, group.size),
    )
    out: np.ndarray = member @ rows
    return out


def unit_episode_vectors(z: np.ndarray, offsets: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Unit vectors u_i (float64) of the episodes at positions ``rows``, which all have the
    same number of segments (one bucket); an all-zero vector stays 0."""
    length = int(offsets[rows[0] + 1] - offsets[rows[0]])
    idx = offsets[rows][:, None] + np.arange(length)[None, :]
    x = z[idx.reshape(-1)].reshape(rows.size, -1).astype(np.float64)
    norms = np.linalg.norm(x, axis=1, keepdims=True)
    unit: np.ndarray = np.divide(x, norms, out=np.zeros_like(x), where=norms > 0)
    return unit


class _UnitRows:
    """Unit episode vectors ``u_i = x_i * inv[i]`` of rows of one segment count, gathered
    into buffers reused across calls: fresh multi-hundred-MB arrays per block cost as much
    in page faults as the arithmetic itself."""

    def __init__(self, z: np.ndarray, offsets: np.ndarray, inv: np.ndarray) -> None:
        self.z = z
        self.offsets = offsets
        self.inv = inv  # (N,) 1 / |x_i|, 0 for an all-zero vector
        self.buf32 = np.empty(0, dtype=np.float32)
        self.buf64 = np.empty(0, dtype=np.float64)

    def __call__(self, rows: np.ndarray, length: int, *, scratch: bool = True) -> np.ndarray:
        """(rows, length * d) float64 unit vectors of the episodes ``rows``, each of
        ``length`` segments. ``scratch``: in the reused buffer, valid until the next
        scratch call; else a fresh array."""
        z, offsets, inv = self.z, self.offsets, self.inv
        d = z.shape[1]
        size = rows.size * length * d
        if not scratch:
            x = z[(offsets[rows][:, None] + np.arange(length)[None, :]).reshape(-1)]
            fresh: np.ndarray = np.multiply(x.reshape(rows.size, length * d), inv[rows][:, None])
            return fresh
        if self.buf32.size < size:
            self.buf32 = np.empty(size, dtype=np.float32)
            self.buf64 = np.empty(size, dtype=np.float64)
        idx = (offsets[rows][:, None] + np.arange(length)[None, :]).reshape(-1)
        x = self.buf32[:size].reshape(rows.size * length, d)
        np.take(z, idx, axis=0, out=x)
        out = self.buf64[:size].reshape(rows.size, length * d)
        np.multiply(x.reshape(rows.size, length * d), inv[rows][:, None], out=out)
        return out


def _block_end(
    order: np.ndarray,
    a: int,
    length: int,
    cap: int,
    *,
    lengths: np.ndarray,
    bucket: np.ndarray,
    sizes: np.ndarray,
) -> int:
    """End (in ``order``) of the block that starts at ``a``: whole buckets of the one
    ``length``, up to ``cap`` episodes (or one big bucket)."""
    n = order.size
    b = a
    while b < n and lengths[order[b]] == length:
        size = int(sizes[bucket[order[b]]])
        if b > a and b - a + size > cap:
            break
        b += size
    return b


class _Block:
    """The episodes ``rows`` of whole buckets of one segment count ``length``, sorted by
    bucket then position, and their unit vectors in chunks of at most ``cap`` rows."""

    def __init__(
        self, rows: np.ndarray, bucket: np.ndarray, length: int, cap: int, unit: _UnitRows
    ) -> None:
        self.rows = rows
        self.length = length
        self.width = length * unit.z.shape[1]  # values per episode vector
        self.unit = unit
        rb = bucket[rows]
        self.row_buckets = rb  # (rows,) bucket of each row
        self.starts = np.r_[0, np.flatnonzero(rb[1:] != rb[:-1]) + 1]  # each bucket's first row
        # (rows,) block-local bucket number of each row
        self.local = np.repeat(np.arange(self.starts.size), np.diff(np.r_[self.starts, rows.size]))
        self.chunks = [(c, min(c + cap, rows.size)) for c in range(0, rows.size, cap)]
        # one chunk: its vectors are gathered once and reused by every pass
        self.cache = unit(rows, length) if len(self.chunks) == 1 else None

    def vectors(self, c0: int, c1: int) -> np.ndarray:
        """Unit vectors of the rows ``c0:c1`` of the block."""
        if self.cache is not None:
            return self.cache[c0:c1]
        return self.unit(self.rows[c0:c1], self.length)

    def bucket_sums(self) -> np.ndarray:
        """(buckets, width) float64 sum of the unit vectors of each bucket, its rows added
        one after another in order: the same values whatever the chunk size."""
        sums = np.zeros((self.starts.size, self.width), dtype=np.float64)
        for c0, c1 in self.chunks:
            u = self.vectors(c0, c1)
            lc = self.local[c0:c1]
            lo = int(lc[0])
            if c0 > 0 and int(self.local[c0 - 1]) == lo:
                # The chunk goes on with a bucket the last chunk began: its sum so far is
                # the first term and its rows follow, as if the two chunks were one.
                m = int(np.searchsorted(lc, lo, side="right"))
                sums[lo] = _ordered_sums(np.zeros(m + 1, np.int64), np.vstack([sums[lo], u[:m]]))
                u, lc = u[m:], lc[m:]
                if lc.size == 0:
                    continue
                lo = int(lc[0])
            sums[lo : int(lc[-1]) + 1] = _ordered_sums(lc - lo, u)
        return sums

    def dots(self, vectors: np.ndarray) -> np.ndarray:
        """(rows,) ``u_i . vectors[bucket of i]`` for every row of the block."""
        out = np.empty(self.rows.size, dtype=np.float64)
        for c0, c1 in self.chunks:
            out[c0:c1] = _row_dots(self.vectors(c0, c1), vectors, self.local[c0:c1])
        return out


def _rank_block(
    block: _Block,
    sizes: np.ndarray,
    zero: np.ndarray,
    similarity: np.ndarray,
    distance: np.ndarray,
    medoid: np.ndarray,
) -> None:
    """Fill ``similarity`` and ``distance`` of the block's rows and ``medoid`` of its
    buckets (``sizes``: episodes per bucket; ``zero``: all-zero episode vectors)."""
    rows, starts, local = block.rows, block.starts, block.local
    similarity[rows] = block.dots(block.bucket_sums()) - 1.0
    s_blk = _tie_key_s(similarity[rows], sizes[block.row_buckets])
    best = np.maximum.reduceat(s_blk, starts)
    is_best = s_blk == best[local]
    # rows are sorted by position within a bucket: the first maximum is the medoid
    first = np.minimum.reduceat(np.where(is_best, np.arange(rows.size), rows.size), starts)
    med_rows = rows[first]
    medoid[block.row_buckets[starts]] = med_rows
    med_u = block.unit(med_rows, block.length, scratch=False)
    distance[rows] = np.maximum(1.0 - block.dots(med_u), 0.0)
    distance[med_rows] = np.where(zero[med_rows], 1.0, 0.0)


def rank_within_buckets(
    z: np.ndarray,
    offsets: np.ndarray,
    bucket_of_episode: np.ndarray,
    *,
    method: str = "medoid",
    seed: int = 0,
) -> WithinBucketResult:
    """Rank the episodes of every bucket (see the module docstring).

    ``z``: (n_segments, d) segment features grouped by episode (rows
    ``offsets[i]:offsets[i+1]`` are episode i's segments in order); ``bucket_of_episode``:
    (N,). Episode positions 0..N-1 are in increasing episode-index order, so "smaller
    episode index" means smaller position.
    """
    z, offsets, bucket, lengths = _check(z, offsets, bucket_of_episode, method)
    n = bucket.size
    d = z.shape[1]
    num_p = int(bucket.max()) + 1
    norm2 = _row_norm2(z, offsets)
    zero = norm2 == 0.0
    if zero.any():
        log.warning("%d episode(s) have an all-zero feature vector (distance 1)", int(zero.sum()))
    inv = np.zeros(n, dtype=np.float64)
    inv[~zero] = 1.0 / np.sqrt(norm2[~zero])
    similarity = np.empty(n, dtype=np.float64)
    distance = np.empty(n, dtype=np.float64)
    medoid = np.full(num_p, -1, dtype=np.int64)

    pos = np.arange(n, dtype=np.int64)
    order = np.lexsort((pos, bucket, lengths))  # by pattern length, bucket, episode
    sizes = np.bincount(bucket, minlength=num_p)
    spans: list[tuple[int, int, int, int]] = []  # (start, end, length, cap) in ``order``
    threads = numeric_threads()
    per_thread = _BLOCK_VALUES // threads  # the working memory of one thread's blocks
    a = 0
    while a < n:
        length = int(lengths[order[a]])
        cap = max(1, per_thread // (length * d))
        b = _block_end(order, a, length, cap, lengths=lengths, bucket=bucket, sizes=sizes)
        spans.append((a, b, length, cap))
        a = b
    # Blocks hold whole buckets and fill disjoint rows, so they can run in any order, on
    # several threads (numpy releases the GIL in its loops): the values do not change.
    local = threading.local()

    def rank_span(span: tuple[int, int, int, int]) -> None:
        if not hasattr(local, "unit"):  # gathering buffers, one set per thread
            local.unit = _UnitRows(z, offsets, inv)
        start, end, length, cap = span
        block = _Block(order[start:end], bucket, length, cap, local.unit)
        _rank_block(block, sizes, zero, similarity, distance, medoid)

    threads = min(threads, len(spans))
    if threads <= 1:
        for span in spans:
            rank_span(span)
    else:
        with ThreadPoolExecutor(threads, thread_name_prefix="sieve-within") as pool:
            for _ in pool.map(rank_span, spans):
                pass

    rank = _rank_by(method, distance, similarity, bucket, seed)
    return WithinBucketResult(rank=rank, distance=distance, similarity=similarity, medoid=medoid)


def rank_within_buckets_pairwise(
    z: np.ndarray,
    offsets: np.ndarray,
    bucket_of_episode: np.ndarray,
    *,
    method: str = "medoid",
    seed: int = 0,
    block: int = 2048,
) -> WithinBucketResult:
    """Reference: S_i from the full pairwise cosine matrix of each bucket (O(n^2))."""
    z, offsets, bucket, _lengths = _check(z, offsets, bucket_of_episode, method)
    n = bucket.size
    num_p = int(bucket.max()) + 1
    similarity = np.empty(n, dtype=np.float64)
    distance = np.empty(n, dtype=np.float64)
    medoid = np.full(num_p, -1, dtype=np.int64)
    for b in range(num_p):
        rows = np.flatnonzero(bucket == b)
        if rows.size == 0:
            continue
        x = np.stack([z[offsets[r] : offsets[r + 1]].astype(np.float64).reshape(-1) for r in rows])
        norms = np.linalg.norm(x, axis=1)
        u = np.divide(x, norms[:, None], out=np.zeros_like(x), where=norms[:, None] > 0)
        s = np.empty(rows.size)
        for c in range(0, rows.size, block):
            cos = u[c : c + block] @ u.T
            s[c : c + block] = cos.sum(axis=1) - np.einsum(
                "ij,ij->i", u[c : c + block], u[c : c + block]
            )
        # subtracting |u_i|^2 (1, or 0 for a zero vector) removes the j == i term
        similarity[rows] = s - np.where(norms > 0, 0.0, 1.0)
        m = int(np.argmax(_tie_key_s(similarity[rows], np.full(rows.size, rows.size))))
        medoid[b] = rows[m]
        distance[rows] = np.maximum(1.0 - u @ u[m], 0.0)
        distance[rows[m]] = 0.0 if norms[m] > 0 else 1.0
    rank = _rank_by(method, distance, similarity, bucket, seed)
    return WithinBucketResult(rank=rank, distance=distance, similarity=similarity, medoid=medoid)


def dedup_ranks(
    z: np.ndarray,
    offsets: np.ndarray,
    bucket: np.ndarray,
    rank: np.ndarray,
    distance: np.ndarray,
    bucket_budget: np.ndarray,
    *,
    ratio: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Re-rank each bucket so that near-duplicates of kept episodes come last.

    Walks a bucket in its medoid ``rank`` order; an episode whose cosine distance to an
    episode already taken is below ``ratio`` x the bucket's median ``distance`` (to the
    medoid) is deferred. Only the first ``bucket_budget`` places matter, so the walk stops
    once they are filled; the rest keep their medoid order after them. Returns the new
    ranks and a flag per episode: deferred as a near-duplicate.
    """
    new_rank = rank.copy()
    duplicate = np.zeros(bucket.size, dtype=bool)
    if ratio <= 0:
        return new_rank, duplicate
    order = np.lexsort((rank, bucket))
    starts = np.r_[0, np.flatnonzero(np.diff(bucket[order])) + 1, order.size]
    for a, b in itertools.pairwise(starts):
        members = order[a:b]  # in rank order
        quota = int(bucket_budget[members[0]])
        if quota <= 1 or members.size <= 1:
            continue
        threshold = ratio * float(np.median(distance[members]))
        if threshold <= 0:
            continue
        u = unit_episode_vectors(z, offsets, members)
        taken: list[int] = []
        deferred: list[int] = []
        # closest cosine similarity of each member to an episode already taken
        nearest = np.full(members.size, -np.inf)
        for i in range(members.size):
            if len(taken) >= quota:
                deferred.extend(range(i, members.size))
                break
            if nearest[i] > 1.0 - threshold:
                deferred.append(i)
                duplicate[members[i]] = True
            else:
                taken.append(i)
                np.maximum(nearest[i + 1 :], u[i + 1 :] @ u[i], out=nearest[i + 1 :])
        ordered = taken + deferred
        new_rank[members[ordered]] = np.arange(members.size)
    return new_rank, duplicate


def demote(rank: np.ndarray, bucket: np.ndarray, flagged: np.ndarray) -> np.ndarray:
    """Ranks with the flagged episodes of each bucket after the others (order kept)."""
    order = np.lexsort((rank, flagged, bucket))
    new_rank = np.empty_like(rank)
    starts = np.r_[0, np.flatnonzero(np.diff(bucket[order])) + 1]
    first = np.repeat(starts, np.diff(np.r_[starts, order.size]))
    new_rank[order] = np.arange(order.size) - first
    return new_rank

"""The paper's K-selection criterion: Jaccard concentration J, cluster reach R, score.

For a clustering of the segments of a sample of episodes, every episode i becomes the
SET C_i of cluster ids its segments fall into (docs/method.md, section 3). Then

* ``J`` = median over episodes i of ``1/(n-1) * sum_{j != i} |C_i ∩ C_j| / |C_i ∪ C_j|``,
* ``R`` = median over clusters k = 0..K-1 of the number of episodes whose set contains k
  (a cluster that no episode of the sample covers counts 0),
* ``score = (1 - J) * log(R)`` (natural log; ``-inf`` when R == 0).

Computing J pairwise costs O(n²) Jaccard evaluations (minutes at 50K episodes). The
fast path here is exact and never forms pairs of episodes:

1. group identical sets (U unique sets, each with a count of episodes);
2. find every subset T of a unique set that at least one OTHER unique set also contains
   (level by level: a subset of a shared subset is shared, so shared u-subsets are
   shared (u-1)-subsets extended by one member) and count M(T, s) = the episodes of
   size s whose set contains T;
3. summing M(T, s) over the shared u-subsets T of C_i (less C_i's own episodes) gives
   ``G_i(u, s) = sum_{j: C_j != C_i, |C_j| = s} binom(|C_i ∩ C_j|, u)``; a binomial
   (Möbius) inversion, ``N_i(t, s) = sum_{u >= t} (-1)^(u-t) binom(u, t) G_i(u, s)``,
   turns that into the exact number of episodes of size s sharing t clusters with C_i;
4. ``sum_{j != i} Jaccard(C_i, C_j) = (count_i - 1) + sum_{t,s} N_i(t, s) t / (|C_i| + s - t)``.

All counts in steps 2-3 are integers, so only step 4 rounds. Where large, heavily
overlapping sets would make the subset enumeration explode, ``method="auto"`` switches to
an exact sparse-matrix product over the unique sets (work proportional to the pairs of
unique sets that share a cluster).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from math import comb

import numpy as np
import scipy.sparse as sp

from sieve.errors import ConfigError

__all__ = [
    "AUTO_MIN_SUBSET_ROWS",
    "ClusterSets",
    "cluster_reach",
    "cluster_reach_pairwise",
    "cluster_sets",
    "criterion_score",
    "jaccard_concentration",
    "jaccard_concentration_pairwise",
]

logger = logging.getLogger(__name__)

#: ``method="auto"`` lets the subset enumeration handle at least this many subset entries
#: (or 4x the sparse method's pair count, whichever is larger) before switching to sparse.
AUTO_MIN_SUBSET_ROWS = 50_000_000


@dataclass(frozen=True)
class ClusterSets:
    """The set of cluster ids of every episode, in CSR form.

    ``members[indptr[i]:indptr[i+1]]`` is the sorted, duplicate-free set of episode
    ``episodes[i]``; episodes are sorted by id.
    """

    episodes: np.ndarray  # (n,) int64 episode ids, sorted
    indptr: np.ndarray  # (n + 1,) int64
    members: np.ndarray  # (indptr[-1],) int64 cluster ids

    def __len__(self) -> int:
        return int(self.episodes.shape[0])

    @property
    def sizes(self) -> np.ndarray:
        """Number of distinct clusters of each episode, (n,) int64."""
        return np.diff(self.indptr)

    def set_of(self, i: int) -> frozenset[int]:
        """The set of the i-th episode (position, not id)."""
        return frozenset(int(c) for c in self.members[self.indptr[i] : self.indptr[i + 1]])

    def as_frozensets(self) -> list[frozenset[int]]:
        """Every episode's set, in episode order."""
        return [self.set_of(i) for i in range(len(self))]


def cluster_sets(labels: np.ndarray, episode_of_segment: np.ndarray) -> ClusterSets:
    """Turn per-segment cluster labels into one set of cluster ids per episode.

    ``labels[i]`` and ``episode_of_segment[i]`` belong to segment i; segments of one
    episode need not be contiguous. Repeated clusters within an episode count once.
    """
    labels = np.asarray(labels)
    episodes = np.asarray(episode_of_segment)
    if labels.ndim != 1 or episodes.ndim != 1 or labels.shape != episodes.shape:
        raise ConfigError(
            "labels and episode_of_segment must be 1-D arrays of equal length, got shapes"
            f" {labels.shape} and {episodes.shape}"
        )
    if labels.size == 0:
        raise ConfigError("cluster_sets needs at least one segment, got none")
    if not (np.issubdtype(labels.dtype, np.integer) and np.issubdtype(episodes.dtype, np.integer)):
        raise ConfigError(
            f"labels and episode_of_segment must be integer arrays, got {labels.dtype}"
            f" and {episodes.dtype}"
        )
    labels = labels.astype(np.int64, copy=False)
    if labels.min() < 0:
        raise ConfigError(f"cluster labels must be >= 0, got {int(labels.min())}")
    ep_ids, ep_pos = np.unique(episodes.astype(np.int64, copy=False), return_inverse=True)
    n_labels = int(labels.max()) + 1
    # One key per (episode, cluster) pair; np.unique sorts by episode then cluster.
    keys = np.unique(ep_pos.astype(np.int64) * n_labels + labels)
    owner = keys // n_labels
    members = keys - owner * n_labels
    indptr = np.zeros(ep_ids.shape[0] + 1, dtype=np.int64)
    np.cumsum(np.bincount(owner, minlength=ep_ids.shape[0]), out=indptr[1:])
    return ClusterSets(episodes=ep_ids, indptr=indptr, members=members)


def criterion_score(j: float, r: float) -> float:
    """``(1 - J) * log(R)`` with the natural log; ``-inf`` where R == 0."""
    if r <= 0:
        return -math.inf
    return (1.0 - j) * math.log(r)


# ---------------------------------------------------------------------------------
# R


def cluster_reach(sets: ClusterSets, k: int) -> float:
    """R: median over clusters 0..k-1 of how many episodes' sets contain the cluster.

    Clusters that no episode covers count 0 (they are part of the vocabulary of size K).
    """
    if k < 1:
        raise ConfigError(f"k must be >= 1, got {k}")
    if sets.members.size and int(sets.members.max()) >= k:
        raise ConfigError(
            f"cluster id {int(sets.members.max())} is out of range for k={k} clusters"
        )
    reach = np.bincount(sets.members, minlength=k)
    return float(np.median(reach))


def cluster_reach_pairwise(sets: list[frozenset[int]], k: int) -> float:
    """Reference R straight from the definition (one pass over episodes per cluster)."""
    counts = [sum(1 for s in sets if c in s) for c in range(k)]
    return float(np.median(np.asarray(counts, dtype=np.float64)))


# ---------------------------------------------------------------------------------
# J, reference


def jaccard_concentration_pairwise(sets: list[frozenset[int]]) -> float:
    """Reference J: the O(n²) double loop of the definition. For tests and benchmarks."""
    n = len(sets)
    if n < 2:
        return 0.0
    per_episode = np.empty(n, dtype=np.float64)
    for i, a in enumerate(sets):
        total = 0.0
        for j, b in enumerate(sets):
            if i != j:
                total += len(a & b) / len(a | b)
        per_episode[i] = total / (n - 1)
    return float(np.median(per_episode))


# ---------------------------------------------------------------------------------
# J, fast


def _group_rows(rows: np.ndarray) -> tuple[np.ndarray, int]:
    """Group identical rows of a 2-D int64 array: (inverse ids, number of groups)."""
    n, width = rows.shape
    if width == 0:
        return np.zeros(n, dtype=np.int64), (1 if n else 0)
    if width == 1:
        _, inv = np.unique(rows[:, 0], return_inverse=True)
        return inv.astype(np.int64), int(inv.max()) + 1 if n else 0
    # Pack into one int64 key when the mixed-radix number fits, else sort the rows.
    lo = rows.min(axis=0)
    span = rows.max(axis=0) - lo + 1
    if float(np.prod(span.astype(np.float64))) < 2.0**62:
        key = np.zeros(n, dtype=np.int64)
        for col in range(width):
            key = key * int(span[col]) + (rows[:, col] - lo[col])
        _, inv = np.unique(key, return_inverse=True)
        return inv.astype(np.int64), int(inv.max()) + 1 if n else 0
    order = np.lexsort(rows.T[::-1])
    sorted_rows = rows[order]
    new_group = np.ones(n, dtype=bool)
    new_group[1:] = np.any(sorted_rows[1:] != sorted_rows[:-1], axis=1)
    group_sorted = np.cumsum(new_group) - 1
    inv = np.empty(n, dtype=np.int64)
    inv[order] = group_sorted
    return inv, int(group_sorted[-1]) + 1 if n else 0


@dataclass(frozen=True)
class _UniqueSets:
    """The distinct sets (CSR, members sorted) and how many episodes have each."""

    indptr: np.ndarray  # (U + 1,)
    members: np.ndarray  # (indptr[-1],)
    counts: np.ndarray  # (U,) int64
    episode_set: np.ndarray  # (n,) which unique set each episode has

    @property
    def sizes(self) -> np.ndarray:
        return np.diff(self.indptr)


def _unique_sets(sets: ClusterSets) -> _UniqueSets:
    sizes = sets.sizes
    n = sizes.shape[0]
    episode_set = np.empty(n, dtype=np.int64)
    rows_by_size: list[np.ndarray] = []
    counts_by_size: list[np.ndarray] = []
    offset = 0
    for a in np.unique(sizes).tolist():
        idx = np.flatnonzero(sizes == a)
        rows = sets.members[sets.indptr[idx][:, None] + np.arange(a)[None, :]]
        inv, n_groups = _group_rows(rows)
        first = np.full(n_groups, -1, dtype=np.int64)
        first[inv[::-1]] = np.arange(inv.shape[0] - 1, -1, -1)  # first occurrence
        rows_by_size.append(rows[first].ravel())
        counts_by_size.append(np.bincount(inv, minlength=n_groups))
        episode_set[idx] = offset + inv
        offset += n_groups
    counts = np.concatenate(counts_by_size).astype(np.int64)
    u_sizes = np.concatenate(
        [
            np.full(c.shape[0], a, dtype=np.int64)
            for a, c in zip(np.unique(sizes).tolist(), counts_by_size, strict=True)
        ]
    )
    indptr = np.zeros(u_sizes.shape[0] + 1, dtype=np.int64)
    np.cumsum(u_sizes, out=indptr[1:])
    return _UniqueSets(
        indptr=indptr,
        members=np.concatenate(rows_by_size).astype(np.int64),
        counts=counts,
        episode_set=episode_set,
    )


_CHUNK_SETS = 65536


class _TooManySubsets(Exception):
    """Internal: the shared-subset enumeration exceeded its budget."""


def _pair_cost(us: _UniqueSets) -> int:
    """Work of the sparse method: unique-set pairs summed over shared clusters."""
    reach = np.bincount(us.members).astype(np.int64)
    return int(np.sum(reach * reach))


def _other_sums_subsets(us: _UniqueSets, *, max_rows: int | None = None) -> np.ndarray:
    """Per unique set i: sum of Jaccard(C_i, C_j) over all episodes j with a DIFFERENT set.

    Enumerates only the subsets shared by at least two distinct sets (a subset of a shared
    subset is shared, so they are found level by level by extending shared prefixes); a
    subset only one set contains adds nothing to the other-set counts.
    """
    sizes = us.sizes
    n_unique = sizes.shape[0]
    size_values, size_idx = np.unique(sizes, return_inverse=True)
    n_sizes = size_values.shape[0]
    weights = us.counts.astype(np.float64)
    n_members = int(us.members.max()) + 1
    # Level-1 occurrences: every member of every unique set. An occurrence is a pair
    # (owner set, subset T); T is identified by the id of its (u-1)-prefix at the level
    # before and its last member, so grouping is a sort of one int64 key per occurrence.
    # ``owner`` stays sorted throughout (filters and repeats keep the order).
    owner = np.repeat(np.arange(n_unique, dtype=np.int64), sizes)
    pos = np.arange(owner.shape[0], dtype=np.int64) - us.indptr[owner]
    key = us.members.copy()
    levels: list[np.ndarray] = []  # G_other(u, .) per level u = 1, 2, ...
    rows_seen = 0
    while owner.shape[0]:
        _, t_id, holders = np.unique(key, return_inverse=True, return_counts=True)
        n_t = holders.shape[0]
        keep = holders[t_id] >= 2  # subsets held by >= 2 distinct unique sets
        if not keep.any():
            break
        owner, pos, t_id = owner[keep], pos[keep], t_id[keep]
        # M(T, s): episodes of size s whose set contains T (float64 holds these exactly)
        m = np.bincount(
            t_id * n_sizes + size_idx[owner], weights=weights[owner], minlength=n_t * n_sizes
        ).reshape(n_t, n_sizes)
        # G(u, s) of each owner = sum of M(T, s) over its shared u-subsets T
        row_ptr = np.zeros(n_unique + 1, dtype=np.int64)
        np.cumsum(np.bincount(owner, minlength=n_unique), out=row_ptr[1:])
        incidence = sp.csr_matrix(
            (np.ones(t_id.shape[0], dtype=np.float64), t_id, row_ptr), shape=(n_unique, n_t)
        )
        g = np.asarray(incidence @ m)
        # remove set i's own episodes from each of its shared subsets' counts
        g[np.arange(n_unique), size_idx] -= weights * np.diff(row_ptr)
        levels.append(np.rint(g).astype(np.int64))
        # extend every shared subset by each later member of its set
        n_ext = sizes[owner] - 1 - pos
        total = int(n_ext.sum())
        rows_seen += total
        if max_rows is not None and rows_seen > max_rows:
            raise _TooManySubsets
        if total == 0:
            break
        rep = np.repeat(np.arange(owner.shape[0], dtype=np.int64), n_ext)
        step = np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(n_ext) - n_ext, n_ext)
        prefix = t_id[rep]
        owner = owner[rep]
        pos = pos[rep] + 1 + step
        key = prefix * n_members + us.members[us.indptr[owner] + pos]
    sums = us.counts.astype(np.float64) - 1.0  # identical sets: Jaccard 1 each
    if not levels:
        return sums
    n_levels = len(levels)
    # Möbius inversion (u, t >= 1): N(t, s) = sum_{u >= t} (-1)^(u-t) binom(u, t) G(u, s)
    inv = np.zeros((n_levels, n_levels), dtype=np.int64)
    for t in range(1, n_levels + 1):
        for u in range(t, n_levels + 1):
            inv[t - 1, u - 1] = (-1) ** (u - t) * comb(u, t)
    t_vals = np.arange(1, n_levels + 1, dtype=np.float64)[None, :, None]
    s_vals = size_values.astype(np.float64)[None, None, :]
    for start in range(0, n_unique, _CHUNK_SETS):  # bounded temporaries
        stop = min(start + _CHUNK_SETS, n_unique)
        big_g = np.stack([lv[start:stop] for lv in levels], axis=1)  # (B, L, S)
        big_n = np.einsum("tu,ius->its", inv, big_g)  # exact integer counts N(t, s)
        a_vals = sizes[start:stop].astype(np.float64)[:, None, None]
        feasible = (t_vals <= a_vals) & (t_vals <= s_vals)
        denom = np.where(feasible, a_vals + s_vals - t_vals, 1.0)
        frac = np.where(feasible, t_vals / denom, 0.0)
        sums[start:stop] += np.einsum("its,its->i", big_n.astype(np.float64), frac)
    return sums


def _other_sums_sparse(us: _UniqueSets, *, block: int = 2048) -> np.ndarray:
    """Same sums as :func:`_other_sums_subsets`, from sparse intersection products."""
    sizes = us.sizes
    n_unique = sizes.shape[0]
    counts = us.counts.astype(np.float64)
    x = sp.csr_matrix(
        (np.ones(us.members.shape[0], dtype=np.float64), us.members, us.indptr),
        shape=(n_unique, int(us.members.max()) + 1),
    )
    xt = x.T.tocsr()
    out = np.empty(n_unique, dtype=np.float64)
    for start in range(0, n_unique, block):
        stop = min(start + block, n_unique)
        inter = (x[start:stop] @ xt).tocoo()  # only pairs that share a cluster
        t = inter.data
        union = sizes[start + inter.row] + sizes[inter.col] - t
        vals = (t / union) * counts[inter.col]
        out[start:stop] = np.bincount(inter.row, weights=vals, minlength=stop - start)
    return out - 1.0  # the episode itself (Jaccard 1 with its own set)


def jaccard_concentration(sets: ClusterSets, *, method: str = "auto") -> float:
    """J: median over episodes of the mean Jaccard similarity to every OTHER episode.

    ``method``: ``"subsets"`` (shared-subset counting with binomial inversion),
    ``"sparse"`` (sparse products over unique sets, O(pairs sharing a cluster)), or
    ``"auto"``: subsets, switching to sparse when the subset enumeration would cost more
    than the sparse products (very large, heavily overlapping sets). All are exact. J of a
    single episode is defined as 0 (there is no other episode).
    """
    if method not in ("auto", "subsets", "sparse"):
        raise ConfigError(f"method must be 'auto', 'subsets' or 'sparse', got {method!r}")
    n = len(sets)
    if n < 2:
        return 0.0
    if int(sets.sizes.min()) < 1:
        raise ConfigError("every episode must cover at least one cluster (empty set found)")
    us = _unique_sets(sets)
    if method == "subsets":
        other = _other_sums_subsets(us)
    elif method == "sparse":
        other = _other_sums_sparse(us)
    else:
        budget = max(4 * _pair_cost(us), AUTO_MIN_SUBSET_ROWS)
        try:
            other = _other_sums_subsets(us, max_rows=budget)
        except _TooManySubsets:
            logger.info("large overlapping cluster sets: computing J with sparse products")
            other = _other_sums_sparse(us)
    per_episode = other[us.episode_set] / (n - 1)
    return float(np.median(per_episode))

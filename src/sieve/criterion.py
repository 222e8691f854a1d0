"""The paper's K-selection criterion: Jaccard concentration J, cluster reach R, score.

For a clustering of the segments of a sample of episodes, every episode i becomes the
SET C_i of cluster ids its segments fall into (SPEC section 3). Then

* ``J`` = median over episodes i of ``1/(n-1) * sum_{j != i} |C_i ∩ C_j| / |C_i ∪ C_j|``,
* ``R`` = median over clusters k = 0..K-1 of the number of episodes whose set contains k
  (a cluster that no episode of the sample covers counts 0),
* ``score = (1 - J) * log(R)`` (natural log; ``-inf`` when R == 0).

Computing J pairwise costs O(n²) Jaccard evaluations (minutes at 50K episodes). The
fast path here is exact and avoids pairs altogether:

1. group identical sets (U unique sets, each with a count);
2. for every subset T of every unique set, count M(T, s) = how many episodes of size s
   have a set containing T (sets are small, so 2^|C| subsets each);
3. summing M(T, s) over the u-subsets T of C_i gives
   ``G_i(u, s) = sum_{j: |C_j| = s} binom(|C_i ∩ C_j|, u)``; a binomial (Möbius)
   inversion, ``N_i(t, s) = sum_{u >= t} (-1)^(u-t) binom(u, t) G_i(u, s)``, turns that
   into the exact number of episodes of size s sharing t clusters with C_i;
4. ``sum_j Jaccard(C_i, C_j) = sum_{t,s} N_i(t, s) * t / (|C_i| + s - t)``.

All counts in steps 2-3 are integers, so only step 4 rounds. Where a set is too large
for subset enumeration, an exact sparse-matrix product over the unique sets is used
instead (memory and time O(U²) in the worst case, but exact for any input).
"""

from __future__ import annotations

import itertools
import logging
import math
from dataclasses import dataclass
from math import comb

import numpy as np
import scipy.sparse as sp

from sieve.errors import ConfigError

__all__ = [
    "MAX_SUBSET_SET_SIZE",
    "ClusterSets",
    "cluster_reach",
    "cluster_reach_pairwise",
    "cluster_sets",
    "criterion_score",
    "jaccard_concentration",
    "jaccard_concentration_pairwise",
]

logger = logging.getLogger(__name__)

#: Largest set size handled by subset enumeration (2^12 = 4096 subsets per unique set);
#: any larger set switches :func:`jaccard_concentration` to the sparse-product method.
MAX_SUBSET_SET_SIZE = 12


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
    size: int  # set size a (all sets in this group have a members)
    rows: np.ndarray  # (U_a, a) sorted members
    counts: np.ndarray  # (U_a,) episodes having exactly this set


def _unique_sets(sets: ClusterSets) -> list[_UniqueSets]:
    sizes = sets.sizes
    groups: list[_UniqueSets] = []
    for a in np.unique(sizes):
        a = int(a)
        idx = np.flatnonzero(sizes == a)
        starts = sets.indptr[idx]
        rows = sets.members[starts[:, None] + np.arange(a)[None, :]]
        inv, n_groups = _group_rows(rows)
        counts = np.bincount(inv, minlength=n_groups)
        first = np.full(n_groups, -1, dtype=np.int64)
        first[inv[::-1]] = np.arange(inv.shape[0] - 1, -1, -1)  # first occurrence
        groups.append(_UniqueSets(size=a, rows=rows[first], counts=counts))
    return groups


def _per_set_sums_subsets(groups: list[_UniqueSets]) -> list[np.ndarray]:
    """sum_j Jaccard(C_i, C_j) (j over ALL episodes, i included) per unique set."""
    size_values = sorted(g.size for g in groups)
    size_pos = {s: p for p, s in enumerate(size_values)}
    n_sizes = len(size_values)
    max_size = size_values[-1]
    size_lookup = np.array([size_pos[g.size] for g in groups], dtype=np.int64)
    # g_by_group[gi][:, u, sp] = G_i(u, size_values[sp]) for the unique sets of group gi.
    g_by_group = [np.zeros((g.rows.shape[0], g.size + 1, n_sizes), dtype=np.int64) for g in groups]
    for u in range(max_size + 1):
        # Every u-subset of every unique set: its members, owner (group, row), size, count.
        sub_rows: list[np.ndarray] = []
        sub_group: list[np.ndarray] = []
        sub_weight: list[np.ndarray] = []
        for gi, g in enumerate(groups):
            if g.size < u:
                continue
            n_rows = g.rows.shape[0]
            for combo in itertools.combinations(range(g.size), u):
                sub_rows.append(g.rows[:, list(combo)])
                sub_group.append(np.full(n_rows, gi, dtype=np.int64))
                sub_weight.append(g.counts)
        rows = np.concatenate(sub_rows, axis=0)
        group_of = np.concatenate(sub_group)
        weight = np.concatenate(sub_weight).astype(np.int64)
        t_id, n_t = _group_rows(rows)
        # M[T, sp]: episodes of size size_values[sp] whose set contains subset T.
        size_of = size_lookup[group_of]
        flat = np.bincount(
            t_id * n_sizes + size_of, weights=weight, minlength=n_t * n_sizes
        )  # integer-valued float64: exact below 2**53
        m = np.rint(flat).astype(np.int64).reshape(n_t, n_sizes)
        contrib = m[t_id]  # (n_subsets, n_sizes): added to G_owner(u, .)
        # Subsets were listed group by group, combination by combination, each over all
        # of the group's rows in order: sum the combinations of each group.
        pos = 0
        for gi, g in enumerate(groups):
            if g.size < u:
                continue
            n_rows = g.rows.shape[0]
            n_combos = comb(g.size, u)
            block = contrib[pos : pos + n_combos * n_rows].reshape(n_combos, n_rows, n_sizes)
            g_by_group[gi][:, u, :] = block.sum(axis=0)
            pos += n_combos * n_rows
    sums: list[np.ndarray] = []
    for gi, g in enumerate(groups):
        a = g.size
        big_g = g_by_group[gi]  # (U_a, a+1, n_sizes)
        # Möbius inversion: N(t, s) = sum_{u>=t} (-1)^(u-t) C(u,t) G(u, s).
        inv = np.zeros((a + 1, a + 1), dtype=np.int64)
        for t in range(a + 1):
            for u in range(t, a + 1):
                inv[t, u] = (-1) ** (u - t) * comb(u, t)
        big_n = np.einsum("tu,ius->its", inv, big_g)  # exact integers
        t_vals = np.arange(a + 1, dtype=np.float64)[:, None]
        s_vals = np.asarray(size_values, dtype=np.float64)[None, :]
        frac = t_vals / (a + s_vals - t_vals)  # union >= 1 since sizes >= 1
        sums.append(np.einsum("its,ts->i", big_n.astype(np.float64), frac))
    return sums


def _per_set_sums_sparse(groups: list[_UniqueSets], *, block: int = 4096) -> list[np.ndarray]:
    """Same sums as :func:`_per_set_sums_subsets`, by sparse intersection products."""
    all_rows = [g.rows for g in groups]
    sizes = np.concatenate([np.full(g.rows.shape[0], g.size, dtype=np.int64) for g in groups])
    counts = np.concatenate([g.counts for g in groups]).astype(np.float64)
    indptr = np.zeros(sizes.shape[0] + 1, dtype=np.int64)
    np.cumsum(sizes, out=indptr[1:])
    members = np.concatenate([r.ravel() for r in all_rows])
    n_unique = sizes.shape[0]
    n_cols = int(members.max()) + 1
    x = sp.csr_matrix(
        (np.ones(members.shape[0], dtype=np.float64), members, indptr), shape=(n_unique, n_cols)
    )
    xt = x.T.tocsc()
    out = np.empty(n_unique, dtype=np.float64)
    for start in range(0, n_unique, block):
        stop = min(start + block, n_unique)
        inter = (x[start:stop] @ xt).tocoo()  # only pairs that share a cluster
        rows = inter.row
        cols = inter.col
        t = inter.data
        union = sizes[start + rows] + sizes[cols] - t
        vals = (t / union) * counts[cols]
        out[start:stop] = np.bincount(rows, weights=vals, minlength=stop - start)
    result: list[np.ndarray] = []
    pos = 0
    for g in groups:
        result.append(out[pos : pos + g.rows.shape[0]])
        pos += g.rows.shape[0]
    return result


def jaccard_concentration(sets: ClusterSets, *, method: str = "auto") -> float:
    """J: median over episodes of the mean Jaccard similarity to every OTHER episode.

    ``method``: ``"subsets"`` (subset counting with binomial inversion, needs every set
    to have at most :data:`MAX_SUBSET_SET_SIZE` members), ``"sparse"`` (sparse
    products over unique sets), or ``"auto"`` (subsets where possible). Both are exact;
    J of a single episode is defined as 0 (there is no other episode).
    """
    if method not in ("auto", "subsets", "sparse"):
        raise ConfigError(f"method must be 'auto', 'subsets' or 'sparse', got {method!r}")
    n = len(sets)
    if n < 2:
        return 0.0
    if int(sets.sizes.min()) < 1:
        raise ConfigError("every episode must cover at least one cluster (empty set found)")
    groups = _unique_sets(sets)
    max_size = max(g.size for g in groups)
    if method == "auto":
        method = "subsets" if max_size <= MAX_SUBSET_SET_SIZE else "sparse"
        if method == "sparse":
            logger.info("an episode covers %d clusters: using the sparse J method", max_size)
    if method == "subsets" and max_size > MAX_SUBSET_SET_SIZE:
        raise ConfigError(
            f"method='subsets' handles sets of at most {MAX_SUBSET_SET_SIZE} clusters, an"
            f" episode covers {max_size}: use method='sparse' or 'auto'"
        )
    sums = _per_set_sums_subsets(groups) if method == "subsets" else _per_set_sums_sparse(groups)
    # Remove the episode itself (Jaccard 1) and average over the n - 1 others.
    per_set = np.concatenate(sums)
    counts = np.concatenate([g.counts for g in groups])
    per_episode = np.repeat((per_set - 1.0) / (n - 1), counts)
    return float(np.median(per_episode))

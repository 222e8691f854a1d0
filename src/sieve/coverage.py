"""Coverage order inside a bucket (``within="coverage"``; SIEVE+, docs/sieve_plus.md).

The paper keeps the episodes nearest the bucket's cosine medoid. That keeps the most
typical demonstrations, and with them their near-duplicates and the layouts (object and
goal positions) that most episodes share: a subset that is central, not spread out. The
coverage order instead picks, greedily, the episodes that best *represent* the whole
bucket, the facility-location objective of coreset selection (Mirzasoleiman et al.,
"Coresets for Data-efficient Training of Machine Learning Models", ICML 2020; Nemhauser
et al. 1978 for the greedy guarantee):

    F(S) = sum over clients j of  max over i in S of  (1 + cos(x_i, x_j))

Clients are the bucket's episodes (a seeded sample of at most ``max_clients`` of them in
large buckets). The first pick maximises sum_j (1 + cos) -- it is the medoid -- and every
later pick adds the episode that raises the coverage of the part of the bucket the kept
episodes represent worst. A near-duplicate of a kept episode adds almost nothing, and
neither does an outlier (it only covers itself), so the order spreads over the bucket's
modes rather than its fringe. F is monotone submodular, so the lazy greedy (re-evaluate
only the best stale bound) gives the same order as the plain greedy.

Only a bucket's first ``quota`` places decide the selection, so the greedy stops there
(and after ``max_clients`` picks, when every client could be covered by itself); the
other episodes keep their medoid order behind the picks. Episodes flagged ``last`` (the
quality guard) are neither candidates nor clients while unflagged ones remain: they come
after, in medoid order. Ties (gains equal to 10 decimals) go to the episode earlier in
medoid order, so the result is deterministic.
"""

from __future__ import annotations

import heapq
import itertools
import logging

import numpy as np

__all__ = ["MAX_CLIENTS", "coverage_ranks"]

log = logging.getLogger(__name__)

#: Buckets with more (unflagged) episodes than this are covered as seen by a seeded sample
#: of this many of them: each greedy evaluation costs ``clients x dims``.
MAX_CLIENTS = 1024
#: Candidate-by-client similarities are precomputed when they fit in this many values.
_DENSE_VALUES = 4 * 1024 * 1024
_TIE_DECIMALS = 10


def coverage_ranks(
    z: np.ndarray,
    offsets: np.ndarray,
    bucket: np.ndarray,
    rank: np.ndarray,
    bucket_budget: np.ndarray,
    *,
    last: np.ndarray | None = None,
    max_clients: int = MAX_CLIENTS,
    seed: int = 0,
) -> np.ndarray:
    """Re-rank each bucket in facility-location order (see the module docstring).

    ``z``: (n_segments, d) reduced segment features, rows ``offsets[i]:offsets[i+1]``
    for episode position i; ``bucket``, ``rank`` (the medoid rank), ``bucket_budget``:
    (N,) per episode position; ``last``: (N,) bool, episodes to take only after the
    others. Returns the new (N,) ranks (0 = kept first within the bucket).
    """
    if max_clients < 1:
        raise ValueError(f"max_clients must be >= 1, got {max_clients}")
    n = bucket.size
    flagged = np.zeros(n, dtype=bool) if last is None else np.asarray(last, dtype=bool)
    new_rank = rank.copy()
    order = np.lexsort((rank, bucket))
    starts = np.r_[0, np.flatnonzero(np.diff(bucket[order])) + 1, order.size]
    reordered = 0
    for a, b in itertools.pairwise(starts):
        members = order[a:b]  # in medoid order
        quota = int(bucket_budget[members[0]])
        if quota <= 1 or quota >= members.size:
            continue  # the medoid alone, or the whole bucket: the order does not matter
        good = members[~flagged[members]]
        pool = good if good.size else members
        if pool.size <= 1:
            continue
        picks = _greedy(
            _unit_vectors(z, offsets, pool),
            min(quota, pool.size),
            max_clients,
            np.random.default_rng([seed, int(bucket[members[0]])]),
        )
        chosen = pool[picks]
        rest = members[~np.isin(members, chosen)]
        rest = np.concatenate([rest[~flagged[rest]], rest[flagged[rest]]])
        new_rank[np.concatenate([chosen, rest])] = np.arange(members.size)
        reordered += 1
    log.debug("coverage order in %d bucket(s)", reordered)
    return new_rank


def _unit_vectors(z: np.ndarray, offsets: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Unit episode vectors (concatenated segments, float64) of the episodes ``rows``."""
    length = int(offsets[rows[0] + 1] - offsets[rows[0]])
    idx = offsets[rows][:, None] + np.arange(length)[None, :]
    x = z[idx.reshape(-1)].reshape(rows.size, -1).astype(np.float64)
    norms = np.linalg.norm(x, axis=1, keepdims=True)
    return np.divide(x, norms, out=np.zeros_like(x), where=norms > 0)


def _greedy(u: np.ndarray, picks: int, max_clients: int, rng: np.random.Generator) -> list[int]:
    """Lazy greedy facility location over candidates ``u`` (in medoid order): positions
    of the first ``picks`` (at most the number of clients) chosen."""
    m = u.shape[0]
    if m > max_clients:
        clients = u[np.sort(rng.choice(m, size=max_clients, replace=False))]
    else:
        clients = u
    c = clients.shape[0]
    picks = min(picks, c)
    dense = m * c <= _DENSE_VALUES
    sims = u @ clients.T + 1.0 if dense else None

    def row(i: int) -> np.ndarray:
        return sims[i] if sims is not None else u[i] @ clients.T + 1.0

    cover = np.zeros(c)  # best similarity (shifted to [0, 2]) of each client to a pick
    # first bounds: with nothing picked the gain is the row sum, u_i . sum(clients) + c
    first = u @ clients.sum(axis=0) + c
    heap = [(-round(float(g), _TIE_DECIMALS), i, 0) for i, g in enumerate(first)]
    heapq.heapify(heap)
    chosen: list[int] = []
    while heap and len(chosen) < picks:
        neg, i, stamp = heapq.heappop(heap)
        if stamp == len(chosen):
            if neg == 0.0:
                break  # nothing left to cover: the rest keeps its medoid order
            chosen.append(i)
            np.maximum(cover, row(i), out=cover)
            continue
        gain = float(np.maximum(row(i) - cover, 0.0).sum())
        heapq.heappush(heap, (-round(gain, _TIE_DECIMALS), i, len(chosen)))
    return chosen

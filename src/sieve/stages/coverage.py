"""Coverage order inside a bucket (``within="coverage"``; SIEVE+, docs/sieve_plus.md).

The paper keeps the episodes nearest the bucket's cosine medoid. That keeps the most
typical demonstrations, and with them their near-duplicates and the layouts (object and
goal positions) that most episodes share: a subset that is central, not spread out. The
coverage order instead picks, greedily, the episodes that best *represent* the whole
bucket, the facility-location objective of coreset selection (Mirzasoleiman et al.,
"Coresets for Data-efficient Training of Machine Learning Models", ICML 2020; Nemhauser
et al. 1978 for the greedy guarantee):

    F(S) = sum over clients j of  max over i in S of  (1 + cos(x_i, x_j))

Clients and candidates are the bucket's episodes; in a bucket larger than ``max_clients``
they are a seeded sample of that many. The first pick maximises sum_j (1 + cos): it is
the medoid. Every later pick adds the episode that most raises the coverage of the
episodes the kept ones represent worst. A near-duplicate of a kept episode adds almost
nothing, and neither does an outlier (it only covers itself), so the order spreads over
the bucket's modes rather than its fringe. F is monotone submodular, so the greedy order is within
1 - 1/e of the best subset of every size.

Only a bucket's first ``quota`` places decide the selection, so the greedy stops there
(or after ``max_clients`` picks, or once every client is covered as well as it can
be); the other episodes keep their medoid order behind the picks. Episodes flagged
``last`` (the quality guard) are neither candidates nor clients while unflagged ones
remain: they come after, in medoid order. Ties (gains equal to 10 decimals) go to the
episode earlier in medoid order, so the result is deterministic.
"""

from __future__ import annotations

import itertools
import logging

import numpy as np

from sieve.stages.within_bucket import unit_episode_vectors

__all__ = ["MAX_CLIENTS", "coverage_ranks"]

log = logging.getLogger(__name__)

#: Buckets with more (unflagged) episodes than this are covered through a seeded sample of
#: this many of them: a greedy step costs ``MAX_CLIENTS**2`` similarity values at most.
MAX_CLIENTS = 1024
_TIE_DECIMALS = 10
#: Running gains this close to the best are recomputed exactly before a pick.
_RESCORE = 1e-6
#: Buckets up to this size recompute every gain at every step (no running updates).
_PLAIN_MAX = 256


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
        rows = pool
        if pool.size > max_clients:
            rng = np.random.default_rng([seed, int(bucket[members[0]])])
            rows = pool[np.sort(rng.choice(pool.size, size=max_clients, replace=False))]
        chosen = rows[_greedy(unit_episode_vectors(z, offsets, rows), min(quota, rows.size))]
        rest = members[~np.isin(members, chosen)]
        rest = np.concatenate([rest[~flagged[rest]], rest[flagged[rest]]])
        new_rank[np.concatenate([chosen, rest])] = np.arange(members.size)
        reordered += 1
    log.debug("coverage order in %d bucket(s)", reordered)
    return new_rank


def _greedy(u: np.ndarray, picks: int) -> list[int]:
    """Greedy facility location over the unit vectors ``u`` (rows in medoid order, both
    the clients and the candidates): positions of the first ``picks`` chosen.

    In a bucket of more than ``_PLAIN_MAX`` rows every candidate's gain is kept up to
    date through the clients whose coverage a pick improves, so a step costs at most
    ``len(u)**2`` values whatever the data (a lazy greedy re-evaluates without bound on
    nearly uniform data); smaller buckets recompute every gain at each step."""
    m = u.shape[0]
    sims = u @ u.T + 1.0  # in [0, 2]
    cover = np.zeros(m)  # best similarity of each client to a pick so far
    gains = sims.sum(axis=1)  # with nothing picked, a candidate's gain is its row sum
    taken = np.zeros(m, dtype=bool)
    chosen: list[int] = []
    plain = m <= _PLAIN_MAX
    for _ in range(min(picks, m)):
        if plain:  # small bucket: every gain from scratch costs less than the updates
            rounded = np.round(np.maximum(sims - cover, 0.0).sum(axis=1), _TIE_DECIMALS)
            rounded[taken] = -1.0
            best = int(np.argmax(rounded))  # equal gains: the earlier row in medoid order
        else:
            # The running gains carry rounding from their updates; the candidates within
            # _RESCORE of the best are re-scored from scratch, so the choice (and the tie
            # rule at 10 decimals) does not depend on the order of the updates.
            score = np.where(taken, -1.0, gains)
            near = np.flatnonzero(score >= score.max() - _RESCORE)
            exact = np.maximum(sims[near] - cover, 0.0).sum(axis=1)
            gains[near] = exact
            rounded = np.round(exact, _TIE_DECIMALS)
            best = int(near[np.argmax(rounded)])
        if rounded.max() <= 0.0:
            break  # every client is covered as well as it can be
        chosen.append(best)
        taken[best] = True
        if plain:
            np.maximum(cover, sims[best], out=cover)
            continue
        # only the clients the pick covers better change every candidate's gain
        changed = np.flatnonzero(sims[best] > cover)
        block = sims[:, changed]
        gains -= np.maximum(block - cover[changed], 0.0).sum(axis=1)
        cover[changed] = sims[best, changed]
        gains += np.maximum(block - cover[changed], 0.0).sum(axis=1)
    return chosen

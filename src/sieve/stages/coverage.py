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

Where a call has many picks in large buckets and numba is installed (extra ``fast``),
the running greedy runs compiled (:mod:`sieve.stages._coverage_numba`): the same float
operations in the same order, so the same picks, without a dozen array calls per pick.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Iterator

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
#: From this many running-greedy picks in one call the compiled loop is used where numba
#: is installed (sieve.stages._coverage_numba: the same picks; about 20x faster at 1,024
#: rows); below, loading numba would cost more than it saves.
_COMPILED_MIN_PICKS = 20_000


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
    plan = list(_bucket_plan(order, starts, bucket, bucket_budget, flagged, max_clients, seed))
    compiled = _use_compiled(sum(min(q, r.size) for _, r, q in plan if r.size > _PLAIN_MAX))
    for members, rows, quota in plan:
        u = unit_episode_vectors(z, offsets, rows)
        chosen = rows[_greedy(u, min(quota, rows.size), compiled=compiled)]
        rest = members[~np.isin(members, chosen)]
        rest = np.concatenate([rest[~flagged[rest]], rest[flagged[rest]]])
        new_rank[np.concatenate([chosen, rest])] = np.arange(members.size)
    reordered = len(plan)
    log.debug("coverage order in %d bucket(s)", reordered)
    return new_rank


def _bucket_plan(
    order: np.ndarray,
    starts: np.ndarray,
    bucket: np.ndarray,
    bucket_budget: np.ndarray,
    flagged: np.ndarray,
    max_clients: int,
    seed: int,
) -> Iterator[tuple[np.ndarray, np.ndarray, int]]:
    """(members in medoid order, the rows the greedy covers, quota) of every bucket whose
    order decides the selection: more than one pick, fewer than all its episodes."""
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
        yield members, rows, quota


def _use_compiled(running_picks: int) -> bool:
    """Whether the running greedy runs compiled: numba is installed and the picks of the
    buckets above ``_PLAIN_MAX`` rows are enough (``_COMPILED_MIN_PICKS``) to repay
    loading it."""
    if running_picks < _COMPILED_MIN_PICKS:
        return False
    from sieve.stages.allocation import numba_available

    return numba_available()


def _greedy(u: np.ndarray, picks: int, *, compiled: bool = False) -> list[int]:
    """Greedy facility location over the unit vectors ``u`` (rows in medoid order, both
    the clients and the candidates): positions of the first ``picks`` chosen.

    In a bucket of more than ``_PLAIN_MAX`` rows every candidate's gain is kept up to
    date through the clients whose coverage a pick improves (:func:`_running_greedy`),
    so a step costs at most ``len(u)**2`` values whatever the data (a lazy greedy
    re-evaluates without bound on nearly uniform data); smaller buckets recompute every
    gain at each step."""
    m = u.shape[0]
    sims = u @ u.T + 1.0  # in [0, 2]
    if m > _PLAIN_MAX and compiled:
        from sieve.stages._coverage_numba import running_greedy

        sims_t = np.ascontiguousarray(sims.T)
        picked: list[int] = running_greedy(sims, sims_t, picks, _RESCORE).tolist()
        return picked
    if m > _PLAIN_MAX:
        return _running_greedy(sims, picks)
    cover = np.zeros(m)  # best similarity of each client to a pick so far
    taken = np.zeros(m, dtype=bool)
    chosen: list[int] = []
    for _ in range(min(picks, m)):  # every gain from scratch costs less than the updates
        rounded = np.round(np.maximum(sims - cover, 0.0).sum(axis=1), _TIE_DECIMALS)
        rounded[taken] = -1.0
        best = int(np.argmax(rounded))  # equal gains: the earlier row in medoid order
        if rounded.max() <= 0.0:
            break  # every client is covered as well as it can be
        chosen.append(best)
        taken[best] = True
        np.maximum(cover, sims[best], out=cover)
    return chosen


#: A pick that improves at most this many clients' coverage updates the running gains
#: from rows of the transposed similarities (contiguous) instead of its columns: numpy
#: adds a row of fewer than 8 values one after the other, as it adds rows, so the
#: gains are the same bits (from 8 on it adds a row's values pairwise).
_ROW_UPDATE_MAX = 7


def _running_greedy(sims: np.ndarray, picks: int) -> list[int]:
    """:func:`_greedy` with running gains over the (m, m) similarities ``sims``.

    The running gains carry rounding from their updates; the candidates within
    _RESCORE of the best are re-scored from scratch, so the choice (and the tie rule at
    10 decimals) does not depend on the order of the updates. A taken candidate's gain
    is -inf (it stays so through the updates), so no mask is applied per step. Each
    update gives the gains the same bits as subtracting every candidate's old
    contribution of the changed clients and adding its new one (:func:`_update_gains`)."""
    m = sims.shape[0]
    sims_t = np.ascontiguousarray(sims.T)  # column j of sims as a contiguous row
    cover = np.zeros(m)  # best similarity of each client to a pick so far
    gains = sims.sum(axis=1)  # with nothing picked, a candidate's gain is its row sum
    chosen: list[int] = []
    for _ in range(min(picks, m)):
        near = np.flatnonzero(gains >= gains.max() - _RESCORE)
        if near.size == 1:  # the usual case: one row, its sum the same bits as in a block
            best = int(near[0])
            gains[best] = np.maximum(sims[best] - cover, 0.0).sum()
            if np.round(gains[best], _TIE_DECIMALS) <= 0.0:
                break  # every client is covered as well as it can be
        else:
            exact = np.maximum(sims[near] - cover, 0.0).sum(axis=1)
            gains[near] = exact
            rounded = np.round(exact, _TIE_DECIMALS)
            top = int(np.argmax(rounded))  # equal gains: the earlier row in medoid order
            if rounded[top] <= 0.0:
                break
            best = int(near[top])
        chosen.append(best)
        _update_gains(sims, sims_t, cover, gains, best)
        gains[best] = -np.inf
    return chosen


def _update_gains(
    sims: np.ndarray, sims_t: np.ndarray, cover: np.ndarray, gains: np.ndarray, best: int
) -> None:
    """Raise ``cover`` to the pick ``best``'s similarities and update every candidate's
    running gain in place: minus its part of the coverage gap of the clients the pick
    covers better before, plus its part after (only those clients change any gain).

    With one such client j (most picks past the first few) only the candidates more
    similar to j than its old cover are touched: for every other one both parts are 0.
    With at most ``_ROW_UPDATE_MAX`` the parts are summed over contiguous rows of
    ``sims_t``, in the order a row sum of the columns of ``sims`` adds them."""
    changed = np.flatnonzero(sims[best] > cover)
    old, new = cover[changed], sims[best, changed]
    if changed.size == 1:
        row, was, now = sims_t[int(changed[0])], float(old[0]), float(new[0])
        hit = np.flatnonzero(row > was)
        part = row[hit]
        gains[hit] = (gains[hit] - (part - was)) + np.maximum(part - now, 0.0)
        cover[changed] = new
        return
    rows = sims_t[changed]  # the changed columns of sims, gathered as contiguous rows
    for level, sign in ((old, -1.0), (new, 1.0)):
        if changed.size <= _ROW_UPDATE_MAX:
            part = np.maximum(rows - level[:, None], 0.0).sum(axis=0)
        else:  # (m, changed) in C order, as the columns would be: the same pairwise sums
            gap = np.subtract(rows.T, level, order="C")
            part = np.maximum(gap, 0.0, out=gap).sum(axis=1)
        if sign < 0:
            gains -= part
        else:
            gains += part
    cover[changed] = new

"""Structural exposure allocation: how many episodes each pattern bucket keeps (SPEC 5).

The objective, for an allocation ``b`` (episodes kept per bucket)::

    F(b) = sum_c w_c log(1 + n_c(b)) + sum_e w_e log(1 + n_e(b)),
    n_t(b) = sum_l b_l m_lt   (occurrences of primitive/transition t among kept episodes)

with ``w_t = q_t / |P|`` (``weights="paper"``) or ``w_t = q_t / mean(q)`` per term type
(``weights="mean"``; the mean over the terms that occur in some pattern). Greedy: add one
episode at a time to the bucket with the largest marginal gain, never beyond its size,
until the budget is spent. Ties: the bucket with more episodes left, then the smaller
bucket (pattern) id. One rule, used by every implementation here.

Exactness. ``log(1 + n)`` is evaluated from one table of fixed-point values (units of
2^-40), built so that its first differences never increase. Every marginal gain is
``sum_t w_t * (T[n_t + m_lt] - T[n_t])`` summed in the same term order, so (a) the naive
and the lazy greedy compute bit-identical gains, and (b) a bucket's computed gain never
grows as counts grow (the integer differences of a concave table do not increase, and
rounding is monotone). (b) is exactly what the lazy (priority-queue) greedy needs to pick,
at every step, the same bucket as the naive greedy. The table deviates from ``log1p`` by
about 1e-12; :func:`exposure` reports F with the true logarithm.

Implementations:

- :func:`allocate` - lazy greedy; a compiled loop when numba is installed (extra
  ``fast``), else the same algorithm on :mod:`heapq` (``backend="python"``). Identical
  results either way.
- :func:`allocate_naive` - the reference: every step evaluates every bucket's gain.
"""

from __future__ import annotations

import heapq
import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from sieve.errors import ConfigError

if TYPE_CHECKING:
    from sieve.patterns import Patterns

__all__ = [
    "BACKENDS",
    "WEIGHTS",
    "ExposureTerms",
    "allocate",
    "allocate_naive",
    "exposure",
    "exposure_terms",
    "numba_available",
]

log = logging.getLogger(__name__)

WEIGHTS = ("paper", "mean")
BACKENDS = ("auto", "numba", "python")
_SCALE = float(2**40)
#: ``backend="auto"`` uses the pure-Python loop up to this budget (numba's start-up costs
#: about a second; the Python loop allocates ~100K episodes per second).
_AUTO_PYTHON_MAX_BUDGET = 20_000


@dataclass(eq=False)
class ExposureTerms:
    """The terms of F: a (P, T) occurrence matrix (CSR, sorted columns), weights, sizes."""

    m: sp.csr_matrix
    w: np.ndarray  # (T,) float64
    sizes: np.ndarray  # (P,) int64 bucket sizes
    kinds: np.ndarray  # (T,) "c" or "e" per column, for inspection


def exposure_terms(
    patterns: Patterns,
    *,
    weights: str = "paper",
    primitives: bool = True,
    transitions: bool = True,
) -> ExposureTerms:
    """The objective's terms for ``patterns``, after the chosen weighting and ablation."""
    if weights not in WEIGHTS:
        raise ConfigError(f"weights must be one of {WEIGHTS}, got {weights!r}")
    if not (primitives or transitions):
        raise ConfigError(
            "the exposure objective needs primitives or transitions; "
            "both ablations at once leave nothing to allocate by"
        )
    blocks: list[sp.csr_matrix] = []
    ws: list[np.ndarray] = []
    kinds: list[np.ndarray] = []
    num_p = patterns.num_patterns
    for use, m, q, kind in (
        (primitives, patterns.m_c, patterns.q_c, "c"),
        (transitions, patterns.m_e, patterns.q_e, "e"),
    ):
        if not use:
            continue
        present = q > 0
        if weights == "paper":
            w = q.astype(np.float64) / float(num_p)
        else:
            w = q.astype(np.float64) / float(q[present].mean())
        cols = np.flatnonzero(present)  # a term in no pattern never changes F
        blocks.append(m[:, cols])
        ws.append(w[cols])
        kinds.append(np.full(cols.size, kind))
    m_all = sp.hstack(blocks, format="csr").astype(np.int64)
    m_all.sort_indices()
    return ExposureTerms(
        m=m_all,
        w=np.concatenate(ws),
        sizes=patterns.bucket_sizes.astype(np.int64),
        kinds=np.concatenate(kinds),
    )


def _log_table(terms: ExposureTerms) -> np.ndarray:
    """Fixed-point ``log(1 + n)`` for n = 0..max count, with non-increasing differences."""
    # The largest count a term can reach: every episode of every bucket kept.
    totals = np.asarray(terms.m.T @ terms.sizes).reshape(-1)
    # (+ the largest single step, so gains of exhausted buckets can be evaluated too)
    top = (int(totals.max()) if totals.size else 0) + (
        int(terms.m.data.max()) if terms.m.nnz else 0
    )
    n = np.arange(top, dtype=np.float64)
    steps = np.rint(_SCALE * np.log1p(1.0 / (n + 1.0))).astype(np.int64)
    steps = np.minimum.accumulate(steps)  # enforce concavity exactly
    return np.concatenate([[0], np.cumsum(steps)]).astype(np.int64)


def _check_budget(budget: object, sizes: np.ndarray) -> int:
    if isinstance(budget, bool) or not isinstance(budget, int | np.integer):
        raise ConfigError(f"budget must be an integer number of episodes, got {budget!r}")
    total = int(sizes.sum())
    if not 0 <= int(budget) <= total:
        raise ConfigError(f"budget must be between 0 and {total} episodes, got {int(budget)}")
    return int(budget)


def numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


# ---- lazy greedy, pure Python -------------------------------------------------------------


def _lazy_python(
    indptr: np.ndarray,
    indices: np.ndarray,
    data: np.ndarray,
    w: np.ndarray,
    sizes: np.ndarray,
    budget: int,
    table: np.ndarray,
) -> np.ndarray:
    ip = indptr.tolist()
    ix = indices.tolist()
    dt = data.tolist()
    ww = w.tolist()
    tab = table.tolist()
    counts = [0] * len(ww)
    rem = sizes.tolist()
    num_p = len(rem)
    alloc = [0] * num_p

    def gain(bucket: int) -> float:
        acc = 0.0
        for j in range(ip[bucket], ip[bucket + 1]):
            t = ix[j]
            c = counts[t]
            acc += ww[t] * float(tab[c + dt[j]] - tab[c])
        return acc

    # Heap keys (-gain, -episodes left, bucket): the smallest key is the greedy choice.
    heap = [(-gain(b), -rem[b], b) for b in range(num_p) if rem[b] > 0]
    heapq.heapify(heap)
    fresh = [0] * num_p  # the step at which the stored gain was computed
    step = 0
    while step < budget:
        neg_gain, _, b = heap[0]
        if fresh[b] != step:
            fresh[b] = step
            heapq.heapreplace(heap, (-gain(b), -rem[b], b))
            continue
        alloc[b] += 1
        rem[b] -= 1
        step += 1
        for j in range(ip[b], ip[b + 1]):
            counts[ix[j]] += dt[j]
        if rem[b] == 0:
            heapq.heappop(heap)
        else:  # the stored gain is now an upper bound; recomputed when it reaches the top
            heapq.heapreplace(heap, (neg_gain, -rem[b], b))
    return np.asarray(alloc, dtype=np.int64)


# ---- lazy greedy, compiled (sieve._allocation_numba, imported only when used) ----------


def _numba_kernel() -> Any:
    from sieve._allocation_numba import lazy_greedy

    return lazy_greedy


# ---- public API ---------------------------------------------------------------------------


def _terms_of(
    patterns: Patterns | ExposureTerms,
    weights: str,
    primitives: bool,
    transitions: bool,
) -> ExposureTerms:
    if isinstance(patterns, ExposureTerms):
        return patterns
    return exposure_terms(patterns, weights=weights, primitives=primitives, transitions=transitions)


def allocate(
    patterns: Patterns | ExposureTerms,
    budget: int,
    *,
    weights: str = "paper",
    primitives: bool = True,
    transitions: bool = True,
    backend: str = "auto",
) -> np.ndarray:
    """Lazy greedy allocation: ``(P,)`` int64 episodes per bucket, summing to ``budget``.

    Identical to :func:`allocate_naive`. ``backend``: ``"auto"`` (numba when installed and
    the budget is above 20,000 episodes),
    ``"numba"`` (error if missing), ``"python"``.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"backend must be one of {BACKENDS}, got {backend!r}")
    terms = _terms_of(patterns, weights, primitives, transitions)
    budget = _check_budget(budget, terms.sizes)
    table = _log_table(terms)
    m = terms.m
    args = (
        m.indptr.astype(np.int64),
        m.indices.astype(np.int64),
        m.data.astype(np.int64),
        np.ascontiguousarray(terms.w, dtype=np.float64),
        terms.sizes.astype(np.int64),
        budget,
        table,
    )
    # "auto": small budgets run faster in Python than numba takes to load its kernel.
    use_numba = backend == "numba" or (
        backend == "auto" and budget > _AUTO_PYTHON_MAX_BUDGET and numba_available()
    )
    if use_numba:
        if not numba_available():
            from sieve._deps import require

            require("numba", extra="fast", purpose="the compiled allocation (backend='numba')")
        alloc: np.ndarray = _numba_kernel()(*args)
    else:
        alloc = _lazy_python(*args)
    log.debug("allocated %d episodes over %d buckets", budget, int((alloc > 0).sum()))
    return alloc


def allocate_naive(
    patterns: Patterns | ExposureTerms,
    budget: int,
    *,
    weights: str = "paper",
    primitives: bool = True,
    transitions: bool = True,
) -> np.ndarray:
    """Reference greedy: every step evaluates every bucket's marginal gain.

    Vectorised over buckets, with each bucket's gain summed term by term in the same order
    as :func:`allocate`, so the two agree bit for bit.
    """
    terms = _terms_of(patterns, weights, primitives, transitions)
    budget = _check_budget(budget, terms.sizes)
    table = _log_table(terms)
    m = terms.m
    num_p = m.shape[0]
    row_len = np.diff(m.indptr)
    width = int(row_len.max()) if num_p else 0
    # Pad every row to the same width; padding has weight 0 and count step 0.
    col = np.arange(width)[None, :]
    valid = col < row_len[:, None]
    src = np.where(valid, m.indptr[:-1, None] + col, 0)
    idx = np.where(valid, m.indices[src], 0).astype(np.int64)
    inc = np.where(valid, m.data[src], 0).astype(np.int64)
    wt = np.where(valid, terms.w[idx], 0.0)
    counts = np.zeros(terms.w.size, dtype=np.int64)
    rem = terms.sizes.astype(np.int64).copy()
    alloc = np.zeros(num_p, dtype=np.int64)
    for _ in range(budget):
        gains = np.zeros(num_p, dtype=np.float64)
        for j in range(width):
            c = counts[idx[:, j]]
            gains += wt[:, j] * (table[c + inc[:, j]] - table[c]).astype(np.float64)
        gains[rem == 0] = -np.inf
        cand = np.flatnonzero(gains == gains.max())
        if cand.size > 1:
            cand = cand[rem[cand] == rem[cand].max()]
        b = int(cand[0])
        alloc[b] += 1
        rem[b] -= 1
        np.add.at(counts, idx[b, valid[b]], inc[b, valid[b]])
    return alloc


def exposure(
    patterns: Patterns | ExposureTerms,
    alloc: np.ndarray,
    *,
    weights: str = "paper",
    primitives: bool = True,
    transitions: bool = True,
) -> float:
    """F(b) with the true logarithm (for reporting)."""
    terms = _terms_of(patterns, weights, primitives, transitions)
    counts = np.asarray(terms.m.T @ np.asarray(alloc, dtype=np.int64)).reshape(-1)
    return float(np.dot(terms.w, np.log1p(counts.astype(np.float64))))

"""Structural exposure allocation: how many episodes each pattern bucket keeps.

The objective, for an allocation ``b`` (episodes kept per bucket)::

    F(b) = sum_c w_c log(1 + n_c(b)) + sum_e w_e log(1 + n_e(b)),
    n_t(b) = sum_l b_l m_lt   (occurrences of primitive/transition t among kept episodes)

with ``w_t = q_t / |P|`` (``weights="paper"``) or ``w_t = q_t / mean(q)`` per term type
(``weights="mean"``; the mean over the terms that occur in some pattern). Greedy: add one
episode at a time to the bucket with the largest marginal gain, never beyond its size,
until the budget is spent. Ties: the bucket with more episodes left, then the smaller
bucket (pattern) id. One rule, used by every implementation here.

Exactness. Gains are compared in integers, so that two buckets whose gains are equal are
decided by the tie rule and never by float rounding:

- ``log(1 + n)`` comes from one table of fixed-point values (units of ``2^-s``, ``s`` <= 40),
  built from the rounded logarithms of the primes: the entry for ``k`` is the sum of the
  entries of ``k``'s prime factors. Every identity between logarithms of integers
  (``log 4 = 2 log 2``, ``log 6 - log 3 = log 2``) therefore holds exactly in the table, and
  so does every equality of true gains, which is such an identity. Its first differences
  are then made non-increasing (a running minimum; a no-op for counts below ~10^5).
- the weights are replaced by integers proportional to them: ``q_t`` for paper weights
  (``|P|`` is common to all terms), ``q_t * K_kind / Q_kind`` brought to a common
  denominator for mean weights (K: terms of that kind, Q: their summed ``q``). The gain of
  bucket l, up to one positive factor shared by all buckets, is the integer
  ``sum_t W_t * (T[n_t + m_lt] - T[n_t])``.
- the scale ``2^s`` is the largest (up to ``2^40``) for which no gain can leave int64. Where
  even ``2^24`` would not fit (mean weights on very large vocabularies), the gains fall back to
  float64 ``sum_t w_t * (T[n_t + m_lt] - T[n_t])`` summed in column order, and exact ties
  may then be decided by rounding (logged at INFO).

Either way the naive and the lazy greedy compute identical gains, and a bucket's gain never
grows as counts grow (the differences of a concave table do not increase), which is what
the lazy (priority-queue) greedy needs to pick, at every step, the same bucket as the
naive greedy. The table deviates from ``log1p`` by about 1e-11; :func:`exposure` reports F
with the true logarithm.

Implementations:

- :func:`allocate` - lazy greedy; a compiled loop when numba is installed (extra
  ``fast``), else the same algorithm on :mod:`heapq` (``backend="python"``). Identical
  results either way.
- :func:`allocate_naive` - the reference: every step evaluates every bucket's gain.
"""

from __future__ import annotations

import heapq
import logging
import math
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from sieve.errors import ConfigError
from sieve.stages.configs import ALLOCATION_BACKENDS as BACKENDS
from sieve.stages.configs import WEIGHTS

if TYPE_CHECKING:
    from sieve.stages.patterns import Patterns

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

#: Fixed-point resolution of the log table: units of 2^-_SCALE_BITS (at most).
_SCALE_BITS = 40
_SCALE = float(2**_SCALE_BITS)
#: Below this resolution the integer gains are given up for float64 ones (see the docstring).
_MIN_EXACT_SCALE_BITS = 24
#: Integer gains are kept below 2^_GAIN_BITS (int64 holds 2^63; the rest is rounding slack).
_GAIN_BITS = 61
#: ``backend="auto"`` uses the pure-Python loop up to this budget. Loading the compiled
#: kernel from numba's cache costs about 0.6 s, once per process; the Python loop's speed
#: falls with the number of patterns (a 10K budget over ~5K patterns on LeRobot v2.1 20K
#: episodes: 2.0 s in Python, 0.5 s compiled, the same selection).
_AUTO_PYTHON_MAX_BUDGET = 2_000


@dataclass(eq=False)
class ExposureTerms:
    """The terms of F: a (P, T) occurrence matrix (CSR, sorted columns), weights, sizes."""

    m: sp.csr_matrix
    w: np.ndarray  # (T,) float64
    sizes: np.ndarray  # (P,) int64 bucket sizes
    kinds: np.ndarray  # (T,) "c" or "e" per column, for inspection
    #: (T,) int64 weights proportional to ``w`` (one positive factor for every term), for
    #: exact gain comparisons; None where they do not fit int64.
    w_int: np.ndarray | None = None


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
    qs: list[np.ndarray] = []
    factors: list[Fraction] = []  # w_t = q_t * factor of the term's kind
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
            factors.append(Fraction(1, num_p))
        else:
            w = q.astype(np.float64) / float(q[present].mean())
            factors.append(Fraction(int(present.sum()), int(q[present].sum())))
        cols = np.flatnonzero(present)  # a term in no pattern never changes F
        blocks.append(m[:, cols])
        ws.append(w[cols])
        qs.append(q[cols].astype(np.int64))
        kinds.append(np.full(cols.size, kind))
    m_all = sp.hstack(blocks, format="csr").astype(np.int64)
    m_all.sort_indices()
    return ExposureTerms(
        m=m_all,
        w=np.concatenate(ws),
        sizes=patterns.bucket_sizes.astype(np.int64),
        kinds=np.concatenate(kinds),
        w_int=_integer_weights(qs, factors),
    )


def _integer_weights(qs: list[np.ndarray], factors: list[Fraction]) -> np.ndarray | None:
    """Integers proportional to ``q * factor`` over every block, reduced; None if too large.

    With a common denominator L of the factors, ``q_t * factor * L`` is an integer for every
    term; dividing by the gcd of all of them keeps the numbers small (paper weights: q_t).
    """
    common = math.lcm(*(f.denominator for f in factors))
    mults = [f.numerator * (common // f.denominator) for f in factors]
    gcds = [int(np.gcd.reduce(q)) if q.size else 1 for q in qs]
    shared = math.gcd(*(m * g for m, g in zip(mults, gcds, strict=True)))
    out: list[np.ndarray] = []
    for q, mult, g in zip(qs, mults, gcds, strict=True):
        factor = mult * g // shared
        top = int(q.max()) // g if q.size else 0
        if factor * top >= 2**_GAIN_BITS:
            return None
        out.append((q // g) * np.int64(factor))
    return np.concatenate(out).astype(np.int64)


def _max_count(terms: ExposureTerms) -> int:
    """The largest count the table must cover (every episode kept, plus one more step)."""
    totals = np.asarray(terms.m.T @ terms.sizes).reshape(-1)
    # (+ the largest single step, so gains of exhausted buckets can be evaluated too)
    return (int(totals.max()) if totals.size else 0) + (
        int(terms.m.data.max()) if terms.m.nnz else 0
    )


def _prime_logs(n_max: int, scale: float) -> np.ndarray:
    """``L[k]`` = sum of ``rint(scale * log p)`` over the prime factors p of k (with
    multiplicity), for k = 0..n_max; ``L[0] = L[1] = 0``. Additive: ``L[a*b] = L[a] + L[b]``."""
    spf = np.zeros(n_max + 1, dtype=np.int64)  # smallest prime factor, 0 for primes
    for p in range(2, math.isqrt(n_max) + 1):
        if spf[p] == 0:
            multiples = spf[p * p :: p]  # a view: assigning through it fills spf
            multiples[multiples == 0] = p
    k = np.arange(n_max + 1, dtype=np.int64)
    prime = (spf == 0) & (k >= 2)
    spf[prime] = k[prime]
    log_p = np.zeros(n_max + 1, dtype=np.int64)
    log_p[prime] = np.rint(scale * np.log(k[prime].astype(np.float64))).astype(np.int64)
    out = np.zeros(n_max + 1, dtype=np.int64)
    live = np.flatnonzero(k >= 2)
    rest = k[live]
    while live.size:  # peel one prime factor per pass (at most log2(n_max) passes)
        factor = spf[rest]
        out[live] += log_p[factor]
        rest //= factor
        more = rest >= 2
        live, rest = live[more], rest[more]
    return out


def _log_table(terms: ExposureTerms, scale: float = _SCALE) -> np.ndarray:
    """Fixed-point ``log(1 + n)`` for n = 0..max count, with non-increasing differences.

    Built from prime factors (:func:`_prime_logs`), so that identities between logarithms
    of integers hold exactly; the running minimum of the differences then makes it concave
    (it changes nothing while the concavity of log outweighs the rounding, n below ~10^5).
    """
    top = _max_count(terms)
    logs = _prime_logs(top + 1, scale)[1:]  # log(1 + n), n = 0..top
    steps = np.minimum.accumulate(np.diff(logs))  # enforce concavity exactly
    return np.concatenate([[0], np.cumsum(steps)]).astype(np.int64)


def _gain_inputs(terms: ExposureTerms) -> tuple[np.ndarray, np.ndarray]:
    """The weights and the log table every greedy here computes gains with.

    Integer weights with the finest scale (up to 2^40) for which no gain leaves int64:
    a bucket's largest gain is the one at zero counts (the table is concave), at most
    ``scale * sum_t W_t log(1 + m_lt)`` plus rounding. Float weights where that scale would
    be coarser than 2^-24.
    """
    if terms.w_int is not None:
        m = terms.m
        rows = np.repeat(np.arange(m.shape[0]), np.diff(m.indptr))
        per_term = terms.w_int[m.indices].astype(np.float64) * np.log1p(m.data.astype(np.float64))
        bound = float(np.bincount(rows, weights=per_term).max()) if m.nnz else 0.0
        bits = _SCALE_BITS
        if bound > 0:
            bits = min(bits, math.floor(_GAIN_BITS - 1 - math.log2(bound)))
        if bits >= _MIN_EXACT_SCALE_BITS:
            return terms.w_int, _log_table(terms, float(2**bits))
    log.info("exposure weights too large for exact integer gains: comparing float64 gains")
    return np.ascontiguousarray(terms.w, dtype=np.float64), _log_table(terms)


def _check_budget(budget: object, sizes: np.ndarray) -> int:
    if isinstance(budget, bool) or not isinstance(budget, int | np.integer):
        raise ConfigError(f"budget must be an integer number of episodes, got {budget!r}")
    total = int(sizes.sum())
    if not 0 <= int(budget) <= total:
        raise ConfigError(f"budget must be between 0 and {total} episodes, got {int(budget)}")
    return int(budget)


def _check_start(start: np.ndarray | None, sizes: np.ndarray) -> np.ndarray:
    """Episodes already kept per bucket (zeros when None), checked against the sizes."""
    if start is None:
        return np.zeros(sizes.shape, dtype=np.int64)
    start = np.asarray(start)
    if start.shape != sizes.shape or not np.issubdtype(start.dtype, np.integer):
        raise ConfigError(
            f"start must be ({sizes.size},) integer episodes per bucket, got shape {start.shape}"
        )
    if (start < 0).any() or (start > sizes).any():
        raise ConfigError("start must keep between 0 and each bucket's size")
    return start.astype(np.int64)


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
    left: np.ndarray,
    budget: int,
    table: np.ndarray,
    counts0: np.ndarray,
) -> np.ndarray:
    """Add ``budget`` episodes to buckets with ``left`` episodes each, from term counts
    ``counts0``; returns the episodes added per bucket."""
    ip = indptr.tolist()
    ix = indices.tolist()
    dt = data.tolist()
    ww = w.tolist()
    tab = table.tolist()
    counts = counts0.tolist()
    rem = left.tolist()
    num_p = len(rem)
    alloc = [0] * num_p

    def gain(bucket: int) -> float:  # an int with integer weights: exact
        acc = 0
        for j in range(ip[bucket], ip[bucket + 1]):
            t = ix[j]
            c = counts[t]
            acc += ww[t] * (tab[c + dt[j]] - tab[c])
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


# ---- lazy greedy, compiled (sieve.stages._allocation_numba, imported only when used) ----------


def _numba_kernel() -> Any:
    from sieve.stages._allocation_numba import lazy_greedy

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
    start: np.ndarray | None = None,
) -> np.ndarray:
    """Lazy greedy allocation: ``(P,)`` int64 episodes per bucket, summing to ``budget``.

    Identical to :func:`allocate_naive`. ``backend``: ``"auto"`` (numba when installed and
    the budget is above 20,000 episodes),
    ``"numba"`` (error if missing), ``"python"``.

    ``start``: episodes already kept per bucket (at most its size). They count in the
    objective from the first step, and the greedy adds ``budget`` more; the result is the
    whole allocation (``start`` plus what was added). Continuing from the allocation of a
    smaller budget gives the allocation of the larger one.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"backend must be one of {BACKENDS}, got {backend!r}")
    terms = _terms_of(patterns, weights, primitives, transitions)
    first = _check_start(start, terms.sizes)
    budget = _check_budget(budget, terms.sizes - first)
    w, table = _gain_inputs(terms)
    m = terms.m
    args = (
        m.indptr.astype(np.int64),
        m.indices.astype(np.int64),
        m.data.astype(np.int64),
        w,
        terms.sizes.astype(np.int64) - first,
        budget,
        table,
        np.asarray(m.T @ first, dtype=np.int64).reshape(-1),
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
    alloc = alloc + first
    log.debug("allocated %d episodes over %d buckets", budget, int((alloc > 0).sum()))
    return alloc


def allocate_naive(
    patterns: Patterns | ExposureTerms,
    budget: int,
    *,
    weights: str = "paper",
    primitives: bool = True,
    transitions: bool = True,
    start: np.ndarray | None = None,
) -> np.ndarray:
    """Reference greedy: every step evaluates every bucket's marginal gain.

    Vectorised over buckets, with each bucket's gain summed term by term in the same order
    as :func:`allocate` (from the same integer weights and table), so the two agree exactly.
    ``start``: as in :func:`allocate`.
    """
    terms = _terms_of(patterns, weights, primitives, transitions)
    first = _check_start(start, terms.sizes)
    budget = _check_budget(budget, terms.sizes - first)
    w, table = _gain_inputs(terms)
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
    wt = np.where(valid, w[idx], 0).astype(w.dtype)
    counts = np.asarray(m.T @ first, dtype=np.int64).reshape(-1)
    rem = terms.sizes.astype(np.int64) - first
    alloc = first.copy()
    for _ in range(budget):
        gains = np.zeros(num_p, dtype=w.dtype)
        for j in range(width):
            c = counts[idx[:, j]]
            gains += wt[:, j] * (table[c + inc[:, j]] - table[c])
        left = rem > 0
        cand = np.flatnonzero(left & (gains == gains[left].max()))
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

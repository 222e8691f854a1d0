"""The compiled running greedy of :mod:`sieve.stages.coverage` (needs numba: extra ``fast``).

The same steps as ``sieve.stages.coverage._running_greedy`` with the same float64
arithmetic: every sum is added in the order numpy's pairwise summation adds a contiguous
row (:func:`_pairwise`), a gain is rounded as ``np.round(x, 10)`` rounds it (times 1e10,
to the nearest even integer, divided by 1e10), and no operation is reordered (numba's
default, strict IEEE arithmetic). So the picks, and their order, are those of the numpy
loop; a pick only costs a pass over the candidates instead of a dozen array calls.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["pairwise_sum", "running_greedy"]

_BLOCK = 128  # numpy's PW_BLOCKSIZE
_TIE_SCALE = 1e10  # 10 ** _TIE_DECIMALS of sieve.stages.coverage


@numba.njit(cache=True, nogil=True)
def _block(a, lo, n):  # type: ignore[no-untyped-def]
    """The sum of ``a[lo:lo + n]``, n <= 128, as numpy adds it: one after the other below
    8 values, else in 8 running sums (combined pairwise) plus the rest in order."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        j = lo + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@numba.njit(cache=True, nogil=True)
def _half(n):  # type: ignore[no-untyped-def]
    """Where numpy splits a sum of more than 128 values: half, down to a multiple of 8."""
    n2 = n // 2
    return n2 - n2 % 8


@numba.njit(cache=True, nogil=True)
def _pairwise(a, lo, n):  # type: ignore[no-untyped-def]
    """The sum of ``a[lo:lo + n]`` in numpy's pairwise order (float64 add reduce): the
    halves summed recursively and added, blocks of at most 128 by :func:`_block`. The
    recursion runs on a stack of its own (numba cannot cache a recursive function)."""
    if n <= _BLOCK:
        return _block(a, lo, n)
    depth = 2
    while (n >> depth) > 0:
        depth += 1
    f_lo = np.empty(depth, dtype=np.int64)
    f_n = np.empty(depth, dtype=np.int64)
    left_done = np.zeros(depth, dtype=np.bool_)
    left = np.empty(depth)
    top = 0
    f_lo[0], f_n[0] = lo, n
    while True:
        if f_n[top] > _BLOCK:  # descend into the left half
            left_done[top] = False
            f_lo[top + 1], f_n[top + 1] = f_lo[top], _half(f_n[top])
            top += 1
            continue
        value = _block(a, f_lo[top], f_n[top])
        while True:  # hand the value up: a left half waits for its right one
            top -= 1
            if top < 0:
                return value
            if not left_done[top]:
                left[top], left_done[top] = value, True
                n2 = _half(f_n[top])
                f_lo[top + 1], f_n[top + 1] = f_lo[top] + n2, f_n[top] - n2
                top += 1
                break
            value = left[top] + value


@numba.njit(cache=True, nogil=True)
def pairwise_sum(a):  # type: ignore[no-untyped-def]
    """``a.sum()`` of a contiguous float64 vector, in numpy's order (for the tests)."""
    return 0.0 + _pairwise(a, 0, a.shape[0])


@numba.njit(cache=True, nogil=True)
def _gap_sum(sims, k, cover, buf):  # type: ignore[no-untyped-def]
    """``np.maximum(sims[k] - cover, 0.0).sum()``."""
    m = cover.shape[0]
    for j in range(m):
        buf[j] = max(sims[k, j] - cover[j], 0.0)
    return 0.0 + _pairwise(buf, 0, m)


@numba.njit(cache=True, nogil=True)
def _rounded(x):  # type: ignore[no-untyped-def]
    return np.rint(x * _TIE_SCALE) / _TIE_SCALE


@numba.njit(cache=True, nogil=True)
def _update(sims, sims_t, changed, c, old, new, gains, buf):  # type: ignore[no-untyped-def]
    """Every candidate's gain minus its gap sum over the changed clients at the ``old``
    cover, plus the one at the ``new`` cover (each summed in the clients' order). A few
    changed clients are read as rows of ``sims_t`` (a stream each), many as each
    candidate's own row of ``sims`` (one row in cache): the same values."""
    m = gains.shape[0]
    if c == 1:  # only the candidates more similar to the client than its old cover move
        j, was, now = changed[0], old[0], new[0]
        for i in range(m):
            s = sims_t[j, i]
            if s > was:
                gains[i] = (gains[i] - (s - was)) + max(s - now, 0.0)
        return
    for i in range(m):
        if c < 8:
            for t in range(c):
                buf[t] = max(sims_t[changed[t], i] - old[t], 0.0)
            part_old = 0.0 + _pairwise(buf, 0, c)
            for t in range(c):
                buf[t] = max(sims_t[changed[t], i] - new[t], 0.0)
        else:
            for t in range(c):
                buf[t] = max(sims[i, changed[t]] - old[t], 0.0)
            part_old = 0.0 + _pairwise(buf, 0, c)
            for t in range(c):
                buf[t] = max(sims[i, changed[t]] - new[t], 0.0)
        part_new = 0.0 + _pairwise(buf, 0, c)
        gains[i] = (gains[i] - part_old) + part_new


@numba.njit(cache=True, nogil=True)
def _choose(sims, gains, cover, rescore, buf):  # type: ignore[no-untyped-def]
    """The next pick (-1: every client is covered as well as it can be): the candidates
    within ``rescore`` of the best running gain re-scored exactly, the highest rounded
    gain first, equal ones by position."""
    m = gains.shape[0]
    top = -np.inf
    for i in range(m):
        if gains[i] > top:
            top = gains[i]
    floor = top - rescore
    best, best_rounded = -1, -np.inf
    for i in range(m):
        if gains[i] >= floor:
            exact = _gap_sum(sims, i, cover, buf)
            gains[i] = exact
            r = _rounded(exact)
            if best < 0 or r > best_rounded:
                best, best_rounded = i, r
    if best_rounded <= 0.0:
        return -1
    return best


@numba.njit(cache=True, nogil=True)
def running_greedy(sims, sims_t, picks, rescore):  # type: ignore[no-untyped-def]
    """The positions of the first ``picks`` picks over the (m, m) similarities ``sims``
    (``sims_t``: their transpose, C-contiguous)."""
    m = sims.shape[0]
    cover = np.zeros(m)
    gains = np.empty(m)
    for i in range(m):
        gains[i] = 0.0 + _pairwise(sims[i], 0, m)
    buf = np.empty(m)
    changed = np.empty(m, dtype=np.int64)
    old = np.empty(m)
    new = np.empty(m)
    chosen = np.empty(min(picks, m), dtype=np.int64)
    count = 0
    for _ in range(min(picks, m)):
        best = _choose(sims, gains, cover, rescore, buf)
        if best < 0:
            break
        chosen[count] = best
        count += 1
        c = 0
        for j in range(m):
            if sims[best, j] > cover[j]:
                changed[c] = j
                old[c] = cover[j]
                new[c] = sims[best, j]
                c += 1
        _update(sims, sims_t, changed, c, old, new, gains, buf)
        for t in range(c):
            cover[changed[t]] = new[t]
        gains[best] = -np.inf
    return chosen[:count]

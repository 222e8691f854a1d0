"""The compiled lazy greedy of :mod:`sieve.stages.allocation` (needs numba: extra ``fast``).

Same algorithm, tie rule and gain arithmetic as ``sieve.stages.allocation._lazy_python``: a binary
heap over buckets keyed by (stored gain desc, episodes left desc, bucket id asc); a popped
bucket whose gain was computed before the last accepted step is re-evaluated and sifted
down; one whose gain is current is the greedy choice.

Generic over the weights' dtype: with int64 weights (the usual case) gains are exact
integers, with float64 weights they are float sums in column order, as in Python.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["lazy_greedy"]


@numba.njit(cache=True, nogil=True)
def _before(ga, ra, a, gb, rb, b):  # type: ignore[no-untyped-def]
    if ga != gb:
        return ga > gb
    if ra != rb:
        return ra > rb
    return a < b


@numba.njit(cache=True, nogil=True)
def _sift_down(heap, size, pos, hg, hr):  # type: ignore[no-untyped-def]
    item = heap[pos]
    while True:
        child = 2 * pos + 1
        if child >= size:
            break
        other = child + 1
        if other < size:
            o, c = heap[other], heap[child]
            if _before(hg[o], hr[o], o, hg[c], hr[c], c):
                child = other
        c = heap[child]
        if _before(hg[c], hr[c], c, hg[item], hr[item], item):
            heap[pos] = c
            pos = child
        else:
            break
    heap[pos] = item


@numba.njit(cache=True, nogil=True)
def _gain(b, indptr, indices, data, w, counts, table, zero):  # type: ignore[no-untyped-def]
    acc = zero
    for j in range(indptr[b], indptr[b + 1]):
        t = indices[j]
        c = counts[t]
        acc += w[t] * (table[c + data[j]] - table[c])
    return acc


@numba.njit(cache=True, nogil=True)
def lazy_greedy(indptr, indices, data, w, left, budget, table, counts0):  # type: ignore[no-untyped-def]
    num_p = left.shape[0]
    counts = counts0.copy()
    rem = left.copy()
    alloc = np.zeros(num_p, dtype=np.int64)
    hg = np.zeros(num_p, dtype=w.dtype)  # stored gain per bucket (int64 or float64)
    zero = np.zeros(1, dtype=w.dtype)[0]
    hr = np.zeros(num_p, dtype=np.int64)  # stored episodes-left per bucket
    fresh = np.zeros(num_p, dtype=np.int64)  # step at which the stored gain was computed
    heap = np.empty(num_p, dtype=np.int64)
    size = 0
    for b in range(num_p):
        if rem[b] > 0:
            hg[b] = _gain(b, indptr, indices, data, w, counts, table, zero)
            hr[b] = rem[b]
            heap[size] = b
            size += 1
    for pos in range(size // 2 - 1, -1, -1):
        _sift_down(heap, size, pos, hg, hr)
    step = 0
    while step < budget:
        b = heap[0]
        if fresh[b] != step:
            fresh[b] = step
            hg[b] = _gain(b, indptr, indices, data, w, counts, table, zero)
            _sift_down(heap, size, 0, hg, hr)
            continue
        alloc[b] += 1
        rem[b] -= 1
        step += 1
        for j in range(indptr[b], indptr[b + 1]):
            counts[indices[j]] += data[j]
        if rem[b] == 0:
            size -= 1
            heap[0] = heap[size]
        else:
            hr[b] = rem[b]
        if size > 0:
            _sift_down(heap, size, 0, hg, hr)
    return alloc

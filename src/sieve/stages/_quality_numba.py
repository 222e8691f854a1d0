"""The compiled block arithmetic of :mod:`sieve.stages.episode_quality` (needs numba:
extra ``fast``).

The same float64 operations as the numpy code of that module, in the same order, without
its temporary arrays (at a million episodes of 50 frames each pass makes a handful of
350M-value arrays): each action is converted to float64 and divided by its dimension's
spread as numpy does it, each column sum over the rows of a block adds the rows one after
the other (numpy's order for a reduction along the first axis of a C-contiguous matrix of
two or more columns), and each episode's sum of squared second differences is added in
numpy's pairwise order for a contiguous run (:func:`sieve.stages._coverage_numba._pairwise`).
Numba keeps strict IEEE arithmetic (no fastmath), so every value is bit for bit the numpy
one; the tests compare the two on written datasets.
"""

from __future__ import annotations

import numba
import numpy as np

from sieve.stages._coverage_numba import _pairwise

__all__ = ["column_moments", "roughness_sums"]


@numba.njit(cache=True, nogil=True)
def column_moments(actions):  # type: ignore[no-untyped-def]
    """``(rows.mean(axis=0), ((rows - mean) ** 2).sum(axis=0))`` of
    ``rows = actions.astype(float64)``, for a (rows, dims) matrix of two or more dims."""
    rows, dims = actions.shape
    total = np.zeros(dims)
    for d in range(dims):
        total[d] = np.float64(actions[0, d])
    for r in range(1, rows):
        for d in range(dims):
            total[d] += np.float64(actions[r, d])
    mean = total / rows
    m2 = np.zeros(dims)
    for d in range(dims):
        dev = np.float64(actions[0, d]) - mean[d]
        m2[d] = dev * dev
    for r in range(1, rows):
        for d in range(dims):
            dev = np.float64(actions[r, d]) - mean[d]
            m2[d] += dev * dev
    return mean, m2


@numba.njit(cache=True, nogil=True)
def roughness_sums(actions, offsets, scale, rough):  # type: ignore[no-untyped-def]
    """For each episode of the block longer than two frames, ``rough[e]``: the mean of
    the squared second differences of ``actions / scale`` over its frames and dims (the
    values of ``np.diff(a / scale, n=2, axis=0) ** 2`` in row order, summed pairwise)."""
    dims = actions.shape[1]
    longest = 0
    for e in range(offsets.shape[0] - 1):
        longest = max(longest, offsets[e + 1] - offsets[e])
    scaled = np.empty((max(longest, 0), dims))
    buf = np.empty(max(longest - 2, 0) * dims)
    for e in range(offsets.shape[0] - 1):
        lo = offsets[e]
        length = offsets[e + 1] - lo
        if length <= 2:
            continue
        for t in range(length):
            for d in range(dims):
                scaled[t, d] = np.float64(actions[lo + t, d]) / scale[d]
        p = 0
        for t in range(length - 2):
            for d in range(dims):
                x = (scaled[t + 2, d] - scaled[t + 1, d]) - (scaled[t + 1, d] - scaled[t, d])
                buf[p] = x * x
                p += 1
        rough[e] = (0.0 + _pairwise(buf, 0, p)) / p

"""Reductions over many runs of different lengths at once, bit for bit as one at a time.

The proprio encoder and the quality stage reduce every episode of a block (a mean, a sum,
a running sum). A Python loop over a million episodes costs more than the arithmetic, and
one ``np.add.reduceat`` over the block sums in another order (so the last bits differ from
the per-episode values that earlier versions, and the tests, compute). Instead the runs of
one length are stacked as the rows of a matrix and reduced along the rows: numpy sums each
row of a C-contiguous matrix exactly as it sums that row on its own, so each result equals
the 1-D reduction of its run.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

__all__ = ["positions_by_value", "run_sums"]


def positions_by_value(values: np.ndarray) -> Iterator[tuple[int, np.ndarray]]:
    """``(v, positions of the entries equal to v)`` for each distinct value ``v`` of the
    integer array ``values``, smallest first (positions in increasing order)."""
    order = np.argsort(values, kind="stable")
    for idx in np.split(order, np.flatnonzero(np.diff(values[order])) + 1):
        if idx.size:
            yield int(values[idx[0]]), idx


def run_sums(flat: np.ndarray, starts: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """``flat[starts[k] : starts[k] + sizes[k]].sum()`` for every k, bit for bit."""
    sums = np.empty(starts.size)
    for size, idx in positions_by_value(sizes):
        sums[idx] = flat[starts[idx][:, None] + np.arange(size)].sum(axis=1)
    return sums

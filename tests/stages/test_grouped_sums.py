"""Grouped reductions equal the reduction of each run on its own, to the last bit."""

from __future__ import annotations

import numpy as np

from sieve.stages.grouped_sums import positions_by_value, run_sums


def test_positions_by_value_groups_every_position_once() -> None:
    values = np.array([3, 1, 3, 0, 1, 3])
    groups = list(positions_by_value(values))
    assert [v for v, _ in groups] == [0, 1, 3]
    assert [idx.tolist() for _, idx in groups] == [[3], [1, 4], [0, 2, 5]]


def test_run_sums_are_those_of_each_run_alone() -> None:
    rng = np.random.default_rng(0)
    flat = rng.normal(size=5000) * 10.0 ** rng.integers(-6, 6, size=5000)
    sizes = rng.integers(0, 60, size=120)
    starts = rng.integers(0, 5000 - 60, size=120)
    got = run_sums(flat, starts, sizes)
    want = np.array([flat[s : s + n].sum() for s, n in zip(starts, sizes, strict=True)])
    assert np.array_equal(got, want)  # bit for bit, not approximately
    assert got[sizes == 0].tolist() == [0.0] * int((sizes == 0).sum())

"""Exposure allocation: the lazy greedy equals the naive greedy, exactly, on many inputs."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sieve.stages.allocation as allocation
from sieve.errors import ConfigError, MissingDependencyError
from sieve.stages.allocation import _log_table, allocate, allocate_naive, exposure, exposure_terms
from sieve.stages.patterns import build_patterns

ABLATIONS = [
    {},
    {"weights": "mean"},
    {"transitions": False},
    {"primitives": False},
    {"weights": "mean", "primitives": False},
]


def patterns_from(buckets: list[tuple[tuple[int, ...], int]]):
    """Patterns of a pool holding ``size`` episodes of each ``pattern``."""
    labels: list[int] = []
    lengths: list[int] = []
    for pattern, size in buckets:
        for _ in range(size):
            labels.extend(pattern)
            lengths.append(len(pattern))
    offsets = np.r_[0, np.cumsum(lengths)].astype(np.int64)
    return build_patterns(np.asarray(labels, dtype=np.int64), offsets, np.arange(len(lengths)))


# Small alphabets and short patterns make equal gains (ties) frequent.
pattern_sets = st.integers(1, 4).flatmap(
    lambda k: st.dictionaries(
        st.lists(st.integers(0, k - 1), min_size=1, max_size=4).map(tuple),
        st.integers(1, 6),
        min_size=1,
        max_size=12,
    )
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pattern_sets, st.data())
def test_lazy_equals_naive_exactly(buckets, data):
    pats = patterns_from(sorted(buckets.items()))
    total = int(pats.bucket_sizes.sum())
    budget = data.draw(st.integers(0, total))
    options = data.draw(st.sampled_from(ABLATIONS))
    naive = allocate_naive(pats, budget, **options)
    for backend in ("python", "numba"):
        lazy = allocate(pats, budget, backend=backend, **options)
        np.testing.assert_array_equal(lazy, naive, err_msg=f"backend={backend} {options}")
    assert naive.sum() == budget  # spends exactly the budget
    assert np.all(naive >= 0)
    assert np.all(naive <= pats.bucket_sizes)  # never beyond a bucket


@settings(max_examples=60, deadline=None)
@given(pattern_sets, st.data())
def test_monotone_in_budget(buckets, data):
    pats = patterns_from(sorted(buckets.items()))
    total = int(pats.bucket_sizes.sum())
    b1 = data.draw(st.integers(0, total))
    b2 = data.draw(st.integers(b1, total))
    a1 = allocate(pats, b1, backend="python")
    a2 = allocate(pats, b2, backend="python")
    assert np.all(a1 <= a2)
    np.testing.assert_array_equal(allocate(pats, total, backend="python"), pats.bucket_sizes)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pattern_sets, st.data())
def test_a_warm_start_continues_the_greedy(buckets, data):
    pats = patterns_from(sorted(buckets.items()))
    total = int(pats.bucket_sizes.sum())
    b1 = data.draw(st.integers(0, total))
    b2 = data.draw(st.integers(b1, total))
    options = data.draw(st.sampled_from(ABLATIONS))
    first = allocate(pats, b1, backend="python", **options)
    whole = allocate(pats, b2, backend="python", **options)
    for backend in ("python", "numba"):
        continued = allocate(pats, b2 - b1, backend=backend, start=first, **options)
        np.testing.assert_array_equal(continued, whole, err_msg=f"backend={backend}")
    np.testing.assert_array_equal(allocate_naive(pats, b2 - b1, start=first, **options), whole)
    # from any start (not one the greedy would reach), lazy and naive still agree
    start = np.array([data.draw(st.integers(0, int(n))) for n in pats.bucket_sizes])
    more = data.draw(st.integers(0, total - int(start.sum())))
    naive = allocate_naive(pats, more, start=start, **options)
    np.testing.assert_array_equal(allocate(pats, more, start=start, **options), naive)
    assert naive.sum() == start.sum() + more
    assert np.all(naive >= start)
    assert np.all(naive <= pats.bucket_sizes)


def test_a_bad_start_is_refused():
    pats = patterns_from([((0,), 3), ((1,), 2)])
    with pytest.raises(ConfigError, match="between 0 and each bucket's size"):
        allocate(pats, 1, start=np.array([4, 0]))
    with pytest.raises(ConfigError, match="integer episodes per bucket"):
        allocate(pats, 1, start=np.array([1.0, 0.0]))
    with pytest.raises(ConfigError, match="budget must be between 0 and 2"):
        allocate(pats, 3, start=np.array([3, 0]))


def test_larger_random_pools_agree_across_implementations():
    rng = np.random.default_rng(7)
    for _ in range(5):
        k = int(rng.integers(3, 12))
        buckets = {
            tuple(int(v) for v in rng.integers(0, k, size=rng.integers(1, 6))): int(
                rng.integers(1, 80)
            )
            for _ in range(60)
        }
        pats = patterns_from(sorted(buckets.items()))
        budget = int(rng.integers(1, pats.bucket_sizes.sum()))
        naive = allocate_naive(pats, budget)
        np.testing.assert_array_equal(allocate(pats, budget, backend="numba"), naive)
        np.testing.assert_array_equal(allocate(pats, budget, backend="python"), naive)


def test_tie_rule_more_episodes_left_then_smaller_pattern():
    # [0] and [1] are symmetric: the first pick is a tie on gain.
    pats = patterns_from([((0,), 5), ((1,), 1)])
    # tie -> the bucket with more episodes left ([0], 5 left); then [1]'s first episode
    # gains log 2 per term, more than [0]'s second (log 3 - log 2).
    np.testing.assert_array_equal(allocate(pats, 1), [1, 0])
    np.testing.assert_array_equal(allocate(pats, 2), [1, 1])
    # equal sizes: the smaller pattern id wins the tie
    pats = patterns_from([((0,), 3), ((1,), 3)])
    np.testing.assert_array_equal(allocate(pats, 1), [1, 0])
    np.testing.assert_array_equal(allocate(pats, 3), [2, 1])
    np.testing.assert_array_equal(allocate_naive(pats, 3), [2, 1])


def test_gains_follow_the_objective():
    # Pattern (0, 1) covers two primitives and a transition; (0,) one primitive and (0->END).
    # With paper weights q/|P|: w_0 = 1, w_1 = 1/2, w_(0->1) = 1/2, w_(0->END) = 1/2.
    pats = patterns_from([((0,), 10), ((0, 1), 10)])
    np.testing.assert_array_equal(allocate(pats, 1), [0, 1])  # 2 log2 > 1.5 log2
    b = np.array([3, 4])
    n0, n1, n01, n0end = 7, 4, 4, 3
    expected = np.log1p(n0) + 0.5 * np.log1p(n1) + 0.5 * np.log1p(n01) + 0.5 * np.log1p(n0end)
    assert exposure(pats, b) == pytest.approx(expected, rel=1e-12)
    # no-transitions drops the e-terms, no-primitives the c-terms
    assert exposure(pats, b, transitions=False) == pytest.approx(
        np.log1p(n0) + 0.5 * np.log1p(n1), rel=1e-12
    )
    assert exposure(pats, b, primitives=False) == pytest.approx(
        0.5 * np.log1p(n01) + 0.5 * np.log1p(n0end), rel=1e-12
    )
    # mean weights: q / mean(q) per term type: primitives q = (2, 1) -> (4/3, 2/3)
    terms = exposure_terms(pats, weights="mean")
    np.testing.assert_allclose(terms.w[terms.kinds == "c"], [4 / 3, 2 / 3])
    np.testing.assert_allclose(terms.w[terms.kinds == "e"], [1.0, 1.0])


def _greedy_true_log(pats, budget, *, primitives=True, transitions=True):
    """An independent greedy with the plain float logarithm and explicit F differences."""
    blocks, weights = [], []
    if primitives:
        blocks.append(pats.m_c.toarray())
        weights.append(pats.q_c / pats.num_patterns)
    if transitions:
        blocks.append(pats.m_e.toarray())
        weights.append(pats.q_e / pats.num_patterns)
    m, w = np.hstack(blocks).astype(float), np.concatenate(weights)
    b = np.zeros(pats.num_patterns, dtype=np.int64)

    def f(alloc):
        return float(w @ np.log1p(alloc @ m))

    for _ in range(budget):
        gains = [
            f(b + np.eye(len(b), dtype=np.int64)[i]) - f(b) if b[i] < pats.bucket_sizes[i] else -1
            for i in range(len(b))
        ]
        b[int(np.argmax(gains))] += 1
    return b


def test_ablations_follow_their_objectives():
    # (3, 3, 3, 3) repeats one primitive: three self-transitions but a single primitive;
    # (0, 1, 2) has three primitives and two transitions; (4,) one of each.
    pats = patterns_from([((0, 1, 2), 23), ((3, 3, 3, 3), 19), ((4,), 17)])
    results = {}
    for name, opts in {
        "full": {},
        "no-transitions": {"transitions": False},
        "no-primitives": {"primitives": False},
    }.items():
        got = allocate(pats, 21, **opts)
        np.testing.assert_array_equal(got, _greedy_true_log(pats, 21, **opts), err_msg=name)
        results[name] = tuple(got.tolist())
    assert len(set(results.values())) == 3  # each objective allocates differently here


def test_log_table_is_concave_and_close_to_log1p():
    pats = patterns_from([((0, 0, 0), 500), ((1,), 400)])
    table = _log_table(exposure_terms(pats))
    steps = np.diff(table)
    assert np.all(steps > 0)
    assert np.all(np.diff(steps) <= 0)
    n = np.arange(table.size)
    np.testing.assert_allclose(table / 2.0**40, np.log1p(n), atol=1e-9)


def test_python_fallback_when_numba_is_missing(monkeypatch):
    pats = patterns_from([((0, 1), 30), ((1,), 20), ((2, 0), 25)])
    with_numba = allocate(pats, 50, backend="numba")
    monkeypatch.setitem(sys.modules, "numba", None)  # import numba -> ImportError
    monkeypatch.delitem(sys.modules, "sieve.stages._allocation_numba", raising=False)
    assert not allocation.numba_available()
    monkeypatch.setattr(allocation, "_AUTO_PYTHON_MAX_BUDGET", 0)  # auto would pick numba
    np.testing.assert_array_equal(allocate(pats, 50), with_numba)
    with pytest.raises(MissingDependencyError, match=r"numba is required .*sieve-vla\[fast\]"):
        allocate(pats, 50, backend="numba")


@pytest.mark.parametrize(
    ("budget", "match"),
    [
        (-1, r"budget must be between 0 and 6 episodes, got -1"),
        (7, r"budget must be between 0 and 6 episodes, got 7"),
        (0.5, r"budget must be an integer number of episodes"),
        (True, r"budget must be an integer number of episodes"),
    ],
)
def test_bad_budget(budget, match):
    pats = patterns_from([((0,), 3), ((1,), 3)])
    with pytest.raises(ConfigError, match=match):
        allocate(pats, budget)


def test_bad_options():
    pats = patterns_from([((0,), 3)])
    with pytest.raises(ConfigError, match=r"weights must be one of \('paper', 'mean'\)"):
        allocate(pats, 1, weights="uniform")
    with pytest.raises(ConfigError, match=r"both ablations at once"):
        allocate(pats, 1, primitives=False, transitions=False)
    with pytest.raises(ConfigError, match=r"backend must be one of"):
        allocate(pats, 1, backend="cuda")


def test_auto_compiles_a_budget_of_thousands(monkeypatch):
    """Loading the compiled kernel costs well under a second once per process, while the
    Python loop slows with the number of patterns: a budget of 5,000 runs compiled (it ran
    in Python up to 20,000 before), with the same allocation."""
    assert allocation.numba_available()  # the test extras install numba
    pats = patterns_from([((i % 7, i % 5, i % 3), 40 + i % 9) for i in range(300)])
    kernels = []
    kernel = allocation._numba_kernel

    def counted():
        kernels.append(1)
        return kernel()

    monkeypatch.setattr(allocation, "_numba_kernel", counted)
    got = allocate(pats, 5_000)
    assert kernels == [1]
    np.testing.assert_array_equal(got, allocate(pats, 5_000, backend="python"))
    allocate(pats, 500)  # a small budget still runs in Python
    assert kernels == [1]

"""The fast J and R equal their pairwise definitions (docs/method.md, section 3)."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sieve.stages.criterion as criterion
from sieve.errors import ConfigError
from sieve.stages.criterion import (
    cluster_reach,
    cluster_reach_pairwise,
    cluster_sets,
    criterion_score,
    jaccard_concentration,
    jaccard_concentration_pairwise,
)


def _labels_from_sets(sets: list[frozenset[int]], rng: np.random.Generator):
    """Segment labels + episode ids realising ``sets`` (repeats, shuffled segment order)."""
    labels, episodes = [], []
    for ep, s in enumerate(sets):
        members = sorted(s)
        extra = rng.choice(members, size=int(rng.integers(0, 3)))  # repeated clusters
        for c in [*members, *extra.tolist()]:
            labels.append(c)
            episodes.append(10 * ep + 3)  # arbitrary, non-contiguous ids
    perm = rng.permutation(len(labels))
    return np.asarray(labels, np.int64)[perm], np.asarray(episodes, np.int64)[perm]


set_lists = st.integers(1, 9).flatmap(
    lambda k: st.tuples(
        st.just(k),
        st.lists(
            st.frozensets(st.integers(0, k - 1), min_size=1, max_size=min(k, 5)),
            min_size=1,
            max_size=40,
        ),
    )
)


@settings(max_examples=150, deadline=None)
@given(set_lists, st.integers(0, 2**32 - 1))
def test_fast_j_and_r_equal_pairwise(case, seed):
    k, sets = case
    labels, episodes = _labels_from_sets(sets, np.random.default_rng(seed))
    cs = cluster_sets(labels, episodes)
    assert cs.as_frozensets() == sets  # episodes come back sorted by id = list order
    want_j = jaccard_concentration_pairwise(sets)
    assert jaccard_concentration(cs) == pytest.approx(want_j, abs=1e-12)
    assert jaccard_concentration(cs, method="subsets") == pytest.approx(want_j, abs=1e-12)
    assert jaccard_concentration(cs, method="sparse") == pytest.approx(want_j, abs=1e-12)
    assert cluster_reach(cs, k) == cluster_reach_pairwise(sets, k)


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 4), st.integers(2, 60), st.integers(0, 2**32 - 1))
def test_many_duplicates_and_singletons(k, n, seed):
    # Few clusters and many episodes: nearly every set repeats, many are singletons.
    rng = np.random.default_rng(seed)
    n_seg = rng.integers(1, 4, size=n)
    episodes = np.repeat(np.arange(n), n_seg)
    labels = rng.integers(0, k, size=episodes.shape[0])
    cs = cluster_sets(labels, episodes)
    sets = cs.as_frozensets()
    assert jaccard_concentration(cs) == pytest.approx(
        jaccard_concentration_pairwise(sets), abs=1e-12
    )
    assert cluster_reach(cs, k) == cluster_reach_pairwise(sets, k)


def test_hand_computed_example():
    # Sets {0}, {0}, {1} with K = 3.
    # Episode 1: Jaccard to {0} = 1, to {1} = 0 -> mean 0.5; episode 2 the same;
    # episode 3: 0 and 0 -> 0. J = median(0.5, 0.5, 0) = 0.5.
    # Reach: cluster 0 in 2 sets, cluster 1 in 1, cluster 2 in none -> R = median(2,1,0) = 1.
    cs = cluster_sets(np.array([0, 0, 0, 1]), np.array([5, 5, 6, 7]))
    assert cs.as_frozensets() == [frozenset({0}), frozenset({0}), frozenset({1})]
    assert jaccard_concentration(cs) == 0.5
    assert cluster_reach(cs, 3) == 1.0
    assert criterion_score(0.5, 1.0) == 0.0


def test_partial_overlaps_by_hand():
    # {0,1} vs {1,2}: 1/3; {0,1} vs {0,1,2}: 2/3; {1,2} vs {0,1,2}: 2/3.
    cs = cluster_sets(np.array([0, 1, 1, 2, 0, 1, 2]), np.array([0, 0, 1, 1, 2, 2, 2]))
    # means: ep0 (1/3+2/3)/2 = 0.5, ep1 0.5, ep2 (2/3+2/3)/2 = 2/3 -> median 0.5
    assert jaccard_concentration(cs) == pytest.approx(0.5, abs=1e-15)
    # cluster 0: eps 0, 2; cluster 1: all three; cluster 2: eps 1, 2 -> median(2, 3, 2) = 2
    assert cluster_reach(cs, 3) == 2.0
    assert cluster_reach(cs, 4) == 2.0  # an unused cluster 3 counts 0: median(0,2,2,3) = 2
    assert cluster_reach(cs, 5) == 2.0  # median(0,0,2,2,3) = 2
    assert cluster_reach(cs, 6) == 1.0  # median(0,0,0,2,2,3) = 1


def test_large_overlapping_sets_switch_to_sparse(monkeypatch, caplog):
    # Sets of 10-24 of 30 clusters share a great many subsets: "auto" must notice that
    # the enumeration outgrows the sparse products and switch, with the same exact J.
    rng = np.random.default_rng(3)
    sets = [
        frozenset(rng.choice(30, size=int(rng.integers(10, 25)), replace=False).tolist())
        for _ in range(25)
    ]
    sets += sets[:3]  # duplicates too
    labels, episodes = _labels_from_sets(sets, rng)
    cs = cluster_sets(labels, episodes)
    want = jaccard_concentration_pairwise(sets)
    monkeypatch.setattr(criterion, "AUTO_MIN_SUBSET_ROWS", 1000)
    with caplog.at_level(logging.INFO, logger="sieve.stages.criterion"):
        assert jaccard_concentration(cs) == pytest.approx(want, abs=1e-12)
    assert "computing J with sparse products" in caplog.text
    assert jaccard_concentration(cs, method="sparse") == pytest.approx(want, abs=1e-12)


def test_large_sets_with_few_shared_subsets_stay_exact():
    # Big sets that overlap little: the shared-subset enumeration stays small.
    rng = np.random.default_rng(4)
    sets = [
        frozenset(rng.choice(400, size=int(rng.integers(1, 20)), replace=False).tolist())
        for _ in range(60)
    ]
    labels, episodes = _labels_from_sets(sets, rng)
    cs = cluster_sets(labels, episodes)
    assert jaccard_concentration(cs, method="subsets") == pytest.approx(
        jaccard_concentration_pairwise(sets), abs=1e-12
    )


def test_single_episode_has_j_zero():
    cs = cluster_sets(np.array([0, 1]), np.array([4, 4]))
    assert jaccard_concentration(cs) == 0.0
    assert jaccard_concentration_pairwise(cs.as_frozensets()) == 0.0


def test_score():
    assert criterion_score(0.25, math.e) == pytest.approx(0.75)
    assert criterion_score(0.0, 1.0) == 0.0
    assert criterion_score(0.3, 0.0) == -math.inf


def test_bad_input():
    with pytest.raises(ConfigError, match="equal length"):
        cluster_sets(np.array([0, 1]), np.array([0]))
    with pytest.raises(ConfigError, match="must be >= 0"):
        cluster_sets(np.array([0, -1]), np.array([0, 0]))
    with pytest.raises(ConfigError, match="integer arrays"):
        cluster_sets(np.array([0.5, 1.0]), np.array([0, 0]))
    with pytest.raises(ConfigError, match="at least one segment"):
        cluster_sets(np.array([], np.int64), np.array([], np.int64))
    cs = cluster_sets(np.array([0, 5]), np.array([0, 1]))
    with pytest.raises(ConfigError, match="cluster id 5 is out of range for k=3"):
        cluster_reach(cs, 3)
    with pytest.raises(ConfigError, match="method must be"):
        jaccard_concentration(cs, method="fast")

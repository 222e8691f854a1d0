"""Composition patterns, transitions (with END), buckets and occurrence counts."""

from __future__ import annotations

import numpy as np
import pytest

from sieve.errors import FeaturesError
from sieve.stages.patterns import END, build_patterns


def test_patterns_buckets_and_counts():
    # episodes 10..14: [1,0,0], [2], [1,0,0], [0,1], [1]
    labels = np.array([1, 0, 0, 2, 1, 0, 0, 0, 1, 1])
    offsets = np.array([0, 3, 4, 7, 9, 10])
    p = build_patterns(labels, offsets, np.arange(10, 15), num_primitives=4)
    # bucket ids: lexicographic order of the pattern tuples, a prefix before extensions
    assert p.patterns == [(0, 1), (1,), (1, 0, 0), (2,)]
    assert p.bucket_of_episode.tolist() == [2, 3, 2, 0, 1]
    assert p.bucket_sizes.tolist() == [1, 1, 2, 1]
    assert p.pattern_of(0) == (1, 0, 0)  # repeats kept
    assert [tuple(t) for t in p.transitions.tolist()] == [
        (0, 0),
        (0, 1),
        (1, 0),
        (1, END),
        (2, END),
    ]
    # (1, 0, 0) has primitive 0 twice, transitions 1->0 and 0->0 once each
    assert p.m_c.toarray().tolist() == [[1, 1, 0, 0], [0, 1, 0, 0], [2, 1, 0, 0], [0, 0, 1, 0]]
    assert p.m_e.toarray().tolist() == [
        [0, 1, 0, 0, 0],
        [0, 0, 0, 1, 0],
        [1, 0, 1, 0, 0],
        [0, 0, 0, 0, 1],
    ]
    assert p.q_c.tolist() == [2, 3, 1, 0]  # primitive 3 occurs nowhere
    assert p.q_e.tolist() == [1, 1, 1, 1, 1]
    dist = p.distribution()
    assert dist[2] == {"bucket": 2, "pattern": [1, 0, 0], "count": 2}


def test_bucket_ids_do_not_depend_on_episode_order():
    rng = np.random.default_rng(0)
    pats = [tuple(rng.integers(0, 3, size=rng.integers(1, 4))) for _ in range(50)]

    def build(order):
        labels = np.concatenate([pats[i] for i in order])
        offsets = np.r_[0, np.cumsum([len(pats[i]) for i in order])]
        return build_patterns(labels, offsets, np.arange(len(order)))

    a = build(list(range(50)))
    b = build(list(rng.permutation(50)))
    assert a.patterns == b.patterns == sorted(set(pats))


def test_bad_inputs():
    with pytest.raises(FeaturesError, match="no episodes"):
        build_patterns(np.zeros(0, np.int64), np.zeros(1, np.int64), np.zeros(0, np.int64))
    with pytest.raises(FeaturesError, match="episode 7 has no segments"):
        build_patterns(np.array([0]), np.array([0, 0, 1]), np.array([7, 8]))
    with pytest.raises(FeaturesError, match="primitive id 5 >= num_primitives 3"):
        build_patterns(np.array([5]), np.array([0, 1]), np.array([0]), num_primitives=3)


@pytest.mark.parametrize(
    ("n", "length", "high"), [(500, 1, 3), (2000, 3, 40), (800, 6, 1000), (300, 9, 2**40)]
)
def test_unique_rows_match_numpys_unique_over_rows(n, length, high):
    """Rows packed into one int64 (or numpy's row unique where they do not fit, the
    last case): the same unique rows, in the same order, and the same inverse."""
    from sieve.stages.patterns import _unique_rows

    rng = np.random.default_rng(length)
    rows = rng.integers(0, high, size=(n, length), dtype=np.int64)
    rows[n // 2 :] = rows[: n - n // 2]  # repeats
    uniq, inverse = _unique_rows(rows)
    want, want_inverse = np.unique(rows, axis=0, return_inverse=True)
    np.testing.assert_array_equal(uniq, want)
    np.testing.assert_array_equal(inverse, want_inverse.reshape(-1))
    np.testing.assert_array_equal(uniq[inverse], rows)

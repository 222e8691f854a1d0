"""Within-bucket ranking: the linear medoid equals the pairwise one; ties and ablations;
SIEVE+'s re-orders (near-duplicates deferred, flagged episodes last)."""

from __future__ import annotations

import os

import numpy as np
import pytest

import sieve.stages.within_bucket as wb
from sieve.errors import ConfigError
from sieve.stages.within_bucket import (
    dedup_ranks,
    demote,
    rank_within_buckets,
    rank_within_buckets_pairwise,
)


def random_pool(rng, n_eps, n_buckets, dim=6):
    bucket = np.unique(rng.integers(0, n_buckets, size=n_eps), return_inverse=True)[1]
    lengths = rng.integers(1, 4, size=bucket.max() + 1)[bucket]
    offsets = np.r_[0, np.cumsum(lengths)]
    z = rng.normal(size=(offsets[-1], dim)).astype(np.float32)
    return z, offsets, bucket


@pytest.mark.parametrize("method", ["medoid", "random", "most-dissimilar"])
def test_linear_equals_pairwise(method):
    rng = np.random.default_rng(0)
    for trial in range(25):
        z, offsets, bucket = random_pool(rng, int(rng.integers(1, 120)), int(rng.integers(1, 8)))
        fast = rank_within_buckets(z, offsets, bucket, method=method, seed=trial)
        ref = rank_within_buckets_pairwise(z, offsets, bucket, method=method, seed=trial)
        np.testing.assert_array_equal(fast.medoid, ref.medoid)
        np.testing.assert_array_equal(fast.rank, ref.rank)
        np.testing.assert_allclose(fast.similarity, ref.similarity, atol=1e-9)
        np.testing.assert_allclose(fast.distance, ref.distance, atol=1e-12)


def test_medoid_maximises_aggregate_cosine_and_ranks_by_distance():
    # bucket of 4 one-segment episodes in 2-D: three near (1, 0), one far out
    z = np.array([[-1.0, 0.0], [1.0, 0.1], [1.0, 0.0], [1.0, -0.1]], dtype=np.float32)
    res = rank_within_buckets(z, np.arange(5), np.zeros(4, dtype=np.int64))
    assert res.medoid.tolist() == [2]
    assert res.rank.tolist() == [3, 1, 0, 2]  # episodes 1 and 3 tie on distance -> 1 first
    r = 1 / np.sqrt(1.01)
    assert res.distance[0] == pytest.approx(2.0)
    assert res.distance[1] == pytest.approx(1 - r)
    assert res.similarity[2] == pytest.approx(2 * r - 1)
    assert res.similarity[1] == pytest.approx(-r + r + 0.99 / 1.01)
    assert res.similarity[0] == pytest.approx(-1 - 2 * r)


def test_ties_go_to_the_smaller_episode_index():
    # two-episode buckets are always a tie on S; duplicates tie on distance too
    v = np.array([[1.0, 2.0], [2.0, -1.0], [1.0, 2.0], [1.0, 2.0], [0.5, 0.5]], np.float32)
    bucket = np.array([0, 0, 1, 1, 1])
    res = rank_within_buckets(v, np.arange(6), bucket)
    assert res.medoid.tolist() == [0, 2]
    assert res.rank.tolist() == [0, 1, 0, 1, 2]
    ref = rank_within_buckets_pairwise(v, np.arange(6), bucket)
    assert ref.medoid.tolist() == [0, 2]


def test_multi_segment_vectors_are_concatenated():
    # episode vectors: [z1; z2]; episode 1 differs only in its second segment
    z = np.array([[1, 0], [0, 1], [1, 0], [1, 0], [1, 0], [0, 1]], dtype=np.float32)
    res = rank_within_buckets(z, np.array([0, 2, 4, 6]), np.zeros(3, dtype=np.int64))
    assert res.medoid.tolist() == [0]
    assert res.distance[2] == pytest.approx(0.0)
    assert res.distance[1] == pytest.approx(0.5)


def test_zero_vector_is_least_similar(caplog):
    z = np.array([[0, 0], [1, 0], [1, 0.2]], dtype=np.float32)
    res = rank_within_buckets(z, np.arange(4), np.zeros(3, dtype=np.int64))
    assert res.similarity[0] == -1.0
    assert res.distance[0] == 1.0
    assert res.rank[0] == 2
    assert "all-zero feature vector" in caplog.text


@pytest.mark.parametrize("block_values", [50, 997, 4096])
def test_chunked_processing_matches_bit_for_bit(monkeypatch, block_values):
    """Buckets split between chunks (and chunks of a few buckets each) give the values of
    one chunk for everything: the block size is a memory setting, not a result."""
    rng = np.random.default_rng(3)
    z, offsets, bucket = random_pool(rng, 300, 4)
    # and one bucket far larger than a chunk
    z2, offsets2, bucket2 = random_pool(rng, 400, 1)
    z = np.vstack([z, z2])
    offsets = np.r_[offsets, offsets[-1] + offsets2[1:]]
    bucket = np.r_[bucket, bucket.max() + 1 + bucket2]
    whole = rank_within_buckets(z, offsets, bucket)
    monkeypatch.setattr(wb, "_BLOCK_VALUES", block_values)
    chunked = rank_within_buckets(z, offsets, bucket)
    np.testing.assert_array_equal(whole.rank, chunked.rank)
    np.testing.assert_array_equal(whole.medoid, chunked.medoid)
    np.testing.assert_array_equal(whole.similarity, chunked.similarity)
    np.testing.assert_array_equal(whole.distance, chunked.distance)


def test_random_ablation_is_seeded_per_bucket_permutation():
    rng = np.random.default_rng(4)
    z, offsets, bucket = random_pool(rng, 200, 3)
    a = rank_within_buckets(z, offsets, bucket, method="random", seed=1)
    b = rank_within_buckets(z, offsets, bucket, method="random", seed=1)
    c = rank_within_buckets(z, offsets, bucket, method="random", seed=2)
    np.testing.assert_array_equal(a.rank, b.rank)
    assert not np.array_equal(a.rank, c.rank)
    for k in np.unique(bucket):
        assert sorted(a.rank[bucket == k].tolist()) == list(range(int((bucket == k).sum())))


def test_most_dissimilar_orders_by_lowest_similarity():
    rng = np.random.default_rng(5)
    z, offsets, bucket = random_pool(rng, 100, 2)
    res = rank_within_buckets(z, offsets, bucket, method="most-dissimilar")
    for k in np.unique(bucket):
        rows = np.flatnonzero(bucket == k)
        assert res.rank[rows[np.argmin(res.similarity[rows])]] == 0
        assert res.rank[res.medoid[k]] == rows.size - 1 or rows.size == 1


def test_bad_inputs():
    z = np.zeros((3, 2), np.float32)
    with pytest.raises(ConfigError, match="within-bucket method must be one of"):
        rank_within_buckets(z, np.arange(4), np.zeros(3, np.int64), method="farthest")
    with pytest.raises(ConfigError, match="same number of segments"):
        rank_within_buckets(z, np.array([0, 1, 3]), np.zeros(2, np.int64))


@pytest.mark.parametrize("width", [1, 7, 64, 768])
def test_row_dots_of_long_runs_have_the_gathered_bits(width):
    """A run of rows of one bucket is one einsum against its vector; the rows of short
    runs gather their vectors. Every row's value must have the bits of the gathered form
    (the stored distances must not depend on how many rows a bucket has)."""
    rng = np.random.default_rng(width)
    runs = [1, 2, wb._RUN_ROWS - 1, wb._RUN_ROWS, 3, 40, 1, 200]
    local = np.repeat(np.arange(len(runs)), runs)
    u = rng.normal(size=(local.size + 3, width))[3:]  # rows not at the buffer's start
    vectors = rng.normal(size=(len(runs), width))
    got = wb._row_dots(u, vectors, local)
    np.testing.assert_array_equal(got, np.einsum("ij,ij->i", u, vectors[local]))
    assert wb._row_dots(u[:0], vectors, local[:0]).shape == (0,)


def test_threads_do_not_change_the_ranking(monkeypatch):
    """Blocks of whole buckets run on several threads; one thread gives the same bits."""
    from threadpoolctl import threadpool_limits

    rng = np.random.default_rng(11)
    z, offsets, bucket = random_pool(rng, 3000, 40, dim=16)
    monkeypatch.setattr(wb, "_BLOCK_VALUES", 2000)  # many blocks, some buckets split
    with threadpool_limits(1):
        one = rank_within_buckets(z, offsets, bucket)
    with threadpool_limits(2):
        assert wb.numeric_threads() == min(2, len(os.sched_getaffinity(0)))
        two = rank_within_buckets(z, offsets, bucket)
    for name in ("rank", "medoid", "similarity", "distance"):
        np.testing.assert_array_equal(getattr(one, name), getattr(two, name))
    ref = rank_within_buckets_pairwise(z, offsets, bucket)
    np.testing.assert_array_equal(two.rank, ref.rank)


def test_near_duplicates_are_deferred() -> None:
    rng = np.random.default_rng(0)
    base = rng.normal(size=(4, 6))
    z = np.concatenate([base, base[[0]] + 1e-4 * rng.normal(size=(1, 6))]).astype(np.float32)
    offsets = np.arange(6, dtype=np.int64)  # one segment per episode
    bucket = np.zeros(5, dtype=np.int64)
    # medoid order puts the duplicate (episode 4) right after its original (episode 0)
    rank = np.array([0, 2, 3, 4, 1], dtype=np.int64)
    distance = np.array([0.0, 0.5, 0.6, 0.7, 0.0001])
    budget = np.full(5, 3, dtype=np.int64)
    new, dup = dedup_ranks(z, offsets, bucket, rank, distance, budget, ratio=0.25)
    assert dup.tolist() == [False, False, False, False, True]
    assert new[[0, 1, 2]].tolist() == [0, 1, 2]  # the three distinct episodes are kept
    assert new[4] >= 3
    same, _ = dedup_ranks(z, offsets, bucket, rank, distance, budget, ratio=0.0)
    assert same.tolist() == rank.tolist()


def test_flagged_episodes_go_last_in_their_bucket() -> None:
    # flagged episodes go to the end of their bucket, the others keep their order
    rank = np.array([0, 1, 2, 0, 1, 2])
    bucket = np.array([0, 0, 0, 1, 1, 1])
    new = demote(rank, bucket, np.array([True, False, False, False, False, False]))
    assert new.tolist() == [2, 0, 1, 0, 1, 2]

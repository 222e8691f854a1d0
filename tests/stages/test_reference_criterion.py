"""The K search against a brute-force J, R and K* written from the paper's definitions.

Nothing here calls :mod:`sieve.stages.criterion`'s helpers for the expected values: every
episode's cluster set, every pairwise Jaccard similarity and every reach count is
computed directly, with plain Python sets.
"""

from __future__ import annotations

import math
import statistics

import numpy as np
import pytest

import sieve.stages.primitives as primitives
from sieve.stages.criterion import cluster_reach, cluster_sets, jaccard_concentration
from sieve.stages.kmeans import KMeansFit
from sieve.stages.primitives import PrimitiveConfig, discover_primitives


def brute_force(labels, episodes, k):
    """(J, R, score) of one clustering of the sampled segments, from the definitions."""
    sets = {}
    for label, ep in zip(labels.tolist(), episodes.tolist(), strict=True):
        sets.setdefault(ep, set()).add(label)
    cs = [sets[ep] for ep in sorted(sets)]
    n = len(cs)
    # J: median over episodes of the mean Jaccard similarity to every other episode
    j = statistics.median(
        sum(len(a & b) / len(a | b) for jdx, b in enumerate(cs) if jdx != i) / (n - 1)
        for i, a in enumerate(cs)
    )
    # R: median over the K clusters of the number of episodes covering each
    r = statistics.median(sum(c in s for s in cs) for c in range(k))
    score = (1 - j) * math.log(r) if r > 0 else -math.inf
    return j, r, score


def clustered_features(rng, n_episodes, dim=6, n_motions=5):
    """Episodes of 1-4 segments drawn around a few centres (segments of one episode adjacent)."""
    centres = rng.normal(size=(n_motions, dim)) * 4
    rows, eps = [], []
    for ep in range(n_episodes):
        for m in rng.integers(0, n_motions, size=int(rng.integers(1, 5))):
            rows.append(centres[m] + rng.normal(size=dim))
            eps.append(ep)
    return np.asarray(rows, dtype=np.float32), np.asarray(eps, dtype=np.int64)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_k_star_matches_brute_force(monkeypatch, seed):
    rng = np.random.default_rng(seed)
    z, episodes = clustered_features(rng, 120)
    fits: dict[int, np.ndarray] = {}  # labels of the sampled segments per candidate K
    real_fit = primitives.fit_kmeans

    def recording_fit(x, k, **kw):
        fit = real_fit(x, k, **kw)
        if x.shape[0] < z.shape[0]:  # a search fit (the final fit takes every segment)
            fits[int(k)] = fit.labels.copy()
        return fit

    monkeypatch.setattr(primitives, "fit_kmeans", recording_fit)
    cfg = PrimitiveConfig(k_min=2, k_max=14, k_candidates=7, k_sample=0.5, k_sample_min=0)
    res = discover_primitives(z, episodes, cfg, seed=seed)
    sampled = np.isin(episodes, res.sample_episodes)
    assert sampled.sum() < z.shape[0]  # a real sample, not every episode
    expected = {k: brute_force(labels, episodes[sampled], k) for k, labels in fits.items()}
    assert sorted(expected) == [e["k"] for e in res.k_curve]
    for entry in res.k_curve:
        j, r, score = expected[entry["k"]]
        assert entry["J"] == pytest.approx(j, rel=1e-12, abs=1e-15)
        assert entry["R"] == r
        assert entry["score"] == pytest.approx(score, rel=1e-12, abs=1e-15)
    best = max(expected.values(), key=lambda v: v[2])[2]
    assert res.k == min(k for k, v in expected.items() if v[2] == best)  # ties: smaller K


def test_equal_scores_choose_the_smaller_k(monkeypatch):
    # Four episodes of two segments. K=2: sets {0},{0},{1},{1}; K=4: {0,1},{0,1},{2,3},{2,3}.
    # Both: every episode has Jaccard 1 with one other and 0 with two -> J = 1/3, and every
    # cluster reaches two episodes -> R = 2. Equal scores (2/3) log 2: K* = 2.
    labels = {2: [0, 0, 0, 0, 1, 1, 1, 1], 4: [0, 1, 0, 1, 2, 3, 2, 3]}
    episodes = np.repeat(np.arange(4), 2)

    def fake_fit(x, k, **kw):
        return KMeansFit(
            np.asarray(labels[k]), np.zeros((k, x.shape[1]), np.float32), 0.0, "sklearn"
        )

    monkeypatch.setattr(primitives, "fit_kmeans", fake_fit)
    for k in (2, 4):
        j, r, score = brute_force(np.asarray(labels[k]), episodes, k)
        assert (j, r, score) == pytest.approx((1 / 3, 2, (2 / 3) * math.log(2)), rel=1e-15)
    res = discover_primitives(
        np.zeros((8, 3), np.float32), episodes, PrimitiveConfig(k_list=(2, 4)), seed=0
    )
    assert [e["score"] for e in res.k_curve] == pytest.approx([(2 / 3) * math.log(2)] * 2)
    assert res.k == 2


@pytest.mark.parametrize("method", ["subsets", "sparse", "auto"])
def test_j_and_r_match_the_definition_on_random_sets(method):
    rng = np.random.default_rng(5)
    for _ in range(40):
        k = int(rng.integers(2, 12))
        n_eps = int(rng.integers(2, 40))
        lengths = rng.integers(1, 6, size=n_eps)
        episodes = np.repeat(np.arange(n_eps) * 3, lengths)  # ids need not be contiguous
        labels = rng.integers(0, k, size=episodes.size)
        j, r, _ = brute_force(labels, episodes, k)
        sets = cluster_sets(labels, episodes)
        assert jaccard_concentration(sets, method=method) == pytest.approx(j, rel=1e-12, abs=1e-15)
        assert cluster_reach(sets, k) == r

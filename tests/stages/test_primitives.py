"""Primitive discovery: recovery of known clusters, the K search, seeding, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import adjusted_rand_score

import sieve.stages.primitives as primitives
from sieve.errors import ConfigError, FeaturesError
from sieve.stages.kmeans import fit_kmeans
from sieve.stages.primitives import (
    DegenerateClusteringWarning,
    PrimitiveConfig,
    candidate_ks,
    discover_primitives,
    sample_episodes,
)
from sieve.stages.reduction import reduce_dimensions


def _clustered(n_episodes: int, k: int, *, d: int = 48, seed: int = 0, spread: float = 12.0):
    """Episodes of 1-4 segments whose features lie in k well-separated blobs."""
    rng = np.random.default_rng(seed)
    n_seg = rng.integers(1, 5, size=n_episodes)
    episodes = np.repeat(np.arange(n_episodes) * 2 + 1, n_seg)  # odd ids, not 0..n-1
    truth = rng.integers(0, k, size=episodes.shape[0])
    centres = rng.normal(size=(k, d)) * spread
    x = centres[truth] + rng.normal(size=(episodes.shape[0], d))
    return x.astype(np.float32), episodes, truth


@pytest.mark.parametrize("backend", ["sklearn", "faiss"])
def test_fixed_true_k_recovers_the_clusters(backend):
    x, episodes, truth = _clustered(1500, 7)
    z = reduce_dimensions(x, n_components=16).z
    res = discover_primitives(z, episodes, PrimitiveConfig(k=7, kmeans=backend), seed=0)
    assert res.k == 7
    assert res.labels.dtype == np.int64
    assert res.labels.shape == truth.shape
    assert adjusted_rand_score(truth, res.labels) == 1.0
    assert res.centers.shape == (7, 16)
    # one curve entry for the fixed K, J and R measured on the sampled episodes
    assert len(res.k_curve) == 1
    entry = res.k_curve[0]
    assert set(entry) == {"k", "J", "R", "score"}
    assert entry["k"] == 7
    assert 0.0 <= entry["J"] <= 1.0
    assert entry["R"] >= 1.0


@pytest.mark.parametrize("backend", ["sklearn", "faiss"])
def test_k_search_curve(backend):
    x, episodes, _ = _clustered(3000, 6, seed=1)
    cfg = PrimitiveConfig(
        k_min=2, k_max=40, k_candidates=20, k_sample=0.2, k_sample_min=0, kmeans=backend
    )
    res = discover_primitives(x, episodes, cfg, seed=3)
    ks = [e["k"] for e in res.k_curve]
    assert len(ks) == 20
    assert ks == sorted(ks)
    assert (ks[0], ks[-1]) == (2, 40)
    scores = [e["score"] for e in res.k_curve]
    best = max(scores)
    assert res.k == min(e["k"] for e in res.k_curve if e["score"] == best)
    assert res.centers.shape[0] == res.k
    assert np.unique(res.labels).shape[0] == res.k
    # the sample is 20% of the episodes
    assert res.sample_episodes.shape[0] == 600
    for e in res.k_curve:
        assert e["score"] == pytest.approx((1 - e["J"]) * np.log(e["R"]))


def test_ties_go_to_the_smaller_k(monkeypatch):
    x, episodes, _ = _clustered(400, 4, seed=2)

    def flat_score(labels, eps, k):
        return {"k": int(k), "J": 0.5, "R": 4.0, "score": 0.5 * np.log(4.0)}

    monkeypatch.setattr(primitives, "_curve_entry", flat_score)
    res = discover_primitives(
        x, episodes, PrimitiveConfig(k_list=(9, 3, 5), k_sample=0.5, k_sample_min=0), seed=0
    )
    assert [e["k"] for e in res.k_curve] == [3, 5, 9]
    assert res.k == 3


def test_default_k_max_is_sampled_segments_over_20():
    x, episodes, _ = _clustered(2000, 5, seed=4)
    cfg = PrimitiveConfig(k_candidates=5, k_sample_min=0)
    res = discover_primitives(x, episodes, cfg, seed=1)
    n_sample_segments = int(np.isin(episodes, res.sample_episodes).sum())
    assert res.sample_episodes.shape[0] == 200
    assert res.k_curve[-1]["k"] == n_sample_segments // 20
    assert len(res.k_curve) == 5


def test_same_seed_same_labels():
    x, episodes, _ = _clustered(800, 5, seed=5, spread=1.5)  # overlapping: seed matters
    for backend in ("sklearn", "faiss"):
        cfg = PrimitiveConfig(k_list=(3, 6, 9), k_sample=0.3, kmeans=backend)
        a = discover_primitives(x, episodes, cfg, seed=11)
        b = discover_primitives(x, episodes, cfg, seed=11)
        np.testing.assert_array_equal(a.labels, b.labels)
        np.testing.assert_array_equal(a.sample_episodes, b.sample_episodes)
        assert a.k_curve == b.k_curve


def test_sample_grows_to_fit_the_largest_k():
    ids = np.arange(100)
    per = np.full(100, 2)
    s = sample_episodes(ids, per, fraction=0.1, min_segments=5, seed=0)
    assert s.shape[0] == 10
    s = sample_episodes(ids, per, fraction=0.1, min_segments=61, seed=0)
    assert s.shape[0] == 31  # 31 episodes x 2 segments >= 61
    assert np.all(np.diff(s) > 0)
    with pytest.raises(ConfigError, match="K=201 is larger than the number of segments"):
        sample_episodes(ids, per, fraction=0.1, min_segments=201, seed=0)


def test_small_datasets_sample_at_least_k_sample_min_episodes():
    ids = np.arange(100)
    per = np.full(100, 2)
    # 10% of 100 is 10 episodes; the floor raises it to 40, and to all of them at 1000
    assert (
        sample_episodes(ids, per, fraction=0.1, min_segments=5, seed=0, min_episodes=40).shape[0]
        == 40
    )
    assert (
        sample_episodes(ids, per, fraction=0.1, min_segments=5, seed=0, min_episodes=1000).shape[0]
        == 100
    )
    # the default config applies the floor: a 300-episode dataset is searched on all episodes
    x, episodes, _ = _clustered(300, 4, seed=5)
    res = discover_primitives(x, episodes, PrimitiveConfig(k_list=(2, 4)), seed=0)
    assert res.sample_episodes.shape[0] == np.unique(episodes).shape[0]
    with pytest.raises(ConfigError, match="k_sample_min must be >= 0 and <= 100000000, got -1"):
        PrimitiveConfig(k_sample_min=-1)


def test_candidates():
    assert candidate_ks(PrimitiveConfig(k_min=2, k_max=5, k_candidates=20), 0) == [2, 3, 4, 5]
    assert candidate_ks(PrimitiveConfig(k_list=(7, 3, 3)), 0) == [3, 7]
    assert candidate_ks(PrimitiveConfig(), 30) == [2]  # 30 // 20 = 1 < k_min


def test_fewer_distinct_clusters_warns():
    rng = np.random.default_rng(0)
    points = rng.normal(size=(2, 8)).astype(np.float32)
    x = points[rng.integers(0, 2, size=60)]  # only two distinct feature vectors
    episodes = np.repeat(np.arange(20), 3)
    with pytest.warns(DegenerateClusteringWarning, match="found only 2 distinct clusters for K=4"):
        res = discover_primitives(x, episodes, PrimitiveConfig(k=4), seed=0)
    assert np.unique(res.labels).shape[0] == 2


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"k_min": 1}, "k_min must be >= 2 and <= 100000, got 1"),
        ({"k_min": 5, "k_max": 3}, r"k_max \(--k-range\) must be >= k_min \(5\), got 3"),
        ({"k_candidates": 0}, "k_candidates must be >= 1"),
        ({"k_sample": 0.0}, "k_sample must be > 0 and <= 1, got 0"),
        ({"k_sample": 1.5}, "k_sample must be > 0 and <= 1, got 1.5"),
        ({"kmeans": "torch"}, "kmeans must be one of"),
        ({"k": 0}, "k must be >= 1 and <= 100000, got 0"),
        ({"k": 2.5}, "k must be a whole number >= 1 and <= 100000 or None, got 2.5"),
        ({"k": 3, "k_list": (2, 4)}, "not both"),
        ({"k_list": ()}, "k_list must be a non-empty list of whole numbers"),
        ({"k_list": (1, 4)}, "k_list entries must be >= 2"),
        ({"batch_size": 0}, "batch_size must be >= 1"),
    ],
)
def test_config_validation(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        PrimitiveConfig(**kwargs)


def test_bad_input():
    x, episodes, _ = _clustered(10, 2)
    n = x.shape[0]
    with pytest.raises(ConfigError, match=f"K={n + 1} is larger than the number of segments"):
        discover_primitives(x, episodes, PrimitiveConfig(k=n + 1), seed=0)
    with pytest.raises(ConfigError, match="larger than the number of segments"):
        discover_primitives(x, episodes, PrimitiveConfig(k_list=(n + 5,)), seed=0)
    with pytest.raises(FeaturesError, match="one entry per row"):
        discover_primitives(x, episodes[:-1], PrimitiveConfig(k=2), seed=0)
    bad = x.copy()
    bad[3, 0] = np.inf
    with pytest.raises(FeaturesError, match="row 3 contains NaN or inf"):
        discover_primitives(bad, episodes, PrimitiveConfig(k=2), seed=0)
    with pytest.raises(FeaturesError, match="must be integers"):
        discover_primitives(x, episodes.astype(float), PrimitiveConfig(k=2), seed=0)
    with pytest.raises(ConfigError, match="k=50 is larger than the number of points"):
        fit_kmeans(x[:10], 50)


def test_progress_and_timings():
    x, episodes, _ = _clustered(300, 3, seed=6)
    calls: list[tuple[int, int]] = []
    res = discover_primitives(
        x,
        episodes,
        PrimitiveConfig(k_list=(2, 3, 4), k_sample=0.5),
        seed=0,
        progress=lambda done, total: calls.append((done, total)),
    )
    assert calls == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert {"sample", "k_search", "k_search_criterion", "final_fit"} <= set(res.timings)


def test_auto_backend_is_faiss_when_installed_else_sklearn(monkeypatch):
    import importlib.util

    import sieve.stages.kmeans as km

    real = importlib.util.find_spec
    has_faiss = real("faiss") is not None
    assert km.resolve_backend("auto") == ("faiss" if has_faiss else "sklearn")
    assert km.resolve_backend("sklearn") == "sklearn"
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "faiss" else real(name, *a)
    )
    assert km.resolve_backend("auto") == "sklearn"
    x = np.random.default_rng(0).normal(size=(300, 4)).astype(np.float32)
    assert km.fit_kmeans(x, 3, backend="auto").backend == "sklearn"
    with pytest.raises(ConfigError, match="kmeans must be one of"):
        km.resolve_backend("kmeans++")


def test_selection_records_the_backend_it_used():
    from sieve.pipeline.run import SelectConfig, select_from_arrays

    rng = np.random.default_rng(1)
    values = rng.normal(size=(600, 8)).astype(np.float32)
    episode = np.repeat(np.arange(200), 3)
    segment = np.tile(np.arange(3), 200)
    cfg = SelectConfig(primitives=PrimitiveConfig(k=4))
    run = select_from_arrays(values, episode, segment, 0.5, config=cfg)
    assert run.extra["kmeans"] == "faiss"
    sk = SelectConfig(primitives=PrimitiveConfig(k=4, kmeans="sklearn"))
    assert select_from_arrays(values, episode, segment, 0.5, config=sk).extra["kmeans"] == "sklearn"


@pytest.mark.parametrize("backend", ["sklearn", "faiss"])
def test_values_whose_distances_overflow_float32_are_refused(backend):
    x = np.random.default_rng(0).normal(size=(100, 8)).astype(np.float32)
    x[5, 3] = 3e19  # finite, but its square is not
    with pytest.raises(FeaturesError, match="overflow float32"):
        fit_kmeans(x, 4, backend=backend)


def test_kmeans_plusplus_seeds_spread_over_the_clusters():
    """Greedy k-means++ puts one seed in each of k well-separated blobs, deterministically,
    and its potential is as low as scikit-learn's greedy k-means++ on the same points."""
    from sklearn.cluster import kmeans_plusplus

    from sieve.stages.kmeans import kmeans_plusplus_seeds

    x, _, truth = _clustered(600, 8, seed=3)
    seeds = kmeans_plusplus_seeds(x, 8, np.random.default_rng(0))
    assert seeds.dtype == np.int64
    assert seeds.shape == (8,)
    assert sorted(truth[seeds].tolist()) == list(range(8))  # one seed per blob
    again = kmeans_plusplus_seeds(x, 8, np.random.default_rng(0))
    np.testing.assert_array_equal(seeds, again)

    def potential(centres: np.ndarray) -> float:
        d2 = ((x[:, None, :].astype(np.float64) - centres[None]) ** 2).sum(-1)
        return float(d2.min(axis=1).sum())

    x2, _, _ = _clustered(600, 8, seed=4, spread=1.0)  # overlapping: seeding matters
    ours = [
        potential(x2[kmeans_plusplus_seeds(x2, 30, np.random.default_rng(s))]) for s in range(5)
    ]
    theirs = [
        potential(kmeans_plusplus(x2.astype(np.float64), 30, random_state=s)[0]) for s in range(5)
    ]
    assert np.mean(ours) < 1.05 * np.mean(theirs)


def test_kmeans_plusplus_seeds_with_coincident_points():
    from sieve.stages.kmeans import kmeans_plusplus_seeds

    x = np.zeros((20, 4), dtype=np.float32)
    x[10:] = 1.0  # two distinct points, asked for 5 seeds: no error, valid rows
    seeds = kmeans_plusplus_seeds(x, 5, np.random.default_rng(0))
    assert seeds.min() >= 0
    assert seeds.max() < 20
    assert {tuple(r) for r in x[seeds].tolist()} == {(0.0,) * 4, (1.0,) * 4}


def test_small_faiss_fits_train_on_one_thread(monkeypatch):
    faiss = pytest.importorskip("faiss")
    import sieve.stages.kmeans as km

    seen: list[int] = []
    real_train = faiss.Kmeans.train

    def train(self, *args, **kwargs):
        seen.append(int(faiss.omp_get_max_threads()))
        return real_train(self, *args, **kwargs)

    monkeypatch.setattr(faiss.Kmeans, "train", train)
    x, _, _ = _clustered(300, 4, seed=1)
    before = int(faiss.omp_get_max_threads())
    fit_kmeans(x, 4, backend="faiss")
    assert seen == [1]
    assert int(faiss.omp_get_max_threads()) == before  # restored
    monkeypatch.setattr(km, "FAISS_SERIAL_TRAIN_WORK", 0)  # everything counts as large
    fit_kmeans(x, 4, backend="faiss")
    assert seen[1] == before

"""The bounded K search: when it runs, what it tries, and that it finds the exhaustive
grid's best score (or better) on a pool with a known structure."""

from __future__ import annotations

import logging

import numpy as np
import pytest

import sieve.stages.primitives as primitives
from sieve.errors import ConfigError
from sieve.stages.primitives import (
    PrimitiveConfig,
    bounded_candidates,
    discover_primitives,
    sample_episodes,
)


def _pool(n_episodes: int, *, n_true: int = 12, d: int = 16, seed: int = 0):
    """Three segments an episode; each episode follows one of 40 primitive triples."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(n_true, d)) * 4.0
    templates = rng.integers(0, n_true, size=(40, 3))
    truth = templates[rng.integers(0, 40, size=n_episodes)].ravel()
    x = centres[truth] + rng.normal(size=(truth.shape[0], d))
    return x.astype(np.float32), np.repeat(np.arange(n_episodes), 3)


def test_coarse_candidates_are_log_spaced_and_end_at_k_max():
    assert bounded_candidates(2, 100) == [2, 3, 4, 6, 9, 14, 21, 32, 48, 72, 100]
    assert bounded_candidates(2, 2) == [2]
    assert bounded_candidates(5, 6) == [5, 6]
    with pytest.raises(ConfigError, match="ratio must be > 1"):
        bounded_candidates(2, 10, ratio=1.0)


def test_a_capped_sample_is_a_prefix_of_the_same_order():
    ids = np.arange(0, 2000, 2)
    counts = np.full(ids.shape[0], 3)
    full = sample_episodes(ids, counts, fraction=0.5, min_segments=2, seed=4)
    capped = sample_episodes(ids, counts, fraction=0.5, min_segments=2, seed=4, max_episodes=50)
    assert full.shape[0] == 500
    assert capped.shape[0] == 50
    assert np.isin(capped, full).all()


@pytest.mark.parametrize(
    ("options", "bounded"),
    [
        ({}, True),  # default flags on a large pool
        ({"k_candidates": 20}, False),  # an explicit grid size: today's search
        ({"k_max": 400}, False),  # a range: today's search
        ({"k_list": (2, 5, 9)}, False),  # an explicit list
        ({"k_search": "exhaustive"}, False),
    ],
)
def test_only_unpinned_defaults_on_a_large_pool_get_the_bounded_search(
    monkeypatch, options, bounded
):
    monkeypatch.setattr(primitives, "BOUNDED_MIN_K_MAX", 10)  # 3,000 sampled segments: 150
    x, episodes = _pool(1000)
    res = discover_primitives(x, episodes, PrimitiveConfig(k_sample=1.0, **options), seed=0)
    ks = [int(e["k"]) for e in res.k_curve]
    if bounded:
        assert ks[:4] == [2, 3, 4, 6]  # log-spaced from k_min ...
        assert ks[-1] < 150  # ... and stopped long before k_max
    else:
        expect = primitives.candidate_ks(PrimitiveConfig(**options), 3000)
        assert ks == expect


def test_small_pools_keep_the_exhaustive_grid():
    x, episodes = _pool(600)
    res = discover_primitives(x, episodes, PrimitiveConfig(), seed=0)
    assert [int(e["k"]) for e in res.k_curve] == primitives.candidate_ks(PrimitiveConfig(), 1800)


def test_the_bounded_search_stops_early_refines_and_matches_the_exhaustive_best(caplog):
    x, episodes = _pool(3000)
    caplog.set_level(logging.INFO, logger="sieve.stages.primitives")
    calls: list[tuple[int, int]] = []
    tried: list[int] = []
    bounded = discover_primitives(
        x,
        episodes,
        PrimitiveConfig(k_search="bounded", k_sample=1.0),
        seed=0,
        progress=lambda done, total: calls.append((done, total)),
        on_candidate=tried.append,
    )
    exhaustive = discover_primitives(x, episodes, PrimitiveConfig(k_sample=1.0), seed=0)
    best = {
        r: max(e["score"] for e in res.k_curve) for r, res in [("b", bounded), ("e", exhaustive)]
    }
    assert best["b"] >= 0.99 * best["e"]
    assert "stop" in caplog.text
    ks = [int(e["k"]) for e in bounded.k_curve]
    assert sorted(tried) == ks
    assert len(ks) < 20
    # refined: K values off the coarse grid next to K*
    coarse = bounded_candidates(2, 9000 // 20)
    assert any(k not in coarse for k in ks)
    assert bounded.k == max(bounded.k_curve, key=lambda e: (e["score"], -e["k"]))["k"]
    # progress: one call per fit and the final fit, ending at done == total
    assert [c[0] for c in calls] == list(range(1, len(ks) + 2))
    assert calls[-1][0] == calls[-1][1]


def test_the_bounded_sample_is_capped(monkeypatch):
    monkeypatch.setattr(primitives, "BOUNDED_SAMPLE_EPISODES", 300)
    x, episodes = _pool(2000)
    res = discover_primitives(x, episodes, PrimitiveConfig(k_search="bounded"), seed=0)
    assert res.sample_episodes.shape[0] == 300
    full = discover_primitives(x, episodes, PrimitiveConfig(k=5), seed=0)
    assert full.sample_episodes.shape[0] == 1000  # k_sample_min floor, uncapped
    assert np.isin(res.sample_episodes, full.sample_episodes).all()


def test_the_score_ceiling_bounds_every_score():
    x, episodes = _pool(1500)
    res = discover_primitives(x, episodes, PrimitiveConfig(k_sample=1.0), seed=0)
    for entry in res.k_curve:
        assert entry["score"] <= primitives._score_ceiling(4500, int(entry["k"]))


def test_k_search_is_checked():
    with pytest.raises(ConfigError, match="k_search must be one of"):
        PrimitiveConfig(k_search="fast")


@pytest.mark.parametrize(
    ("flags", "k_candidates", "k_max"),
    [([], None, None), (["--k-candidates", "20"], 20, None), (["--k-range", "2:400"], None, 400)],
)
def test_the_command_line_leaves_the_candidates_unpinned_by_default(flags, k_candidates, k_max):
    from sieve.cli import build_parser, select_cmd

    args = build_parser().parse_args(["select", "ds", "--budget", "0.5", "--out", "x", *flags])
    prim = select_cmd._select_config(args).primitives
    assert (prim.k_candidates, prim.k_max) == (k_candidates, k_max)

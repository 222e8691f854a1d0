"""The selection pipeline end to end: API, determinism, recovery, bad input, methods."""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from sieve.errors import ConfigError, FeaturesError
from sieve.features.table import SegmentFeatures
from sieve.methods.base import SelectionInput, available_methods, make_method
from sieve.pipeline.run import (
    SelectConfig,
    parse_budget,
    resolve_budget,
    select_from_arrays,
    select_from_dataset,
    select_from_features,
)
from sieve.stages.primitives import PrimitiveConfig


def clustered(n_eps=240, *, k=5, dim=24, seed=0, noise=0.05):
    """Episodes built from 6 task templates over k well-separated primitive centres."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(k, dim)) * 4.0
    templates = [(0, 1), (1, 2, 3), (4,), (0, 3), (2, 2, 4), (3, 1, 0)]
    t = rng.integers(0, len(templates), size=n_eps)
    labels = np.concatenate([templates[i] for i in t]).astype(np.int64)
    lengths = np.array([len(templates[i]) for i in t])
    episode = np.repeat(np.arange(n_eps) * 3 + 1, lengths)  # non-contiguous episode ids
    segment = np.concatenate([np.arange(n) for n in lengths])
    values = centres[labels] + rng.normal(size=(labels.size, dim)) * noise
    return values.astype(np.float32), episode, segment, labels


def fixed_k(k=5, **kw):
    return SelectConfig.from_options(k=k, **kw)


def test_resolve_and_parse_budget():
    assert resolve_budget(0.5, 10) == 5
    assert resolve_budget(0.25, 10) == 3  # 2.5 rounds half up
    assert resolve_budget(1e-6, 10) == 1  # at least one episode
    assert resolve_budget(1.0, 7) == 7
    assert resolve_budget(3, 10) == 3
    assert resolve_budget(np.int64(10), 10) == 10
    assert parse_budget("0.5") == 0.5
    assert parse_budget("120") == 120
    for bad, match in [
        (0.0, r"budget fraction must be in \(0, 1\], got 0.0"),
        (1.5, r"budget fraction must be in \(0, 1\], got 1.5"),
        (20.0, r"got 20.0 \(for a count, pass an integer\)"),
        (float("nan"), r"budget fraction must be in \(0, 1\]"),
        (0, r"budget must be at least 1 episode, got 0"),
        (11, r"budget of 11 episodes is larger than the dataset \(10 episodes\)"),
        (True, r"budget must be a fraction"),
        ("half", r"budget must be a fraction"),
    ]:
        with pytest.raises(ConfigError, match=match):
            resolve_budget(bad, 10)
    with pytest.raises(ConfigError, match="no episodes"):
        resolve_budget(0.5, 0)
    with pytest.raises(ConfigError, match="got 'half'"):
        parse_budget("half")


def test_select_from_arrays_recovers_primitives_and_fills_the_tables():
    values, episode, segment, labels = clustered()
    run = select_from_arrays(values, episode, segment, 0.3, config=fixed_k())
    n = 240
    assert run.budget_episodes == 72
    assert run.selected.size == 72
    assert np.all(np.diff(run.selected) > 0)
    # primitives recover the true segment labels up to relabelling: a bijection
    got = run.segments.column("primitive").to_numpy()
    pairs = set(zip(labels.tolist(), got.tolist(), strict=True))
    assert len(pairs) == 5
    assert len({a for a, _ in pairs}) == 5
    assert len({b for _, b in pairs}) == 5
    ep = run.episodes.to_pydict()
    assert ep["episode_index"] == sorted(set(episode.tolist()))
    assert len(ep["episode_index"]) == n
    # bucket budgets respected, ranks are the kept ones, patterns match the primitives
    for i in range(n):
        assert ep["selected"][i] == (ep["rank"][i] < ep["bucket_budget"][i])
        assert ep["bucket_budget"][i] <= ep["bucket_size"][i]
    assert sum(ep["selected"]) == 72
    seg = run.segments.to_pydict()
    first = [
        p
        for e, s, p in zip(
            seg["episode_index"], seg["segment_index"], seg["primitive"], strict=True
        )
        if e == ep["episode_index"][0]
    ]
    assert ep["pattern"][0] == first
    # 6 templates -> 6 buckets; each bucket's medoid (distance 0) is kept
    assert run.patterns.num_patterns == 6
    med = [i for i in range(n) if ep["rank"][i] == 0]
    assert all(ep["distance"][i] == 0.0 for i in med)
    assert all(ep["selected"][i] for i in med if ep["bucket_budget"][i] > 0)
    dist = run.pattern_distribution
    assert sum(d["count"] for d in dist["before"]) == n
    assert sum(d["count"] for d in dist["after"]) == 72
    assert run.k == 5
    assert run.k_curve[0]["k"] == 5
    assert set(run.timings) >= {"pca", "primitives", "patterns", "allocation", "within_bucket"}


def test_k_search_curve_is_reported():
    values, episode, segment, _ = clustered(n_eps=300)
    cfg = SelectConfig(primitives=PrimitiveConfig(k_list=(2, 4, 5, 8), k_sample=0.5))
    run = select_from_arrays(values, episode, segment, 0.5, config=cfg)
    assert [e["k"] for e in run.k_curve] == [2, 4, 5, 8]
    best = max(run.k_curve, key=lambda e: (e["score"], -e["k"]))
    assert run.k == best["k"]
    for e in run.k_curve:
        assert set(e) == {"k", "J", "R", "score"}
        assert e["score"] == pytest.approx((1 - e["J"]) * np.log(e["R"]))


class _RecordingBar:
    """A tqdm-like bar that records what it is told."""

    def __init__(self, desc: str, total: int | None, log: list) -> None:
        self.desc, self.total, self.n, self.log = desc, total, 0, log

    def update(self, n: int = 1) -> None:
        self.n += n

    def set_postfix_str(self, text: str) -> None:
        self.log.append((self.desc, text))

    def close(self) -> None:
        self.log.append((self.desc, "closed"))


def test_the_k_means_bar_shows_each_candidate_as_it_is_tried():
    values, episode, segment, _ = clustered(n_eps=300)
    cfg = SelectConfig(primitives=PrimitiveConfig(k_list=(2, 4, 5, 8), k_sample=0.5))
    log: list = []
    bars: list = []

    def progress(desc: str, total: int | None = None, unit: str = "") -> _RecordingBar:
        bars.append(_RecordingBar(desc, total, log))
        return bars[-1]

    run = select_from_arrays(values, episode, segment, 0.5, config=cfg, progress=progress)
    shown = [text for desc, text in log if desc == "k-means" and text.startswith("K=")]
    assert shown == [f"K={e['k']}" for e in run.k_curve]  # before each fit, in order
    (kbar,) = [b for b in bars if b.desc == "k-means"]
    assert kbar.n == kbar.total  # every fit counted, the final one included
    assert ("k-means", "closed") in log


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_same_inputs_and_seed_give_identical_files(tmp_path):
    values, episode, segment, _ = clustered()
    features = SegmentFeatures.from_arrays(values, episode, segment)
    features.to_parquet(tmp_path / "features.parquet")
    cfg = SelectConfig(primitives=PrimitiveConfig(k_list=(3, 5, 7), k_sample=0.5), seed=3)
    a = select_from_features(tmp_path / "features.parquet", 0.4, config=cfg)
    b = select_from_features(features, 0.4, config=cfg)
    a.write(tmp_path / "a")
    b.write(tmp_path / "b")
    for name in ("selection.json", "episodes.parquet", "segments.parquet"):
        assert _digest(tmp_path / "a" / name) == _digest(tmp_path / "b" / name), name
    doc = json.loads((tmp_path / "a" / "selection.json").read_text())
    assert doc["selected_episodes"] == a.selected.tolist()
    assert doc["method"] == "sieve"
    assert doc["seed"] == 3
    assert doc["budget"] == 0.4
    assert doc["budget_episodes"] == 96
    assert doc["num_episodes"] == 240
    assert doc["config"]["primitives"]["k_list"] == [3, 5, 7]
    assert [e["k"] for e in doc["k_curve"]] == [3, 5, 7]
    assert set(doc["pattern_distribution"]) == {"before", "after"}
    timings = json.loads((tmp_path / "a" / "timings.json").read_text())
    assert "allocation" in timings
    table = pq.read_table(tmp_path / "a" / "episodes.parquet")
    for col in (
        "episode_index",
        "pattern",
        "bucket",
        "bucket_size",
        "bucket_budget",
        "rank",
        "distance",
        "selected",
    ):
        assert col in table.column_names


def test_ablations_and_options_are_recorded():
    values, episode, segment, _ = clustered()
    for cfg, name in [
        (fixed_k(transitions=False), "sieve-no-transitions"),
        (fixed_k(primitive_terms=False), "sieve-no-primitives"),
        (fixed_k(within="random"), "sieve-within-random"),
        (fixed_k(within="most-dissimilar", weights="mean"), "sieve-within-most-dissimilar"),
    ]:
        run = select_from_arrays(values, episode, segment, 50, config=cfg)
        assert run.method == name
        assert run.selected.size == 50
        assert run.to_method_result().info["k"] == 5
        assert run.extra["pca"]["products"] == "float32"
    # the PCA's product arithmetic is recorded; on these well-separated clusters both
    # arithmetics give the same selection
    run64 = select_from_arrays(values, episode, segment, 50, config=fixed_k(pca_products="float64"))
    assert run64.extra["pca"]["products"] == "float64"
    run32 = select_from_arrays(values, episode, segment, 50, config=fixed_k())
    np.testing.assert_array_equal(run64.selected, run32.selected)
    # every axis kept (256 >= the feature width): the recorded share is at most 1
    assert 0.999999 < run32.extra["pca"]["explained_variance"] <= 1.0


def test_bad_inputs_are_clear_errors():
    values, episode, segment, _ = clustered(n_eps=20)
    with pytest.raises(ConfigError, match=r"budget of 21 episodes is larger than the dataset"):
        select_from_arrays(values, episode, segment, 21, config=fixed_k())
    with pytest.raises(ConfigError, match=r"k=1000 is larger than the number of segments"):
        select_from_arrays(values, episode, segment, 0.5, config=fixed_k(k=1000))
    bad = values.copy()
    bad[3, 0] = np.nan
    with pytest.raises(FeaturesError, match=r"episode \d+ segment \d+ contain NaN or inf"):
        select_from_arrays(bad, episode, segment, 0.5)
    with pytest.raises(FeaturesError, match="empty"):
        select_from_arrays(np.zeros((0, 3)), [], [], 0.5)
    with pytest.raises(FeaturesError, match="appears more than once"):
        select_from_arrays(values[:2], [0, 0], [0, 0], 1)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"weights": "uniform"}, r"weights must be one of 'paper', 'mean', got 'uniform'"),
        ({"within": "far"}, r"within must be one of .*, got 'far' \(WithinConfig.order\)"),
        ({"transitions": False, "primitive_terms": False}, r"leave the exposure objective empty"),
        ({"seed": -1}, r"seed must be >= 0 and <= 4294967295, got -1"),
        ({"n_components": 0}, r"n_components must be >= 1 and <= 100000, got 0"),
        ({"allocation_backend": "gpu"}, r"allocation_backend must be one of"),
        ({"pca_products": "float16"}, r"pca_products must be one of 'float32', 'float64'"),
    ],
)
def test_config_validation(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        SelectConfig.from_options(**kwargs)


def test_from_options_and_unknown_option():
    cfg = SelectConfig.from_options(k=4, kmeans="sklearn", within="random", seed=2)
    assert cfg.primitives.k == 4
    assert cfg.within.order == "random"
    assert cfg.seed == 2
    with pytest.raises(ConfigError, match=r"unknown SIEVE option\(s\) \['colour'\]"):
        SelectConfig.from_options(colour="red")


def test_registered_methods_select_through_the_shared_interface():
    assert {"sieve", "sieve-no-transitions", "sieve-no-primitives"} <= set(available_methods())
    values, episode, segment, _ = clustered()
    features = SegmentFeatures.from_arrays(values, episode, segment)
    data = SelectionInput(episode_indices=features.episodes, features=features)
    res = make_method("sieve", k=5).select(data, 60, seed=0)
    direct = select_from_features(features, 60, config=fixed_k())
    np.testing.assert_array_equal(res.selected, direct.selected)
    assert res.info["k"] == 5
    assert res.segments is not None
    res_nt = make_method("sieve-no-transitions", k=5).select(data, 60, seed=0)
    assert res_nt.selected.size == 60
    with pytest.raises(ConfigError, match=r"fixes transitions=False"):
        make_method("sieve-no-transitions", transitions=True)
    with pytest.raises(ConfigError, match="budget must be an episode count"):
        make_method("sieve").select(data, 0.5, seed=0)
    with pytest.raises(ConfigError, match="needs segment features"):
        make_method("sieve").select(SelectionInput(episode_indices=features.episodes), 5, seed=0)


def test_select_from_a_lerobot_dataset(tmp_path):
    from factories import make_dataset

    # every episode: open, closed, open -> 3 segments; lengths vary
    root = make_dataset(tmp_path / "ds", n_episodes=12, with_video=False, seed=1)
    run = select_from_dataset(root, 0.5, config=fixed_k(k=3))
    assert run.selected.size == 6
    seg = run.segments.to_pydict()
    assert set(seg) >= {"episode_index", "segment_index", "start_frame", "end_frame", "primitive"}
    assert all(s < e for s, e in zip(seg["start_frame"], seg["end_frame"], strict=True))
    assert run.dataset is not None
    assert run.dataset["fingerprint"]
    run.write(tmp_path / "out")
    doc = json.loads((tmp_path / "out" / "selection.json").read_text())
    assert doc["dataset"]["path"] == str(root.resolve())
    assert doc["config"]["encoder"] == "proprio"


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("1.5", r"budget fraction must be in \(0, 1\], got 1.5"),
        ("0", "budget must be at least 1 episode"),
        ("-0.2", r"budget fraction must be in \(0, 1\]"),
        ("half", "budget must be a fraction in"),
    ],
)
def test_parse_budget_rejects_bad_values_before_any_work(text, match):
    from sieve.pipeline.run import parse_budget

    with pytest.raises(ConfigError, match=match):
        parse_budget(text)


def test_budget_larger_than_the_dataset_fails_before_segmenting(monkeypatch):
    import sieve.pipeline.run as selection
    from sieve.io.embedded import default_dataset_path

    def must_not_run(*args, **kwargs):
        raise AssertionError("segmentation/encoding ran before the budget was checked")

    monkeypatch.setattr(selection, "embed_dataset", must_not_run)
    with pytest.raises(
        ConfigError, match=r"budget of 500 episodes is larger than the dataset \(60"
    ):
        selection.select_from_dataset(default_dataset_path(), 500)

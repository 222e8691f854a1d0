"""Baselines (random, deminf, scizor) on a real LeRobot dataset whose bad episodes are known.

The dataset is written here: a point-mass pick-and-place task driven by a closed-loop
scripted expert. Clean episodes follow the expert; "noisy" ones execute the expert's action
plus Gaussian noise (recorded as executed, so state and action are consistent); "slow" ones
move at 40% of the speed; "dup" episodes are exact copies of clean ones.
"""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from factories import pick_place_episode
from sieve.errors import ConfigError, EpisodeDataError
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot.writer import LeRobotV3Writer
from sieve.io.selection_files import write_selection
from sieve.methods import SelectionInput, available_methods, make_method
from sieve.methods._dedup import _top_count, semdedup, spherical_kmeans
from sieve.methods._ksg import ksg_batch_scores
from sieve.methods._progress import TIME_BINS, sample_pairs

torch.set_num_threads(1)

FAST_DEMINF = {"hidden": (64, 64), "vae_steps": 400, "ksg_repeats": 2}
FAST_SCIZOR = {"hidden": (64, 64), "steps": 400}


@pytest.fixture(scope="module")
def quality(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[object, np.ndarray, list[tuple[int, int]]]:
    """(reader, kind per episode, (original, copy) pairs)."""
    rng = np.random.default_rng(7)
    kinds = ["clean"] * 24 + ["noisy"] * 8 + ["slow"] * 4
    episodes = [pick_place_episode(rng, k) for k in kinds]
    for i in range(4):
        episodes.append(episodes[i])
        kinds.append("dup")
    order = rng.permutation(len(episodes))
    episodes = [episodes[i] for i in order]
    kinds_arr = np.array([kinds[i] for i in order])
    where = {int(o): pos for pos, o in enumerate(order)}
    pairs = [(where[i], where[36 + i]) for i in range(4)]
    feats = {
        "observation.state": {"dtype": "float32", "shape": [10], "names": None},
        "action": {"dtype": "float32", "shape": [4], "names": None},
    }
    root = tmp_path_factory.mktemp("quality") / "ds"
    with LeRobotV3Writer(root, fps=10, features=feats) as writer:
        for s, a in episodes:
            writer.add_episode({"observation.state": s, "action": a}, task="pick and place")
    return open_dataset(root), kinds_arr, pairs


def _input(reader: object) -> SelectionInput:
    return SelectionInput(episode_indices=reader.episode_indices, reader=reader)  # type: ignore[attr-defined]


def test_registered() -> None:
    assert {"random", "deminf", "scizor"} <= set(available_methods())


@pytest.mark.parametrize("budget", [0, 1, 13, 40])
def test_random_exact_budget_and_seeded(quality, budget: int) -> None:
    reader, _, _ = quality
    method = make_method("random")
    a = method.select(_input(reader), budget, seed=3)
    b = make_method("random").select(_input(reader), budget, seed=3)
    assert len(a.selected) == budget == int(np.sum(a.episodes.column("selected").to_numpy()))
    assert np.array_equal(a.selected, b.selected)
    assert np.all(np.diff(a.selected) > 0)
    assert a.episodes.column("episode_index").to_pylist() == list(range(40))
    if 0 < budget < 40:
        c = make_method("random").select(_input(reader), budget, seed=4)
        assert not np.array_equal(a.selected, c.selected)


def test_budget_and_option_errors(quality) -> None:
    reader, _, _ = quality
    with pytest.raises(ConfigError, match=r"random: budget must be in \[0, 40\]"):
        make_method("random").select(_input(reader), 41, seed=0)
    with pytest.raises(ConfigError, match="budget must be an episode count"):
        make_method("random").select(_input(reader), 0.5, seed=0)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="random takes no options"):
        make_method("random", k=3)
    with pytest.raises(ConfigError, match="deminf: bad option"):
        make_method("deminf", z_dim=3)
    with pytest.raises(ConfigError, match="deminf: beta must be >= 0, got -1"):
        make_method("deminf", beta=-1)
    with pytest.raises(ConfigError, match="scizor: eps must be in"):
        make_method("scizor", eps=1.5)
    with pytest.raises(ConfigError, match=r"no column 'observation\.joints'"):
        make_method("deminf", state_key="observation.joints").select(_input(reader), 5, seed=0)
    with pytest.raises(ConfigError, match="needs the dataset's per-frame data"):
        make_method("scizor").select(SelectionInput(episode_indices=np.arange(4)), 2, seed=0)
    with pytest.raises(
        ConfigError, match=r"camera 'observation\.images\.top' is not in the dataset"
    ):
        make_method("scizor", camera="observation.images.top").select(_input(reader), 2, seed=0)


def _mean_by_kind(values: np.ndarray, kinds: np.ndarray) -> dict[str, float]:
    return {k: float(values[kinds == k].mean()) for k in np.unique(kinds)}


def test_deminf_ranks_noisy_below_clean_and_is_seeded(quality) -> None:
    reader, kinds, _ = quality
    a = make_method("deminf", **FAST_DEMINF).select(_input(reader), 20, seed=0)
    b = make_method("deminf", **FAST_DEMINF).select(_input(reader), 20, seed=0)
    score = a.episodes.column("score").to_numpy()
    assert np.array_equal(score, b.episodes.column("score").to_numpy())
    assert np.array_equal(a.selected, b.selected)
    assert len(a.selected) == 20
    means = _mean_by_kind(score, kinds)
    assert means["noisy"] < means["clean"], means
    # the selection keeps the top scores, and fewer noisy episodes than the pool holds
    sel = a.episodes.column("selected").to_numpy()
    assert score[sel].min() >= score[~sel].max()
    assert np.mean(kinds[sel] == "noisy") < np.mean(kinds == "noisy")
    # per-frame scores are z-scored over the pool: frame-weighted mean ~0
    lengths = a.episodes.column("num_frames").to_numpy()
    assert abs(np.sum(score * lengths) / lengths.sum()) < 0.05
    other = make_method("deminf", **FAST_DEMINF).select(_input(reader), 20, seed=1)
    assert not np.array_equal(score, other.episodes.column("score").to_numpy())


def test_scizor_flags_noise_slow_and_duplicates(quality, tmp_path) -> None:
    reader, kinds, pairs = quality
    method = make_method("scizor", **FAST_SCIZOR)
    a = method.select(_input(reader), 20, seed=0)
    b = make_method("scizor", **FAST_SCIZOR).select(_input(reader), 20, seed=0)
    assert a.episodes.equals(b.episodes)
    assert a.extra_tables["frame_mask"].equals(b.extra_tables["frame_mask"])
    assert len(a.selected) == 20

    ep = a.episodes
    score = ep.column("score").to_numpy()
    means = _mean_by_kind(score, kinds)
    assert means["noisy"] < means["clean"], means
    assert means["slow"] < means["clean"], means
    subop = _mean_by_kind(ep.column("suboptimal_fraction").to_numpy(), kinds)
    assert subop["noisy"] > subop["clean"], subop
    assert subop["slow"] > subop["clean"], subop

    # exact-duplicate pairs lose chunks to the duplicate filter; unpaired clean ones hardly
    dup = ep.column("duplicate_fraction").to_numpy()
    paired = {i for p in pairs for i in p}
    unpaired_clean = [i for i in range(40) if kinds[i] == "clean" and i not in paired]
    pair_flag = np.mean([max(dup[i], dup[j]) for i, j in pairs])
    assert pair_flag > 0.3, (pair_flag, dup)
    assert np.mean(dup[unpaired_clean]) < 0.1, dup

    # the frame masks agree with the per-episode table
    fm = a.extra_tables["frame_mask"]
    assert fm.num_rows == reader.num_frames
    keep = fm.column("keep").to_numpy(zero_copy_only=False)
    d = fm.column("duplicate").to_numpy(zero_copy_only=False)
    s = fm.column("suboptimal").to_numpy(zero_copy_only=False)
    assert np.array_equal(keep, ~(d | s))
    frame_ep = fm.column("episode_index").to_numpy()
    kept = np.bincount(frame_ep, weights=keep) / np.bincount(frame_ep)
    np.testing.assert_allclose(kept, score)
    sel = ep.column("selected").to_numpy()
    assert score[sel].min() >= score[~sel].max()

    # the shared writer stores the frame masks next to the episode table
    write_selection(tmp_path / "out", a, method="scizor", budget=20, seed=0, config={})
    assert pq.read_table(tmp_path / "out" / "frame_mask.parquet").equals(fm)
    doc = json.loads((tmp_path / "out" / "selection.json").read_text())
    assert doc["selected_episodes"] == a.selected.tolist()
    assert doc["scizor"]["frames"] == reader.num_frames
    assert set(method.timings_) >= {"dedup", "suboptimal"}


def test_with_camera_frames(tmp_path) -> None:
    """Both learned baselines run on decoded video frames when a camera is named."""
    from factories import DEFAULT_CAMERA, make_dataset

    reader = open_dataset(make_dataset(tmp_path / "ds", n_episodes=6, image_size=(16, 16)))
    data = _input(reader)
    s = make_method("scizor", camera=DEFAULT_CAMERA, steps=30, hidden=(16,)).select(data, 3, seed=0)
    d = make_method(
        "deminf", camera=DEFAULT_CAMERA, vae_steps=30, hidden=(16,), ksg_repeats=1
    ).select(data, 3, seed=0)
    assert len(s.selected) == len(d.selected) == 3
    assert s.extra_tables["frame_mask"].num_rows == reader.num_frames
    assert np.all(np.isfinite(d.episodes.column("score").to_numpy()))


def test_nan_in_episode_names_it(tmp_path) -> None:
    feats = {
        "observation.state": {"dtype": "float32", "shape": [2], "names": None},
        "action": {"dtype": "float32", "shape": [2], "names": None},
    }
    root = tmp_path / "nan"
    with LeRobotV3Writer(root, fps=10, features=feats) as w:
        for ep in range(3):
            s = np.ones((12, 2), np.float32)
            if ep == 2:
                s[5, 1] = np.nan
            w.add_episode({"observation.state": s, "action": s.copy()}, task="t")
    with pytest.raises(
        EpisodeDataError, match=r"episode 2: column 'observation\.state' contains NaN"
    ):
        make_method("deminf").select(_input(open_dataset(root)), 1, seed=0)


def test_ksg_batch_scores_follow_dependence() -> None:
    """Samples whose action is independent noise score lower than deterministic ones."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(400, 2, generator=g)
    y = x.clone()
    y[200:] = torch.randn(200, 2, generator=g)
    s = ksg_batch_scores(x, y, (5, 6, 7)).numpy()
    assert s[:200].mean() > s[200:].mean() + 1.0


def test_semdedup_flags_exact_copies_and_counts_like_percentile() -> None:
    rng = np.random.default_rng(0)
    for n, eps in [(2, 0.05), (10, 0.05), (101, 0.05), (57, 0.15)]:
        m = rng.random(n)
        assert _top_count(n, eps) == int(np.sum(m > np.percentile(m, 100 * (1 - eps))))
    x = rng.normal(size=(200, 8))
    x[150:] = x[:50]  # 50 exact copies
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    labels, centers = spherical_kmeans(x, 2, niter=50, rng=rng)
    _, dup = semdedup(x, labels, centers, eps=0.25, order="hard", scope="global", rng=rng)
    assert dup.sum() == 50
    assert np.all(dup[:50] ^ dup[150:])  # one of each copy pair


def test_pair_sampler_labels_match_gaps() -> None:
    rng = np.random.default_rng(0)
    lengths = np.array([30, 200, 80])
    ep, t0, t1, cls = sample_pairs(lengths, 10.0, TIME_BINS, 5000, rng)
    assert np.all((t0 >= 0) & (t0 <= t1) & (t1 < lengths[ep]))
    gap = (t1 - t0) / 10.0
    for c, (lo, hi) in enumerate(TIME_BINS):
        g = gap[cls == c]
        assert np.all((g > lo) | (c == 0))
        assert np.all(g <= hi)
    assert set(np.unique(cls)) == set(range(len(TIME_BINS)))


def test_cli_select_with_baseline(quality, tmp_path) -> None:
    """`sieve select DATASET --method scizor --method-opt ...` writes the shared files."""
    from sieve.cli import main

    reader, _, _ = quality
    out = tmp_path / "sel"
    argv = [
        "select",
        str(reader.root),
        "--budget",
        "0.25",
        "--out",
        str(out),
        "--method",
        "scizor",
        "--method-opt",
        "steps=50",
        "--method-opt",
        "hidden=[16]",
        "--gripper",
        "action[-1]",
    ]
    assert main(argv) == 0
    doc = json.loads((out / "selection.json").read_text())
    assert doc["method"] == "scizor"
    assert len(doc["selected_episodes"]) == 10
    assert doc["config"]["steps"] == 50
    table = pq.read_table(out / "episodes.parquet")
    assert table.column("selected").to_pylist().count(True) == 10
    assert (out / "frame_mask.parquet").is_file()


def test_downsample_block_means() -> None:
    from sieve.methods._frames import downsample

    img = np.arange(4 * 6 * 3, dtype=np.uint8).reshape(1, 4, 6, 3)
    out = downsample(img, 2).reshape(2, 2, 3)
    expect = img[0].astype(np.float64).reshape(2, 2, 2, 3, 3).mean(axis=(1, 3)) / 255.0
    np.testing.assert_allclose(out, expect, rtol=1e-6)

"""Meta-World generator: real roll-outs, a real dataset written to tmp_path and read back."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from sieve.cli import main as sieve_main
from sieve.errors import ConfigError, DatasetFormatError
from sieve.io.dispatch import open_dataset
from sieve.sim.generate import CAMERA_KEY, LABELS_PATH, generate_metaworld_dataset, load_labels
from sieve.sim.metaworld_env import STATE_NAMES, expert_policy, make_env, rollout
from sieve.sim.quality import (
    LABELS,
    BreakOff,
    EpisodePlan,
    GaussianNoise,
    QualityMix,
    assign_labels,
    parse_mix,
)

TASK = "pick-place-v3"


def _flips(actions: np.ndarray) -> int:
    closed = actions[:, 3] > 0
    return int(np.sum(closed[1:] != closed[:-1]))


def test_clean_expert_rollout_grasps_and_releases() -> None:
    with make_env(TASK, seed=0, render=True, image_size=32) as env:
        ro = rollout(env, expert_policy(TASK), max_steps=300, render=True, release_steps=15)
    assert ro.success
    assert ro.ended_by == "release"
    assert ro.states.shape == (ro.length, 39)
    assert ro.actions.shape == (ro.length, 4)
    assert ro.frames is not None
    assert ro.frames.shape == (ro.length, 32, 32, 3)
    assert ro.frames.dtype == np.uint8
    assert ro.frames.std() > 5
    assert np.abs(ro.actions).max() <= 1.0  # clipped (the expert emits up to ~10)
    assert np.abs(ro.actions[:, :3]).max() == pytest.approx(1.0)  # ... and does saturate
    # open -> closed (grasp) -> open (release): exactly two flips of the gripper effort
    closed = ro.actions[:, 3] > 0
    assert _flips(ro.actions) == 2
    assert not closed[0]
    assert not closed[-1]
    assert closed.any()
    assert ro.success_step is not None
    assert closed[ro.success_step]


def test_layouts_follow_the_seed_and_leave_global_random_alone() -> None:
    state = np.random.get_state()[1].copy()  # noqa: NPY002 (checks the global state)
    with make_env(TASK, seed=3) as a, make_env(TASK, seed=3) as b, make_env(TASK, seed=4) as c:
        oa = [a.reset()[0] for _ in range(3)]
        ob = [b.reset()[0] for _ in range(3)]
        oc = c.reset()[0]
        assert all(np.array_equal(x, y) for x, y in zip(oa, ob, strict=True))
        assert not np.allclose(oa[0][4:7], oa[1][4:7])  # a fresh object position per reset
        assert not np.allclose(oa[0][4:7], oc[4:7])
        assert np.array_equal(a.reset(seed=11)[0], c.reset(seed=11)[0])  # explicit layout
    assert np.array_equal(np.random.get_state()[1], state)  # noqa: NPY002


def test_noisy_actions_differ_from_the_expert_by_sigma() -> None:
    sigma = 0.2
    expert = expert_policy(TASK)
    with make_env(TASK, seed=1) as env:
        clean = rollout(env, expert, max_steps=200, layout_seed=5, stop_on_success=False)
        noisy = rollout(
            env,
            expert,
            max_steps=200,
            layout_seed=5,
            stop_on_success=False,
            corruption=GaussianNoise(sigma),
            rng=np.random.default_rng(0),
        )
    for ro, want in ((clean, 0.0), (noisy, sigma)):
        end = ro.length
        proposed = np.clip([expert(s.astype(np.float64)) for s in ro.states[:end]], -1, 1)
        resid = ro.actions[:end, :3] - proposed[:, :3]
        # the gripper channel is never perturbed
        assert np.mean(np.abs(ro.actions[:end, 3] - proposed[:, 3]) < 1e-6) > 0.97
        # entries far from the clip limits carry the noise unchanged
        free = np.abs(proposed[:, :3]) < 0.3
        r = resid[free]
        assert r.size > 200
        if want == 0.0:
            assert np.mean(np.abs(r) < 1e-4) > 0.97
        else:
            assert np.std(r) == pytest.approx(sigma, rel=0.15)
            assert abs(np.mean(r)) < 0.05


def test_failed_break_off_never_succeeds_and_flips_add_segments() -> None:
    expert = expert_policy(TASK)
    mix = QualityMix(fractions={"failed": 0.5, "gripper-flip": 0.5}, flip_count=(2, 2))
    with make_env(TASK, seed=2) as env:
        clean = rollout(env, expert, max_steps=300, layout_seed=7, release_steps=15)
        closed = clean.actions[:, 3] > 0.3
        plan = EpisodePlan(clean.length, int(np.argmax(closed)), clean.success_step)
        runs = {}
        for label in ("failed", "gripper-flip"):
            rng = np.random.default_rng(1)
            c = mix.make_corruption(label, rng, plan)
            runs[label] = (
                c,
                rollout(
                    env,
                    expert,
                    max_steps=300,
                    layout_seed=7,
                    corruption=c,
                    rng=rng,
                    release_steps=15,
                ),
            )
    c, failed = runs["failed"]
    assert isinstance(c, BreakOff)
    assert not failed.success
    assert failed.ended_by == "corruption"
    assert plan.grasp_step < c.at < plan.success_step  # breaks off during the carry
    _, flipped = runs["gripper-flip"]
    assert _flips(flipped.actions) >= _flips(clean.actions) + 2  # each toggle adds flips


def test_quality_mix_counts_and_validation() -> None:
    mix = QualityMix(fractions=parse_mix("clean=0.5,noisy=0.25,near-duplicate=0.25"))
    assert mix.counts(10) == {"clean": 5, "noisy": 3, "near-duplicate": 2}
    assert sum(mix.counts(7).values()) == 7
    for s in range(20):
        labels = assign_labels(mix, 6, np.random.default_rng(s))
        assert labels.index("clean") < labels.index("near-duplicate")
    with pytest.raises(ConfigError, match="sum to 1"):
        QualityMix(fractions={"clean": 0.5, "noisy": 0.2})
    with pytest.raises(ConfigError, match=r"unknown quality label\(s\) \['shaky'\]"):
        QualityMix(fractions={"clean": 0.5, "shaky": 0.5})
    with pytest.raises(ConfigError, match="need at least one other label"):
        QualityMix(fractions={"near-duplicate": 1.0})
    with pytest.raises(ConfigError, match="slow_scale"):
        QualityMix(slow_scale=(0.8, 0.2))
    with pytest.raises(ConfigError, match="label=fraction"):
        parse_mix("clean")
    with pytest.raises(ConfigError, match="unknown Meta-World task 'pick-plaec-v3'"):
        make_env("pick-plaec-v3", seed=0)


def test_generated_dataset_reads_back_with_hidden_labels(tmp_path) -> None:
    root = tmp_path / "mw"
    mix = QualityMix(fractions={"clean": 0.5, "noisy": 0.25, "near-duplicate": 0.25})
    seen: list[dict] = []
    generate_metaworld_dataset(
        root,
        tasks=[TASK, "assembly-v3"],
        episodes_per_task={TASK: 3, "assembly-v3": 1},
        mix=mix,
        seed=0,
        image_size=32,
        max_steps=150,
        progress=seen.append,
    )
    reader = open_dataset(root)
    assert reader.version == "v3.0"
    assert reader.num_episodes == 4
    assert len(seen) == 4
    assert reader.fps == 80
    assert reader.features["observation.state"].shape == (39,)
    assert reader.features["observation.state"].names == STATE_NAMES
    assert reader.features["action"].names == ["x", "y", "z", "gripper"]
    assert reader.cameras == [CAMERA_KEY]

    labels = load_labels(root).to_pylist()
    assert [r["episode_index"] for r in labels] == list(range(4))
    assert [r["task"] for r in labels] == [TASK] * 3 + ["assembly-v3"]
    assert {r["quality"] for r in labels[:3]} == {"clean", "noisy", "near-duplicate"}
    for rec in labels:
        ep = rec["episode_index"]
        data = reader.read_episode(ep)
        assert data["action"].shape == (rec["length"], 4)
        assert np.abs(data["action"]).max() <= 1.0
        assert reader.episode_task(ep) == rec["task_text"]
        frames = reader.read_frames(ep, CAMERA_KEY, [0, rec["length"] - 1])
        assert frames.shape == (2, 32, 32, 3)
        assert rec["success"]  # solvable layouts: clean, noisy and copies all succeed
        if rec["quality"] == "clean":
            assert _flips(data["action"]) == 2
        if rec["quality"] == "near-duplicate":
            src = labels[rec["source_episode"]]
            assert src["quality"] == "clean"
            assert src["layout_seed"] == rec["layout_seed"]
            src_state = reader.read_episode(src["episode_index"])["observation.state"]
            # same layout: identical first observation, nearly the same path
            np.testing.assert_array_equal(data["observation.state"][0], src_state[0])
        json.loads(rec["corruption"])

    # the labels are not in the data: only LeRobot's own columns are stored per frame
    data_files = sorted((root / "data").rglob("*.parquet"))
    cols = set(pq.read_schema(data_files[0]).names)
    assert cols == {
        "observation.state",
        "action",
        "timestamp",
        "frame_index",
        "episode_index",
        "index",
        "task_index",
    }
    assert set(reader.numeric_columns) == {"observation.state", "action"}
    assert (root / LABELS_PATH).is_file()


def test_same_seed_same_data_and_other_seed_differs(tmp_path) -> None:
    mix = QualityMix(fractions={"clean": 0.5, "hesitant": 0.5})

    def make(name: str, seed: int, workers: int = 1) -> tuple[list[np.ndarray], list[dict]]:
        root = tmp_path / name
        generate_metaworld_dataset(
            root,
            tasks=[TASK],
            episodes_per_task=2,
            mix=mix,
            seed=seed,
            image_size=16,
            max_steps=40,
            solvable_layouts=False,
            workers=workers,
        )
        reader = open_dataset(root)
        arrays = [
            np.concatenate([d["observation.state"], d["action"]], axis=1)
            for _, d in reader.iter_episodes()
        ]
        return arrays, load_labels(root).to_pylist()

    a, la = make("a", 5)
    b, lb = make("b", 5, workers=2)  # two processes: the same episodes
    c, _ = make("c", 6)  # another seed: other layouts
    assert la == lb
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0][0], c[0][0])


def test_cli_generate_writes_dataset(tmp_path, capsys) -> None:
    out = tmp_path / "cli"
    code = sieve_main(
        [
            "generate",
            "metaworld",
            "--out",
            str(out),
            "--tasks",
            TASK,
            "--episodes-per-task",
            "2",
            "--mix",
            "clean=0.5,slow=0.5",
            "--image-size",
            "16",
            "--max-steps",
            "30",
            "--any-layout",
        ]
    )
    assert code == 0
    assert "2 episodes" in capsys.readouterr().out
    assert sorted(r["quality"] for r in load_labels(out).to_pylist()) == ["clean", "slow"]
    assert sieve_main(["generate", "metaworld", "--out", str(out), "--tasks", TASK]) == 1
    assert "already exists" in capsys.readouterr().err
    with pytest.raises(DatasetFormatError, match="not made by `sieve generate metaworld`"):
        load_labels(tmp_path)


def test_every_label_changes_the_expert_demo() -> None:
    expert = expert_policy(TASK)
    mix = QualityMix(fractions={label: 1 / len(LABELS) for label in LABELS})
    with make_env(TASK, seed=0) as env:
        clean = rollout(env, expert, max_steps=400, layout_seed=3, release_steps=15)
        closed = clean.actions[:, 3] > 0.3
        plan = EpisodePlan(clean.length, int(np.argmax(closed)), clean.success_step)
        for label in LABELS:
            rng = np.random.default_rng(4)
            c = mix.make_corruption(label, rng, plan)
            ro = rollout(
                env, expert, max_steps=400, layout_seed=3, corruption=c, rng=rng, release_steps=15
            )
            np.testing.assert_array_equal(ro.states[0], clean.states[0])  # same layout
            assert np.abs(ro.actions).max() <= 1.0
            n = min(ro.length, clean.length)
            same = ro.length == clean.length and np.array_equal(ro.actions, clean.actions)
            assert same == (label == "clean"), label
            if label == "slow":
                assert ro.length > clean.length
            if label == "wrong-order":
                assert _flips(ro.actions) == _flips(clean.actions) + 2
            assert n > 0

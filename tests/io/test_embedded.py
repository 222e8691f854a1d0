"""The embedded default dataset: present, readable, labelled, small, and reproducible."""

from __future__ import annotations

from collections import Counter

import numpy as np

from sieve.io.dispatch import open_dataset
from sieve.io.embedded import default_dataset_path, default_labels_path
from sieve.sim.generate import load_labels
from sieve.sim.metaworld_env import TASKS, expert_policy, make_env, rollout
from sieve.sim.quality import LABELS


def test_embedded_dataset_is_a_small_labelled_lerobot_v3_dataset() -> None:
    root = default_dataset_path()
    reader = open_dataset(root)
    assert reader.version == "v3.0"
    assert reader.num_episodes == 60
    assert reader.cameras == ["observation.images.main"]
    size = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    assert size < 8 * 2**20
    assert default_labels_path().is_file()
    labels = load_labels(root).to_pylist()
    assert [r["episode_index"] for r in labels] == list(reader.episode_indices)
    assert Counter(r["task"] for r in labels) == dict.fromkeys(TASKS, 12)
    assert set(r["quality"] for r in labels) == set(LABELS)
    # layouts are solvable: every clean demonstration succeeds, every failed one does not
    assert all(r["success"] for r in labels if r["quality"] == "clean")
    assert not any(r["success"] for r in labels if r["quality"] == "failed")
    for rec in labels[::7]:
        ep = rec["episode_index"]
        assert reader.episode_length(ep) == rec["length"]
        assert reader.episode_task(ep) == rec["task_text"]
        frames = reader.read_frames(ep, "observation.images.main", [0])
        assert frames.shape == (1, 64, 64, 3)


def test_embedded_clean_episode_is_reproduced_by_the_generator() -> None:
    root = default_dataset_path()
    rec = next(r for r in load_labels(root).to_pylist() if r["quality"] == "clean")
    stored = open_dataset(root).read_episode(rec["episode_index"])
    with make_env(rec["task"], seed=0) as env:
        ro = rollout(
            env,
            expert_policy(rec["task"]),
            max_steps=400,
            layout_seed=rec["layout_seed"],
            release_steps=15,
        )
    np.testing.assert_array_equal(ro.states, stored["observation.state"])
    np.testing.assert_array_equal(ro.actions, stored["action"])

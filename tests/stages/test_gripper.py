"""Gripper specs, signal extraction, auto-detection and the dataset-range threshold."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from factories import make_dataset
from sieve.errors import ConfigError, EpisodeDataError
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot.writer import LeRobotV3Writer
from sieve.stages.gripper import (
    GripperSpec,
    IndexRange,
    dataset_signal_range,
    detect_gripper,
    extract_signal,
    feature_dim_names,
    midpoint_threshold,
    parse_gripper_spec,
)

# -- parsing --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "spec"),
    [
        ("action[-1]", GripperSpec("action", (-1,))),
        ("observation.state[7]", GripperSpec("observation.state", (7,))),
        (
            "observation.state[7:13,29:35]",
            GripperSpec("observation.state", (IndexRange(7, 13), IndexRange(29, 35))),
        ),
        ("gripper", GripperSpec("gripper")),
        ("observation.state[3:]", GripperSpec("observation.state", (IndexRange(3, None),))),
        ("observation.state[:-2, 0]", GripperSpec("observation.state", (IndexRange(None, -2), 0))),
        ("  action [ 3 ] ", GripperSpec("action", (3,))),
    ],
)
def test_parse(text: str, spec: GripperSpec) -> None:
    assert parse_gripper_spec(text) == spec
    # str() round-trips through the parser
    assert parse_gripper_spec(str(spec)) == spec


def test_str_is_canonical() -> None:
    assert str(parse_gripper_spec("observation.state[7:13, 29:35]")) == (
        "observation.state[7:13,29:35]"
    )
    assert str(parse_gripper_spec("action[-1]")) == "action[-1]"


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("action[1:x]", "cannot parse index '1:x'"),
        ("action[]", "cannot parse index ''"),
        ("action[1:2:3]", "cannot parse index '1:2:3'"),
        ("action[1]]", "cannot parse gripper spec"),
        ("[3]", "cannot parse gripper spec"),
        ("", "cannot parse gripper spec"),
    ],
)
def test_parse_errors(text: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        parse_gripper_spec(text)


def test_spec_validation() -> None:
    with pytest.raises(ConfigError, match="must not contain brackets"):
        GripperSpec("a[1]")
    with pytest.raises(ConfigError, match="gripper index must be an int or IndexRange"):
        GripperSpec("action", (1.5,))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="non-empty tuple or None"):
        GripperSpec("action", ())


# -- extraction -----------------------------------------------------------------------------


def test_extract_single_index_negative_and_scalar() -> None:
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    assert extract_signal({"action": a}, "action[-1]").tolist() == [3.0, 7.0, 11.0]
    assert extract_signal({"action": a}, "action[1]").tolist() == [1.0, 5.0, 9.0]
    g = np.array([0.0, 1.0, 0.5])
    out = extract_signal({"gripper": g}, "gripper")
    assert out.dtype == np.float64
    assert out.tolist() == [0.0, 1.0, 0.5]
    assert extract_signal({"gripper": g[:, None]}, "gripper").tolist() == [0.0, 1.0, 0.5]


def test_extract_dexterous_ranges_are_averaged() -> None:
    rng = np.random.default_rng(0)
    state = rng.normal(size=(20, 40))
    out = extract_signal({"observation.state": state}, "observation.state[7:13,29:35]")
    expected = np.concatenate([state[:, 7:13], state[:, 29:35]], axis=1).mean(axis=1)
    np.testing.assert_allclose(out, expected)
    # a dimension named twice counts once
    twice = extract_signal({"observation.state": state}, "observation.state[7,7,8]")
    np.testing.assert_allclose(twice, state[:, 7:9].mean(axis=1))


def test_extract_missing_column_lists_numeric_columns() -> None:
    data = {"observation.state": np.zeros((3, 4)), "action": np.zeros((3, 2))}
    with pytest.raises(
        EpisodeDataError,
        match=r"gripper column 'act' not found in episode 4; numeric columns: "
        r"observation.state, action",
    ):
        extract_signal(data, "act[0]", episode_index=4)


def test_extract_index_out_of_range_names_width() -> None:
    data = {"action": np.zeros((3, 4))}
    with pytest.raises(EpisodeDataError, match=r"index 4 is out of range .* has width 4"):
        extract_signal(data, "action[4]")
    with pytest.raises(EpisodeDataError, match=r"index -5 is out of range .* has width 4"):
        extract_signal(data, "action[-5]")
    with pytest.raises(EpisodeDataError, match=r"range 2:9 is out of range .* has width 4"):
        extract_signal(data, "action[2:9]")
    with pytest.raises(EpisodeDataError, match=r"range 3:3 selects no dimension"):
        extract_signal(data, "action[3:3]")


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_extract_non_finite_names_episode_and_frame(bad: float) -> None:
    a = np.zeros((10, 4))
    a[6, 3] = bad
    a[8, 3] = bad
    with pytest.raises(
        EpisodeDataError,
        match=rf"gripper signal action\[-1\] in episode 2 is {bad} at frame 6 \(2 non-finite",
    ):
        extract_signal({"action": a}, "action[-1]", episode_index=2)
    # a NaN in a dimension that is not part of the spec does not matter
    a[:, 3] = 0.0
    a[1, 0] = bad
    assert np.isfinite(extract_signal({"action": a}, "action[-1]")).all()


def test_extract_non_numeric_column() -> None:
    with pytest.raises(EpisodeDataError, match="is not numeric"):
        extract_signal({"task": np.array(["a", "b"])}, "task")


def test_feature_dim_names_formats() -> None:
    assert feature_dim_names(["x", "gripper"], 2) == ["x", "gripper"]
    assert feature_dim_names({"motors": ["a", "b", "gripper"]}, 3) == ["a", "b", "gripper"]
    assert feature_dim_names([["a", "b"], ["c"]], 3) == ["a", "b", "c"]
    assert feature_dim_names(["a", "b"], 3) is None
    assert feature_dim_names(None, 3) is None


def test_midpoint() -> None:
    assert midpoint_threshold(-1.0, 1.0) == 0.0
    assert midpoint_threshold(0.0, 0.08) == pytest.approx(0.04)


# -- on datasets written to disk -------------------------------------------------------------


def test_detect_prefers_action_gripper_names(tmp_path: Path) -> None:
    reader = open_dataset(make_dataset(tmp_path / "ds", n_episodes=2, with_video=False))
    found = detect_gripper(reader)
    assert found.spec == GripperSpec("action", (3,))
    assert found.reason == "using action[3] (feature names contain 'gripper': 'gripper')"


def test_detect_uses_state_names_when_action_has_none(tmp_path: Path) -> None:
    root = _write(
        tmp_path / "ds",
        {
            "observation.state": {"dtype": "float32", "shape": [3], "names": ["a", "b", "c"]},
            "action": {"dtype": "float32", "shape": [3], "names": None},
            "observation.hand": {
                "dtype": "float32",
                "shape": [4],
                "names": {"motors": ["thumb", "gripper_1", "gripper_2", "wrist"]},
            },
        },
    )
    found = detect_gripper(open_dataset(root))
    assert str(found.spec) == "observation.hand[1,2]"
    assert "'gripper_1', 'gripper_2'" in found.reason


def test_detect_uses_a_key_named_gripper(tmp_path: Path) -> None:
    root = _write(
        tmp_path / "ds",
        {
            "observation.state": {"dtype": "float32", "shape": [3], "names": None},
            "observation.gripper": {"dtype": "float32", "shape": [1], "names": None},
        },
    )
    found = detect_gripper(open_dataset(root))
    assert found.spec == GripperSpec("observation.gripper")
    assert found.reason == "using observation.gripper (feature key contains 'gripper')"


def test_detect_nothing_lists_numeric_columns(tmp_path: Path) -> None:
    reader = open_dataset(
        make_dataset(tmp_path / "ds", n_episodes=2, with_video=False, gripper_names=False)
    )
    with pytest.raises(ConfigError, match=r"no end-effector signal found") as info:
        detect_gripper(reader)
    msg = str(info.value)
    assert "observation.state [8]" in msg
    assert "action [4]" in msg
    # the suggestions are the dataset's own dimensions that flip like a gripper, named
    assert "The dimensions that move most like a gripper: action[3] ('delta_3'" in msg
    assert "observation.state[7] ('joint_7'" in msg
    assert "--gripper 'action[3]'" in msg


def test_dataset_signal_range_streams_all_episodes(tmp_path: Path) -> None:
    reader = open_dataset(make_dataset(tmp_path / "ds", n_episodes=3, with_video=False))
    assert dataset_signal_range(reader, "action[-1]") == (-1.0, 1.0)
    assert dataset_signal_range(reader, "observation.state[-1]") == (0.0, 1.0)


def test_dataset_signal_range_names_episode_with_nan(tmp_path: Path) -> None:
    def poison(ep: int, data: dict[str, np.ndarray]) -> None:
        if ep == 1:
            data["action"][7, 3] = np.nan

    root = _write(
        tmp_path / "ds",
        {"action": {"dtype": "float32", "shape": [4], "names": None}},
        edit=poison,
    )
    with pytest.raises(EpisodeDataError, match=r"action\[3\] in episode 1 is nan at frame 7"):
        dataset_signal_range(open_dataset(root), "action[3]")


def _write(
    root: Path,
    features: dict[str, dict[str, Any]],
    *,
    n_episodes: int = 2,
    length: int = 20,
    edit: Callable[[int, dict[str, np.ndarray]], None] | None = None,
) -> Path:
    """A small v3.0 dataset with the given numeric features (random values)."""
    rng = np.random.default_rng(0)
    # the writer computes stats over the bad values: silence numpy there
    with np.errstate(invalid="ignore"), LeRobotV3Writer(root, fps=10, features=features) as writer:
        for ep in range(n_episodes):
            data = {
                name: rng.normal(size=(length, *spec["shape"])).astype(np.float32)
                for name, spec in features.items()
            }
            if edit is not None:
                edit(ep, data)
            writer.add_episode(data, task="task")
    return root

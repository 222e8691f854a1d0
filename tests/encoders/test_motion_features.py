"""The proprio encoder's motion features (``features="motion"``) on recordings made in
sessions whose idle joints rest at a per-session offset (issue 37, item 4)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sieve.cli import build_parser, main
from sieve.cli._common import encoder_options
from sieve.encoders.proprio import ProprioEncoder
from sieve.errors import ConfigError
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot.reader import LeRobotReader
from sieve.io.lerobot.writer import LeRobotV3Writer
from sieve.sim.session_offsets import (
    GRIPPER_SPEC,
    SessionPool,
    primitive_agreement,
    write_session_pool,
)


@pytest.fixture(scope="module")
def session_pool(tmp_path_factory: pytest.TempPathFactory) -> SessionPool:
    # 40 episodes in sessions of 10, 20 and 10; 4 motion classes; idle offsets of scale 0.6
    return write_session_pool(tmp_path_factory.mktemp("sessions") / "ds", seed=0)


def test_default_features_split_primitives_by_session(session_pool: SessionPool) -> None:
    # the problem, documented: absolute poses carry the session into every segment
    got = primitive_agreement(session_pool, "pose")
    assert got["nmi_session"] > 0.5
    assert got["nmi_motion"] < 0.25
    assert got["nmi_session"] > got["nmi_motion"] + 0.4


def test_motion_features_follow_motion(session_pool: SessionPool) -> None:
    got = primitive_agreement(session_pool, "motion")
    assert got["nmi_motion"] > 0.7
    assert got["ari_motion"] > 0.6
    assert got["nmi_session"] < 0.1
    assert abs(got["ari_session"]) < 0.1


def test_idle_dimensions_stay_small(session_pool: SessionPool) -> None:
    reader = open_dataset(session_pool.root)
    enc = ProprioEncoder(features="motion").fit(reader, session_pool.spans)
    rows = np.concatenate(
        [enc.encode_episode(reader, ep, session_pool.spans[ep]) for ep in session_pool.spans]
    )
    spread = dict(zip(enc.feature_names_, rows.std(axis=0).tolist(), strict=True))
    moving = [spread[f"observation.state[{i}]@end-start"] for i in range(6)]
    idle = [spread[f"observation.state[{i}]@end-start"] for i in range(8, 16)]
    # noise of 0.005 on a joint that rests is not standardised up to unit variance (it
    # would be 1 with a scale of its own)
    assert min(moving) > 0.5
    assert max(idle) < 0.1


def _write(root: Path, episodes: list[dict[str, np.ndarray]]) -> Path:
    feats = {
        "observation.state": {"dtype": "float32", "shape": [4], "names": None},
        "action": {"dtype": "float32", "shape": [2], "names": None},
    }
    with LeRobotV3Writer(root, fps=10, features=feats) as w:
        for data in episodes:
            w.add_episode(data, task="t")
    return root


def test_motion_features_ignore_a_constant_added_to_a_segment(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    episodes = [
        {
            "observation.state": np.cumsum(rng.normal(size=(30, 4)), axis=0).astype(np.float32),
            "action": rng.normal(size=(30, 2)).astype(np.float32),
        }
        for _ in range(4)
    ]
    spans = {ep: [(0, 12), (12, 30)] for ep in range(4)}
    shifted = [{k: v.copy() for k, v in data.items()} for data in episodes]
    # a constant on one dimension of one segment, on every dimension of another
    shifted[1]["observation.state"][12:30, 2] += 5.0
    shifted[3]["observation.state"][0:12] += np.float32([1.0, -2.0, 3.0, 0.5])
    shifted[2]["action"][0:12, 1] -= 4.0
    a = open_dataset(_write(tmp_path / "a", episodes))
    b = open_dataset(_write(tmp_path / "b", shifted))

    def encoded(reader: LeRobotReader, features: str) -> np.ndarray:
        enc = ProprioEncoder(features=features).fit(reader, spans)
        return np.concatenate([enc.encode_episode(reader, ep, spans[ep]) for ep in spans])

    np.testing.assert_allclose(encoded(a, "motion"), encoded(b, "motion"), atol=2e-5)
    assert np.abs(encoded(a, "pose") - encoded(b, "pose")).max() > 0.5


def test_settings_and_names(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    data = {
        "observation.state": rng.normal(size=(20, 4)).astype(np.float32),
        "action": rng.normal(size=(20, 2)).astype(np.float32),
    }
    reader = open_dataset(_write(tmp_path / "ds", [data, data]))
    spans = {0: [(0, 10), (10, 20)], 1: [(0, 20)]}
    pose = ProprioEncoder().fit(reader, spans)
    motion = ProprioEncoder(features="motion").fit(reader, spans)
    assert "features" not in pose.settings  # the default's settings are as before
    assert motion.settings["features"] == "motion"
    assert motion.dim == pose.dim - 6  # 4 statistics per dimension instead of 5
    assert motion.feature_names_[:2] == [
        "observation.state[0]@middle-start",
        "observation.state[1]@middle-start",
    ]
    with pytest.raises(ConfigError, match="pose, motion"):
        ProprioEncoder(features="velocity")


def test_cli_flag(tmp_path: Path) -> None:
    pool = write_session_pool(tmp_path / "ds", sessions=(3, 3))
    argv = ["select", str(pool.root), "--budget", "0.5", "--gripper", GRIPPER_SPEC]
    assert main([*argv, "--proprio-features", "motion", "--out", str(tmp_path / "o")]) == 0
    written = json.loads((tmp_path / "o" / "selection.json").read_text())
    assert written["config"]["encoder_options"]["features"] == "motion"
    image = build_parser().parse_args(
        [
            "select",
            "ds",
            "--budget",
            "0.5",
            "--out",
            "o",
            "--encoder",
            "image",
            "--proprio-features",
            "motion",
        ]
    )
    with pytest.raises(ConfigError, match="does not take --proprio-features"):
        encoder_options(image)

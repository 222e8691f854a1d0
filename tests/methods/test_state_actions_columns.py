"""Datasets converted for openpi/pi0.5 name their columns ``state`` and ``actions``: the
quality stage of sieve-plus and the SCIZOR and DemInf baselines read them with no flag, as
the proprio encoder does, and ``--state`` / ``--action`` name others."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sieve.cli import main
from sieve.io.lerobot.writer import LeRobotV3Writer

NAMES = ["x", "y", "z", "wrist", "gripper"]


def _state_actions_dataset(root: Path, n: int = 12, prefix: str = "") -> Path:
    """Pick-and-place episodes whose columns are ``state`` and ``actions`` (with
    ``prefix``: ``{prefix}state`` and ``{prefix}actions``, names no alias knows)."""
    rng = np.random.default_rng(3)
    features = {
        f"{prefix}state": {"dtype": "float32", "shape": [5], "names": NAMES},
        f"{prefix}actions": {"dtype": "float32", "shape": [5], "names": NAMES},
    }
    with LeRobotV3Writer(root, fps=10, features=features, robot_type="test") as writer:
        for i in range(n):
            length = 40 + 2 * (i % 4)
            q = np.cumsum(rng.normal(0, 0.05, (length, 5)), axis=0)
            closed = np.zeros(length, bool)
            closed[length // 3 : 2 * length // 3] = True
            q[:, 4] = np.where(closed, 1.0, -1.0)
            writer.add_episode(
                {f"{prefix}state": q.astype(np.float32), f"{prefix}actions": q.astype(np.float32)},
                task="pick",
            )
    return root


def _select(root: Path, out: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> dict:
    args = ["select", str(root), "--budget", "0.5", "--out", str(out), "--no-progress", *extra]
    assert main(args) == 0, capsys.readouterr().err
    capsys.readouterr()
    doc: dict = json.loads((out / "selection.json").read_text())
    return doc


def test_sieve_plus_reads_state_and_actions(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = _state_actions_dataset(tmp_path / "ds")
    doc = _select(root, tmp_path / "out", capsys, "--method", "sieve-plus")
    assert doc["quality"]["column"] == "actions"
    # the end-state signal reads the state: it is there only with a state column
    assert "end-state" in doc["quality"]["by_reason"]
    assert set(doc["dataset"]["kept_columns"]["columns"]) >= {"state", "actions"}


def test_sieve_plus_with_state_and_action_flags(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = _state_actions_dataset(tmp_path / "ds", prefix="robot_")
    doc = _select(
        root,
        tmp_path / "out",
        capsys,
        "--method",
        "sieve-plus",
        "--state",
        "robot_state",
        "--action",
        "robot_actions",
    )
    assert doc["quality"]["column"] == "robot_actions"
    assert "end-state" in doc["quality"]["by_reason"]


@pytest.mark.parametrize(
    ("method", "opts"),
    [
        ("scizor", ["steps=20", "batch_size=32"]),
        ("deminf", ["vae_steps=20", "batch_size=32", "ksg_batch_size=64"]),
    ],
)
def test_baselines_read_state_and_actions(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], method: str, opts: list[str]
) -> None:
    pytest.importorskip("torch")
    root = _state_actions_dataset(tmp_path / "ds")
    extra = [x for o in opts for x in ("--method-opt", o)]
    doc = _select(root, tmp_path / "out", capsys, "--method", method, *extra)
    assert len(doc["selected_episodes"]) == 6
    recorded = doc["config"]
    assert (recorded["state_key"], recorded["action_key"]) == ("state", "actions")
    # other names: the flags the encoder takes
    other = _state_actions_dataset(tmp_path / "other", prefix="robot_")
    doc = _select(
        other, tmp_path / "out2", capsys, "--method", method, *extra,
        "--state", "robot_state", "--action", "robot_actions",
    )  # fmt: skip
    assert (doc["config"]["state_key"], doc["config"]["action_key"]) == (
        "robot_state",
        "robot_actions",
    )

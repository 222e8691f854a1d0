"""End effectors found without --gripper on robots that do not call them "gripper".

Three datasets modelled on real recordings, written to disk here:

* a Unitree G1 with two six-joint Inspire hands (LeRobot v2.1, 26 named joints,
  ``kRightHandIndex`` ...): the right hand's four fingers close and open at known frames,
  its thumb bends the other way, its thumb rotation barely moves, the left hand is idle;
* a two-hand robot converted for openpi (columns ``state`` and ``actions``, names
  ``left_hand.joint_0.pos`` ...): both hands grasp, at different known frames;
* an SO-101 arm whose ``gripper.pos`` is larger when open.

``sieve select DATASET --budget 0.5`` runs on each with no flag; its segments must cut at
the grasp events (within the segmentation's 5-frame persistence rule) and the closed side
must be the real one.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from factories import _write_v2
from sieve.cli import main
from sieve.errors import ConfigError
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot.writer import LeRobotV3Writer
from sieve.stages.end_effector import (
    Candidate,
    best_per_side,
    find_candidates,
    name_polarity,
    name_tokens,
    score_motion,
)
from sieve.stages.gripper import GripperSpec, detect_gripper, parse_gripper_specs

FPS = 10
TOLERANCE = 5  # the default --min-hold: a cut lands within it of the event


def _grasp(length: int, events: Sequence[int], open_v: float, closed_v: float) -> np.ndarray:
    """A joint at ``open_v`` that moves to ``closed_v`` over 4 frames at the 1st, 3rd, ...
    event (a grasp) and back at the 2nd, 4th, ... (a release)."""
    out = np.empty(length)
    level, held_from = open_v, 0
    for k, frame in enumerate([*events, length]):
        out[held_from:frame] = level
        if frame >= length:
            break
        target = closed_v if k % 2 == 0 else open_v
        stop = min(length, frame + 4)
        out[frame:stop] = np.linspace(level, target, 5)[1 : 1 + stop - frame]
        level, held_from = target, stop
    return out


def _write(root: Path, version: str, features: dict[str, Any], episodes: list[dict]) -> Path:
    if version == "v3.0":
        with LeRobotV3Writer(root, fps=FPS, features=features, robot_type="test") as writer:
            for data in episodes:
                writer.add_episode(data, task="pick up the cup")
    else:
        rows = [(data, "pick up the cup", {}) for data in episodes]
        _write_v2(root, version=version, fps=FPS, features=features, episodes=rows, cameras=[])
    return root


def _feature(names: list[str]) -> dict[str, Any]:
    return {"dtype": "float32", "shape": [len(names)], "names": {"motors": names}}


# -- (a) a G1 with two Inspire hands -------------------------------------------------------

G1_ARM = [
    "ShoulderPitch", "ShoulderRoll", "ShoulderYaw", "Elbow", "WristRoll", "WristPitch", "WristYaw"
]  # fmt: skip
G1_HAND = ["Pinky", "Ring", "Middle", "Index", "ThumbBend", "ThumbRotation"]
G1_NAMES = (
    [f"kLeft{j}" for j in G1_ARM]
    + [f"kRight{j}" for j in G1_ARM]
    + [f"kLeftHand{j}" for j in G1_HAND]
    + [f"kRightHand{j}" for j in G1_HAND]
)
RIGHT_FINGERS = [G1_NAMES.index(f"kRightHand{j}") for j in ("Pinky", "Ring", "Middle", "Index")]
G1_EVENTS = [[20, 50], [15, 45, 70, 95], [30, 60], [25, 55], [18, 48, 66, 90], [22, 52]] * 2


def _g1_dataset(root: Path) -> Path:
    rng = np.random.default_rng(7)
    episodes = []
    for events in G1_EVENTS:
        length = int(rng.integers(110, 130))
        q = np.cumsum(rng.normal(0, 0.02, size=(length, 26)), axis=0)  # arms wander
        left_hand = slice(14, 20)
        q[:, left_hand] = 1.0 + rng.normal(0, 0.002, size=(length, 6))  # idle, open
        for k, dim in enumerate(RIGHT_FINGERS):  # 1 = open, a finger closes to 0.1-0.4
            q[:, dim] = _grasp(length, events, 1.0, 0.1 + 0.1 * k) + rng.normal(0, 0.01, length)
        # the thumb bends a little the other way, and shakes
        bend = _grasp(length, events, 0.2, 0.5) + rng.normal(0, 0.05, length)
        q[:, G1_NAMES.index("kRightHandThumbBend")] = bend
        q[:, -1] = 0.5 + rng.normal(0, 0.01, length)  # the thumb rotation barely moves
        action = q.astype(np.float32)
        state = np.vstack([q[:1], q[:1], q[:-2]]) + rng.normal(0, 0.003, size=q.shape)
        episodes.append({"observation.state": state.astype(np.float32), "action": action})
    feats = {"observation.state": _feature(G1_NAMES), "action": _feature(G1_NAMES)}
    return _write(root, "v2.1", feats, episodes)


# -- (b) two hands, columns state / actions ------------------------------------------------

TWO_HAND_NAMES = [
    f"{side}_{part}.joint_{j}.pos"
    for side in ("left", "right")
    for part, n in (("arm", 7), ("hand", 6))
    for j in range(n)
]
LEFT_EVENTS = [[20, 45], [60, 85], [15, 40], [55, 80]] * 2
RIGHT_EVENTS = [[60, 85], [20, 40], [55, 80], [15, 35]] * 2


def _two_hand_dataset(root: Path) -> Path:
    """The left hand closes by its joints going down (one, joint_0, noisily up), the right
    hand by its joints going up (joint_0 noisily down): a hand's mean would cancel out."""
    rng = np.random.default_rng(11)
    episodes = []
    for left, right in zip(LEFT_EVENTS, RIGHT_EVENTS, strict=True):
        length = 100
        q = np.cumsum(rng.normal(0, 0.02, size=(length, 26)), axis=0)
        for base, events, sign in ((7, left, -1.0), (20, right, 1.0)):
            for j in range(6):
                direction = -sign if j == 0 else sign
                noise = 0.15 if j == 0 else 0.01 * (j + 1)
                q[:, base + j] = direction * _grasp(length, events, 0.0, 1.2) + rng.normal(
                    0, noise, length
                )
        state = (q + rng.normal(0, 0.01, size=q.shape)).astype(np.float32)
        episodes.append({"state": state, "actions": q.astype(np.float32)})
    feats = {"state": _feature(TWO_HAND_NAMES), "actions": _feature(TWO_HAND_NAMES)}
    return _write(root, "v3.0", feats, episodes)


# -- (c) an SO-101 arm, larger gripper.pos = open ------------------------------------------

SO101_JOINTS = [
    "shoulder_pan",
    "shoulder_lift",
    "elbow_flex",
    "wrist_flex",
    "wrist_roll",
    "gripper",
]
SO101_NAMES = [f"{j}.pos" for j in SO101_JOINTS]
SO101_EVENTS = [[25, 60], [30, 70], [20, 55], [35, 65], [28, 58], [22, 62]]


def _so101_dataset(root: Path) -> Path:
    rng = np.random.default_rng(5)
    episodes = []
    for events in SO101_EVENTS:
        length = 90
        q = 20 * np.cumsum(rng.normal(0, 0.05, size=(length, 6)), axis=0)
        q[:, 5] = _grasp(length, events, 35.0, 3.0) + rng.normal(0, 0.3, length)
        action = q.astype(np.float32)
        state = (q + rng.normal(0, 0.5, size=q.shape)).astype(np.float32)
        episodes.append({"observation.state": state, "action": action})
    feats = {"observation.state": _feature(SO101_NAMES), "action": _feature(SO101_NAMES)}
    return _write(root, "v3.0", feats, episodes)


# -- (d) a bimanual arm whose grippers are named left_gripper / right_gripper --------------

ARM_JOINTS = ["waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate"]
BIMANUAL_NAMES = [f"{side}_{j}" for side in ("left", "right") for j in [*ARM_JOINTS, "gripper"]]
LEFT_GRIPPER, RIGHT_GRIPPER = (
    BIMANUAL_NAMES.index("left_gripper"),
    BIMANUAL_NAMES.index("right_gripper"),
)


def _bimanual_episodes(idle_right: bool = False) -> list[dict[str, np.ndarray]]:
    """Both grippers open at 1.0 and close to 0.1 at LEFT_EVENTS / RIGHT_EVENTS (an idle
    right gripper only shakes around open)."""
    rng = np.random.default_rng(13)
    episodes = []
    for left, right in zip(LEFT_EVENTS, RIGHT_EVENTS, strict=True):
        length = 100
        q = np.cumsum(rng.normal(0, 0.02, size=(length, 14)), axis=0)
        q[:, LEFT_GRIPPER] = _grasp(length, left, 1.0, 0.1) + rng.normal(0, 0.01, length)
        right_signal = np.ones(length) if idle_right else _grasp(length, right, 1.0, 0.1)
        q[:, RIGHT_GRIPPER] = right_signal + rng.normal(0, 0.01, length)
        state = (q + rng.normal(0, 0.005, size=q.shape)).astype(np.float32)
        episodes.append({"observation.state": state, "action": q.astype(np.float32)})
    return episodes


def _bimanual_dataset(root: Path, idle_right: bool = False) -> Path:
    feats = {"observation.state": _feature(BIMANUAL_NAMES), "action": _feature(BIMANUAL_NAMES)}
    return _write(root, "v3.0", feats, _bimanual_episodes(idle_right))


def _bimanual_keys_dataset(root: Path) -> Path:
    """The same robot stored as one feature per part: ``action.left_gripper`` ..."""
    episodes = []
    for data in _bimanual_episodes():
        split: dict[str, np.ndarray] = {}
        for prefix in ("observation.state", "action"):
            values = data[prefix]
            for k, side in enumerate(("left", "right")):
                split[f"{prefix}.{side}_arm"] = values[:, 7 * k : 7 * k + 6]
                split[f"{prefix}.{side}_gripper"] = values[:, 7 * k + 6 : 7 * k + 7]
        episodes.append(split)
    feats = {
        key: {"dtype": "float32", "shape": [values.shape[1]], "names": None}
        for key, values in episodes[0].items()
    }
    return _write(root, "v3.0", feats, episodes)


# -- helpers -------------------------------------------------------------------------------


def _select(
    root: Path,
    out: Path,
    capsys: pytest.CaptureFixture[str],
    caplog: pytest.LogCaptureFixture,
    *extra: str,
) -> str:
    """``sieve select ROOT --budget 0.5``: its summary and its log lines."""
    caplog.clear()
    args = ["select", str(root), "--budget", "0.5", "--out", str(out), "--no-progress", *extra]
    with caplog.at_level(logging.INFO, logger="sieve"):
        assert main(args) == 0, capsys.readouterr().err
    captured = capsys.readouterr()
    return captured.out + captured.err + caplog.text


def _cuts(out: Path) -> dict[int, list[tuple[int, int]]]:
    """Per episode, (start_frame, gripper_state) of every segment of the selection's run."""
    rows = pq.read_table(out / "segments.parquet").to_pylist()
    found: dict[int, list[tuple[int, int]]] = {}
    for r in sorted(rows, key=lambda r: (r["episode_index"], r["start_frame"])):
        found.setdefault(r["episode_index"], []).append((r["start_frame"], r["gripper_state"]))
    return found


def _assert_cuts_at(found: list[tuple[int, int]], events: Sequence[int], ep: int) -> None:
    starts = [s for s, _ in found[1:]]
    assert len(starts) == len(events), (ep, starts, events)
    assert all(0 <= s - e <= TOLERANCE for s, e in zip(starts, events, strict=True)), (
        ep,
        starts,
        events,
    )


# -- the three robots through `sieve select` -----------------------------------------------


def test_g1_right_hand_finger_cuts_and_open_is_larger(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    root = _g1_dataset(tmp_path / "g1")
    text = _select(root, tmp_path / "out", capsys, caplog)
    used = re.search(r"using (action|observation\.state)\[(\d+)\] \(", text)
    assert used is not None, text
    # one finger of the right hand: not its thumb rotation (action[-1]), not the idle left
    assert int(used[2]) in RIGHT_FINGERS
    assert "the left arm shows no grasps" in text
    assert re.search(
        r"closed = below [\d.]+ \(open = larger, where 12 of 12 episodes start\)", text
    )
    found = _cuts(tmp_path / "out")
    for ep, events in enumerate(G1_EVENTS):
        _assert_cuts_at(found[ep], events, ep)
        # open, closed, open, ...: the fingers' low side is closed
        assert [g for _, g in found[ep]] == [i % 2 for i in range(len(events) + 1)]


def test_two_hands_both_cut_with_state_and_actions_columns(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    root = _two_hand_dataset(tmp_path / "two")
    out = tmp_path / "out"
    text = _select(root, out, capsys, caplog)
    used = re.search(r"using actions\[(\d+)\]\|actions\[(\d+)\] \(", text)
    assert used is not None, text
    left, right = int(used[1]), int(used[2])
    # one clean joint per hand, not the noisy joint_0 that moves the other way
    assert TWO_HAND_NAMES[left].startswith("left_hand.")
    assert not TWO_HAND_NAMES[left].endswith("joint_0.pos")
    assert TWO_HAND_NAMES[right].startswith("right_hand.")
    assert not TWO_HAND_NAMES[right].endswith("joint_0.pos")
    assert "every one's flips cut segments" in text
    # each hand's own closed side: the left hand's joints go down, the right hand's up
    assert re.search(rf"actions\[{left}\]: closed = below \S+ \(open = larger", text)
    assert re.search(rf"actions\[{right}\]: closed = above \S+ \(open = smaller", text)
    found = _cuts(out)
    for ep, (lev, rev) in enumerate(zip(LEFT_EVENTS, RIGHT_EVENTS, strict=True)):
        _assert_cuts_at(found[ep], sorted(lev + rev), ep)
        for start, state in found[ep]:  # closed while either hand holds
            holding = any(ev[0] <= start < ev[1] for ev in (lev, rev))
            assert state == int(holding), (ep, start, found[ep])
    # the proprio encoder found the state and actions columns by their names
    config = json.loads((out / "selection.json").read_text())["config"]
    assert config["encoder_options"] == {}


def test_so101_open_is_larger(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    root = _so101_dataset(tmp_path / "so101")
    text = _select(root, tmp_path / "out", capsys, caplog)
    assert "using action[5] (feature names contain 'gripper': 'gripper.pos')" in text
    assert re.search(r"closed = below [\d.]+ \(open = larger, where 6 of 6 episodes start\)", text)
    found = _cuts(tmp_path / "out")
    for ep, events in enumerate(SO101_EVENTS):
        _assert_cuts_at(found[ep], events, ep)
        assert [g for _, g in found[ep]] == [0, 1, 0]


def test_a_given_gripper_still_wins(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    root = _two_hand_dataset(tmp_path / "two")
    right = TWO_HAND_NAMES.index("right_hand.joint_3.pos")
    text = _select(root, tmp_path / "out", capsys, caplog, "--gripper", f"actions[{right}]")
    assert f"using actions[{right}] (given)" in text
    assert "closed = above" in text
    assert "the default for a given --gripper" in text
    found = _cuts(tmp_path / "out")
    for ep, events in enumerate(RIGHT_EVENTS):
        _assert_cuts_at(found[ep], events, ep)  # the right hand's events only


def test_two_signals_given_with_a_bar_cut_at_both(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    root = _two_hand_dataset(tmp_path / "two")
    left = TWO_HAND_NAMES.index("left_hand.joint_2.pos")
    right = TWO_HAND_NAMES.index("right_hand.joint_2.pos")
    spec = f"actions[{left}]|actions[{right}]"
    out = tmp_path / "seg"
    assert main(["segment", str(root), "--out", str(out), "--no-progress", "--gripper", spec]) == 0
    text = capsys.readouterr().out
    assert f"gripper:   using {spec} (given)" in text
    assert f"threshold: actions[{left}]: " in text
    assert f"           actions[{right}]: " in text
    rows = pq.read_table(out / "segments.parquet").to_pylist()
    for ep, (lev, rev) in enumerate(zip(LEFT_EVENTS, RIGHT_EVENTS, strict=True)):
        starts = [(r["start_frame"], 0) for r in rows if r["episode_index"] == ep]
        _assert_cuts_at(starts, sorted(lev + rev), ep)


def _segment(root: Path, out: Path, capsys: pytest.CaptureFixture[str]) -> str:
    assert main(["segment", str(root), "--out", str(out), "--no-progress"]) == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("layout_kind", ["names", "keys"])
def test_bimanual_grippers_give_one_signal_per_arm(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], layout_kind: str
) -> None:
    if layout_kind == "names":
        root = _bimanual_dataset(tmp_path / "bi")
        left, right = f"action[{LEFT_GRIPPER}]", f"action[{RIGHT_GRIPPER}]"
    else:
        root = _bimanual_keys_dataset(tmp_path / "bi")
        left, right = "action.left_gripper", "action.right_gripper"
    text = _segment(root, tmp_path / "seg", capsys)
    assert f"using {left}|{right} (" in text, text
    assert "left arm" in text
    assert "right arm" in text
    assert "every one's flips cut segments" in text
    # each arm's own closed side, from the data (they start open, at the larger value)
    assert re.search(rf"{re.escape(left)}: [^\n]*closed = below \S+ \(open = larger", text)
    assert re.search(rf"{re.escape(right)}: [^\n]*closed = below \S+ \(open = larger", text)
    rows = pq.read_table(tmp_path / "seg" / "segments.parquet").to_pylist()
    for ep, (lev, rev) in enumerate(zip(LEFT_EVENTS, RIGHT_EVENTS, strict=True)):
        found = [(r["start_frame"], r["gripper_state"]) for r in rows if r["episode_index"] == ep]
        _assert_cuts_at(found, sorted(lev + rev), ep)  # the union of both arms' events
        for start, state in found:  # closed while either gripper holds
            holding = any(ev[0] <= start < ev[1] for ev in (lev, rev))
            assert state == int(holding), (ep, start, found)


def test_an_idle_gripper_of_a_bimanual_arm_is_left_out(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = _bimanual_dataset(tmp_path / "bi", idle_right=True)
    text = _segment(root, tmp_path / "seg", capsys)
    assert f"using action[{LEFT_GRIPPER}] (" in text, text
    assert "the right arm shows no grasps" in text
    rows = pq.read_table(tmp_path / "seg" / "segments.parquet").to_pylist()
    for ep, events in enumerate(LEFT_EVENTS):
        found = [(r["start_frame"], r["gripper_state"]) for r in rows if r["episode_index"] == ep]
        _assert_cuts_at(found, events, ep)


def test_one_arm_with_two_gripper_dimensions_keeps_their_mean(tmp_path: Path) -> None:
    names = ["joint_a", "gripper_1", "gripper_2"]
    rng = np.random.default_rng(2)
    episodes = [{"action": rng.normal(size=(30, 3)).astype(np.float32)} for _ in range(3)]
    root = _write(tmp_path / "one", "v3.0", {"action": _feature(names)}, episodes)
    found = detect_gripper(open_dataset(root))
    assert found.specs == (GripperSpec("action", (1, 2)),)


# -- the --state / --action flags ----------------------------------------------------------


def test_state_and_action_flags_are_recorded(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    root = _two_hand_dataset(tmp_path / "two")
    out = tmp_path / "out"
    _select(root, out, capsys, caplog, "--state", "state", "--action", "actions")
    config = json.loads((out / "selection.json").read_text())["config"]
    assert config["encoder_options"] == {"state": "state", "action": "actions"}
    # only the state: the encoder describes that column alone, so the features differ
    alone = tmp_path / "alone"
    _select(root, alone, capsys, caplog, "--state", "state", "--action", "state")
    assert json.loads((alone / "selection.json").read_text())["config"]["encoder_options"] == {
        "state": "state",
        "action": "state",
    }


def test_a_state_flag_naming_no_column_lists_the_columns(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    root = _two_hand_dataset(tmp_path / "two")
    args = ["select", str(root), "--budget", "0.5", "--out", str(tmp_path / "o"), "--no-progress"]
    assert main([*args, "--state", "observation.state"]) == 1
    err = capsys.readouterr().err
    assert "--state 'observation.state' is not a numeric column" in err
    assert "state [26], actions [26]" in err


def test_no_usual_column_names_say_which_flags_to_use(tmp_path: Path) -> None:
    from sieve.encoders.proprio import ProprioEncoder

    names = ["a", "b"]
    root = _write(
        tmp_path / "odd",
        "v3.0",
        {"joints": _feature(names)},
        [{"joints": np.random.default_rng(0).normal(size=(20, 2)).astype(np.float32)}],
    )
    with pytest.raises(ConfigError, match=r"Name them with --state COLUMN and --action COLUMN"):
        ProprioEncoder().fit(open_dataset(root), {0: [(0, 20)]})
    fitted = ProprioEncoder(state="joints").fit(open_dataset(root), {0: [(0, 20)]})
    assert fitted.settings["columns"] == ["joints"]


# -- the pieces ----------------------------------------------------------------------------


def test_name_tokens_split_camel_case_digits_and_separators() -> None:
    assert name_tokens("kRightHandIndex") == ["k", "right", "hand", "index"]
    assert name_tokens("right_hand.joint_5.pos") == ["right", "hand", "joint", "5", "pos"]
    assert name_tokens("L_finger1") == ["l", "finger", "1"]


def test_candidates_are_hand_and_finger_dimensions_with_their_side() -> None:
    cands = find_candidates(
        [
            ("action", 4, ["kLeftHandThumbBend", "kRightHandIndex", "kLeftElbow", "hand_x"]),
            ("observation.left_hand", 2, None),
        ]
    )
    assert [(c.where, c.side) for c in cands] == [
        ("action[0]", "left"),
        ("action[1]", "right"),
        ("observation.left_hand[0]", "left"),
        ("observation.left_hand[1]", "left"),
    ]  # the elbow is no hand; hand_x is where the hand is, not its grasp


def test_polarity_from_names() -> None:
    assert name_polarity("gripper_opening") == "below"
    assert name_polarity("closedness") == "above"
    assert name_polarity("gripper.pos") is None


def test_motion_score_prefers_clean_flips_over_noise_and_oscillation() -> None:
    rng = np.random.default_rng(0)
    length, n = 80, 6
    offsets = np.arange(n + 1) * length
    clean = np.concatenate([_grasp(length, [20, 50], 0.0, 1.0) for _ in range(n)])
    noise = rng.normal(0, 1, n * length)
    wave = np.tile(np.sign(np.sin(np.arange(length) / 1.2)), n)  # flips every ~4 frames
    scores = score_motion(np.column_stack([clean, noise, wave]), offsets, 5)
    assert scores[0].score > 0.9
    assert scores[0].flips == pytest.approx(2.0)
    assert scores[1].score < 0.1 < scores[0].score
    assert scores[2].score < 0.1
    # an arm with nothing but noise is not used; the other arm is
    cands = [Candidate("a", 0, "l", "left"), Candidate("a", 1, "r", "right")]
    chosen = best_per_side(cands, [scores[1], scores[0]])
    assert [c.side for c, _ in chosen] == ["right"]


def test_detect_on_the_g1_reads_one_finger(tmp_path: Path) -> None:
    found = detect_gripper(open_dataset(_g1_dataset(tmp_path / "g1")))
    assert len(found.specs) == 1
    assert found.spec.column in ("action", "observation.state")
    assert found.spec.indices is not None
    assert found.spec.indices[0] in RIGHT_FINGERS
    assert found.closed_when == ("data",)


def test_parse_several_signals() -> None:
    assert parse_gripper_specs("actions[5]|actions[11]") == (
        GripperSpec("actions", (5,)),
        GripperSpec("actions", (11,)),
    )
    with pytest.raises(ConfigError, match="an empty signal"):
        parse_gripper_specs("actions[5]|")


def test_a_name_that_says_opening_beats_the_episode_starts(tmp_path: Path) -> None:
    from sieve.stages.segmentation import segment_dataset, segmentation_info

    # most episodes start closed (the recording began mid-grasp): the data alone would
    # call the low side open, the name says larger = open
    episodes = []
    for k in range(5):
        opening = _grasp(60, [0, 30] if k < 3 else [20, 45], 1.0, 0.0)
        state = np.column_stack([np.linspace(0, 1, 60), opening]).astype(np.float32)
        episodes.append({"observation.state": state})
    root = _write(
        tmp_path / "ds",
        "v3.0",
        {"observation.state": _feature(["x_pos", "gripper_opening"])},
        episodes,
    )
    table = segment_dataset(open_dataset(root))
    info = segmentation_info(table)
    assert info["signals"][0]["closed"] == "below"
    assert info["signals"][0]["polarity"] == "as its name says"
    first_states = [r["gripper_state"] for r in table.to_pylist() if r["segment_index"] == 0]
    assert first_states == [1, 1, 1, 0, 0]


def test_a_given_threshold_still_infers_the_closed_side(tmp_path: Path) -> None:
    from sieve.stages.segmentation import SegmentationConfig, segment_dataset, segmentation_info

    root = _so101_dataset(tmp_path / "so101")
    table = segment_dataset(open_dataset(root), SegmentationConfig(threshold=10.0))
    info = segmentation_info(table)
    assert info["threshold_source"] == "given"
    assert info["signals"][0] == {
        "spec": "action[5]",
        "threshold": 10.0,
        "signal_range": info["signal_range"],
        "closed": "below",
        "polarity": "where 6 of 6 episodes start",
    }
    states = [r["gripper_state"] for r in table.to_pylist()]
    assert states == [0, 1, 0] * len(SO101_EVENTS)

"""End effectors found without --gripper on robots that do not call them "gripper".

The robots are those of ``tests/real_robots.py`` (a G1 with two dexterous hands, a
two-hand robot with ``state`` / ``actions``, an SO-101), plus a bimanual arm whose
grippers are named per arm. ``tests/cli/test_real_recordings.py`` runs the first three
through ``sieve select`` and ``sieve export``; this file checks the detection itself: a
given ``--gripper`` winning, several signals, per-arm grippers, the column flags and the
pieces (name tokens, candidates, polarity from names, the motion score).
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from real_robots import (
    LEFT_EVENTS,
    RIGHT_EVENTS,
    RIGHT_FINGERS,
    SO101_EVENTS,
    TWO_HAND_NAMES,
    feature,
    g1_dataset,
    grasp,
    segment_cuts,
    so101_dataset,
    two_hand_dataset,
    write,
)
from sieve.cli import main
from sieve.errors import ConfigError
from sieve.io.dispatch import open_dataset
from sieve.stages.end_effector import (
    Candidate,
    best_per_side,
    find_candidates,
    name_polarity,
    name_tokens,
    score_motion,
)
from sieve.stages.gripper import GripperSpec, detect_gripper, parse_gripper_specs

TOLERANCE = 5  # the default --min-hold: a cut lands within it of the event


# -- a bimanual arm whose grippers are named left_gripper / right_gripper ------------------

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
        q[:, LEFT_GRIPPER] = grasp(length, left, 1.0, 0.1) + rng.normal(0, 0.01, length)
        right_signal = np.ones(length) if idle_right else grasp(length, right, 1.0, 0.1)
        q[:, RIGHT_GRIPPER] = right_signal + rng.normal(0, 0.01, length)
        state = (q + rng.normal(0, 0.005, size=q.shape)).astype(np.float32)
        episodes.append({"observation.state": state, "action": q.astype(np.float32)})
    return episodes


def _bimanual_dataset(root: Path, idle_right: bool = False) -> Path:
    feats = {"observation.state": feature(BIMANUAL_NAMES), "action": feature(BIMANUAL_NAMES)}
    return write(root, "v3.0", feats, _bimanual_episodes(idle_right))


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
    return write(root, "v3.0", feats, episodes)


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


def _assert_cuts_at(found: list[tuple[int, int]], events: Sequence[int], ep: int) -> None:
    starts = [s for s, _ in found[1:]]
    assert len(starts) == len(events), (ep, starts, events)
    assert all(0 <= s - e <= TOLERANCE for s, e in zip(starts, events, strict=True)), (
        ep,
        starts,
        events,
    )


# -- through `sieve select` and `sieve segment` -------------------------------------------


def test_a_given_gripper_still_wins(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    root = two_hand_dataset(tmp_path / "two")
    right = TWO_HAND_NAMES.index("right_hand.joint_3.pos")
    text = _select(root, tmp_path / "out", capsys, caplog, "--gripper", f"actions[{right}]")
    assert f"using actions[{right}] (given)" in text
    assert "closed = above" in text
    assert "the default for a given --gripper" in text
    found = segment_cuts(tmp_path / "out")
    for ep, events in enumerate(RIGHT_EVENTS):
        _assert_cuts_at(found[ep], events, ep)  # the right hand's events only


def test_two_signals_given_with_a_bar_cut_at_both(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    root = two_hand_dataset(tmp_path / "two")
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
    root = write(tmp_path / "one", "v3.0", {"action": feature(names)}, episodes)
    found = detect_gripper(open_dataset(root))
    assert found.specs == (GripperSpec("action", (1, 2)),)


# -- the --state / --action flags ----------------------------------------------------------


def test_state_and_action_flags_are_recorded(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    root = two_hand_dataset(tmp_path / "two")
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
    root = two_hand_dataset(tmp_path / "two")
    args = ["select", str(root), "--budget", "0.5", "--out", str(tmp_path / "o"), "--no-progress"]
    assert main([*args, "--state", "observation.state"]) == 1
    err = capsys.readouterr().err
    assert "--state 'observation.state' is not a numeric column" in err
    assert "state [26], actions [26]" in err


def test_no_usual_column_names_say_which_flags_to_use(tmp_path: Path) -> None:
    from sieve.encoders.proprio import ProprioEncoder

    names = ["a", "b"]
    root = write(
        tmp_path / "odd",
        "v3.0",
        {"joints": feature(names)},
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
    clean = np.concatenate([grasp(length, [20, 50], 0.0, 1.0) for _ in range(n)])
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
    found = detect_gripper(open_dataset(g1_dataset(tmp_path / "g1")))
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
        opening = grasp(60, [0, 30] if k < 3 else [20, 45], 1.0, 0.0)
        state = np.column_stack([np.linspace(0, 1, 60), opening]).astype(np.float32)
        episodes.append({"observation.state": state})
    root = write(
        tmp_path / "ds",
        "v3.0",
        {"observation.state": feature(["x_pos", "gripper_opening"])},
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

    root = so101_dataset(tmp_path / "so101")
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

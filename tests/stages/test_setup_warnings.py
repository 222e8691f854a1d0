"""Setup warnings (sieve.stages.setup_warnings) on datasets written here.

Every dataset is a pick-and-place written to disk: the end effector moves from home to
an object (one of two places), carries it to a goal (one of two), and returns; the gripper
closes for the carry. From that base:

* the "gripper" named in the action never moves (each episode holds one value), while an
  unnamed state dimension does the real closing: most episodes get one segment;
* each episode visits three random points: more kinds of motion than the default K range
  (up to sampled segments // 20) can hold, so K lands on its top;
* three idle joints carry a constant offset per recording session (episodes 0-24, 25-74,
  75-99): the primitives follow the sessions;
* the plain pool, which must give no warning at all;
* three tasks (each its own object and goal) recorded one after the other, whose task text
  is a string of its own per episode or empty: the episode blocks are the tasks, and the
  structural task scopes must explain them;
* two tasks taken in turns within each of three sessions with idle-joint offsets.
"""

from __future__ import annotations

import itertools
import json
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from sieve.cli import main
from sieve.io.lerobot.writer import LeRobotV3Writer
from sieve.stages.setup_warnings import (
    SESSION_SAMPLE,
    block_score,
    field_score,
    k_edge_warning,
    session_fields,
    session_warning,
)

STATE_NAMES = ["x", "y", "z", "idle_0", "idle_1", "idle_2", "gripper_opening"]
ACTION_NAMES = ["dx", "dy", "dz", "gripper"]
OBJECTS = [np.array([0.5, 0.2, 0.0]), np.array([0.5, -0.2, 0.0])]
GOALS = [np.array([0.0, 0.5, 0.3]), np.array([0.0, -0.5, 0.3])]
SEGMENT = 20  # frames per movement
SESSIONS = [(0, 24, 0.0), (25, 74, 1.0), (75, 99, -1.0)]  # episodes and idle-joint offset


def _move(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    t = (1 - np.cos(np.linspace(0, np.pi, SEGMENT))) / 2
    return a + (b - a) * t[:, None]


def _episode(
    rng: np.random.Generator, points: list[np.ndarray], offset: float = 0.0
) -> dict[str, np.ndarray]:
    path = [np.zeros(3), *points]
    xyz = np.concatenate([_move(a, b) for a, b in itertools.pairwise(path)])
    xyz += rng.normal(0, 0.005, xyz.shape)
    closed = np.zeros(len(xyz), bool)
    closed[SEGMENT : 2 * SEGMENT] = True  # closed while carrying
    idle = offset + rng.normal(0, 0.01, (len(xyz), 3))
    state = np.column_stack([xyz, idle, np.where(closed, 0.0, 1.0)])
    action = np.column_stack([np.gradient(xyz, axis=0) * 10, np.where(closed, 1.0, -1.0)])
    return {"observation.state": state.astype(np.float32), "action": action.astype(np.float32)}


def _write(
    root: Path,
    episodes: list[dict[str, np.ndarray]],
    state_names: list[str] = STATE_NAMES,
    tasks: list[str] | None = None,
) -> Path:
    features = {
        "observation.state": {"dtype": "float32", "shape": [7], "names": state_names},
        "action": {"dtype": "float32", "shape": [4], "names": ACTION_NAMES},
    }
    with LeRobotV3Writer(root, fps=10, features=features, robot_type="test") as writer:
        for i, data in enumerate(episodes):
            writer.add_episode(data, task="pick and place" if tasks is None else tasks[i])
    return root


def _pick_place(
    root: Path, n: int, seed: int = 0, offset: Callable[[int], float] | None = None
) -> Path:
    rng = np.random.default_rng(seed)
    episodes = []
    for i in range(n):
        obj, goal = OBJECTS[rng.integers(2)], GOALS[rng.integers(2)]
        shift = 0.0 if offset is None else offset(i)
        episodes.append(_episode(rng, [obj, goal, np.zeros(3)], shift))
    return _write(root, episodes)


def _session_offset(i: int) -> float:
    return next(off for first, last, off in SESSIONS if first <= i <= last)


def _select(root: Path, out: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> str:
    args = ["select", str(root), "--budget", "0.5", "--out", str(out), "--no-progress", *extra]
    assert main(args) == 0, capsys.readouterr().err
    return capsys.readouterr().out


def _warnings(out: Path) -> list[dict[str, str]]:
    doc = json.loads((out / "selection.json").read_text())
    warnings: list[dict[str, str]] = doc["warnings"]
    return warnings


def test_a_gripper_that_never_flips_names_the_signal_and_the_alternatives(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(0)
    episodes = []
    for i in range(40):
        data = _episode(rng, [OBJECTS[i % 2], GOALS[(i // 2) % 2], np.zeros(3)])
        data["action"][:, 3] = 0.6 if i % 2 else -0.6  # named "gripper", never moves
        episodes.append(data)
    # the state's closing dimension has a plain name, so detection picks action[3]
    root = _write(tmp_path / "ds", episodes, [*STATE_NAMES[:-1], "joint_6"])
    text = _select(root, tmp_path / "out", capsys)
    line = next(x for x in text.splitlines() if "warning (one-segment)" in x)
    assert "40 of 40 episodes have one segment" in line
    assert "end-effector signal action[3]" in line
    # the best alternative is the dimension that really opens and closes
    assert re.search(r"gripper are observation\.state\[6\] \('joint_6'", line), line
    [warning] = _warnings(tmp_path / "out")
    assert warning["code"] == "one-segment"
    assert "--gripper" in warning["fix"]
    # taking the suggestion: the warning is gone
    _select(root, tmp_path / "fixed", capsys, "--gripper", "observation.state[6]")
    assert "one-segment" not in {w["code"] for w in _warnings(tmp_path / "fixed")}


def test_k_on_the_top_of_its_range_suggests_a_wider_one(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(0)
    episodes = [_episode(rng, list(rng.normal(0, 1.0, (3, 3)))) for _ in range(40)]
    root = _write(tmp_path / "ds", episodes)
    text = _select(root, tmp_path / "out", capsys)
    doc = json.loads((tmp_path / "out" / "selection.json").read_text())
    top = max(row["k"] for row in doc["k_curve"])
    assert doc["k"] == top == 6  # 120 segments // 20
    [warning] = _warnings(tmp_path / "out")
    assert warning["code"] == "k-edge"
    assert warning["message"].startswith("K = 6 is the largest K searched (2 to 6)")
    assert warning["fix"] == "search a wider range, e.g. --k-range 2:12"
    assert "warning (k-edge)" in text
    assert "--k-range 2:12" in text


def test_primitives_that_follow_recording_sessions_are_warned(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = _pick_place(tmp_path / "ds", 100, offset=_session_offset)
    # pose forced: the default (auto) switches to motion features here instead
    # (tests/pipeline/test_auto_features.py)
    text = _select(root, tmp_path / "out", capsys, "--report", "--proprio-features", "pose")
    [warning] = _warnings(tmp_path / "out")
    assert warning["code"] == "session-blocks"
    # the blocks found are the sessions written
    assert "episode indices (0-24, 25-74, 75-99)" in warning["message"]
    assert "constant pose offset" in warning["message"]
    assert "--episodes" in warning["fix"]
    doc = json.loads((tmp_path / "out" / "selection.json").read_text())
    [score] = doc["setup_checks"]["session"]
    assert score["nmi"] > 0.3 > 0.1 > score["chance_max"]
    assert "warning (session-blocks)" in text
    page = (tmp_path / "out" / "report.html").read_text()
    assert '<div class="notice warnings" id="warnings">' in page
    assert "session-blocks" in page
    assert "0-24, 25-74, 75-99" in page


def test_a_clean_dataset_gets_no_warning(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = _pick_place(tmp_path / "ds", 80)
    text = _select(root, tmp_path / "out", capsys, "--report")
    assert _warnings(tmp_path / "out") == []
    doc = json.loads((tmp_path / "out" / "selection.json").read_text())
    assert 2 < doc["k"] < max(row["k"] for row in doc["k_curve"])
    assert doc["setup_checks"]["one_segment_share"] == 0.0
    assert "warning" not in text
    assert 'id="warnings"' not in (tmp_path / "out" / "report.html").read_text()


def test_the_warnings_do_not_change_the_selection(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import sieve.stages.setup_warnings as checks

    root = _pick_place(tmp_path / "ds", 100, offset=_session_offset)
    # with the default features (auto) session-blocks does change the selection: it
    # switches to motion features (tests/pipeline/test_auto_features.py)
    pose = ("--proprio-features", "pose")
    _select(root, tmp_path / "with", capsys, *pose)
    monkeypatch.setattr(checks, "setup_checks", lambda *a, **k: checks.SetupChecks([], {}))
    _select(root, tmp_path / "without", capsys, *pose)
    kept = [
        json.loads((tmp_path / name / "selection.json").read_text())["selected_episodes"]
        for name in ("with", "without")
    ]
    assert kept[0] == kept[1]
    assert _warnings(tmp_path / "with")
    assert not _warnings(tmp_path / "without")


# -- the checks on arrays ------------------------------------------------------------------


def _labels(
    rng: np.random.Generator, n: int, base: Callable[[int], int]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    counts = rng.integers(2, 5, n)
    labels = np.concatenate([base(i) + rng.integers(0, 4, c) for i, c in enumerate(counts)])
    return labels, np.concatenate([[0], np.cumsum(counts)]), np.arange(n)


def test_blocks_at_scale_are_found_from_a_sample() -> None:
    rng = np.random.default_rng(0)
    n = 100_000
    labels, offsets, episodes = _labels(rng, n, lambda i: 4 * (i >= n // 2))
    score = block_score(labels, offsets, episodes, num_primitives=8, seed=0)
    assert score is not None
    assert score.episodes == SESSION_SAMPLE
    assert score.nmi > 0.3
    assert score.chance < 0.01
    [(a, b), (c, d)] = score.blocks
    assert a < 100
    assert abs(b - n // 2) < 100
    assert abs(c - n // 2) < 100
    assert d > n - 100
    assert session_warning([score]) is not None
    plain = _labels(rng, n, lambda i: 0)
    quiet = block_score(*plain, num_primitives=8, seed=0)
    assert quiet is not None
    assert session_warning([quiet]) is None


def test_tasks_recorded_one_after_the_other_are_not_sessions() -> None:
    rng = np.random.default_rng(1)
    labels, offsets, episodes = _labels(rng, 200, lambda i: 4 * (i >= 100))
    task = (episodes >= 100).astype(np.int64)  # the second half is another task
    blind = block_score(labels, offsets, episodes, num_primitives=8)
    assert blind is not None
    assert session_warning([blind]) is not None
    within = block_score(labels, offsets, episodes, num_primitives=8, task_id=task)
    assert within is not None
    assert session_warning([within]) is None


def test_a_session_field_in_the_metadata_is_scored() -> None:
    rng = np.random.default_rng(2)
    # sessions interleaved in episode order: blocks cannot see them, the field can
    day = ["2025-01-0" + str(1 + i % 3) for i in range(90)]
    labels, offsets, _ = _labels(rng, 90, lambda i: 4 * (i % 3))
    meta = [{"recording_date": d, "success": True, "operator_note": None} for d in day]
    fields = session_fields(meta)
    assert list(fields) == ["recording_date"]  # a None value is not a field
    score = field_score(labels, offsets, fields["recording_date"], "recording_date")
    assert score is not None
    assert score.nmi > 0.3
    warning = session_warning([score])
    assert warning is not None
    assert "'recording_date' field" in warning.message


def test_k_edge_needs_a_search_of_three_values_and_a_smallest_above_2() -> None:
    curve = [{"k": k} for k in (2, 4, 6)]
    assert k_edge_warning(4, curve, True) is None
    assert k_edge_warning(2, curve, True) is None  # K = 1 is never searched
    assert k_edge_warning(6, curve, False) is None  # K was fixed
    assert k_edge_warning(6, curve[:2], True) is None
    low = k_edge_warning(3, [{"k": k} for k in (3, 5, 7)], True)
    assert low is not None
    assert low.fix.endswith("--k-range 2:7")


def test_small_tasks_recorded_one_after_the_other_are_not_sessions(tmp_path: Path) -> None:
    """The embedded dataset: 5 tasks of 12 episodes each, recorded task after task. No task
    is large enough to split into sessions, so nothing is warned (the tasks' own motions
    differ, and a split of the whole pool would only find the tasks)."""
    out = tmp_path / "run"
    argv = ["select", "--budget", "0.5", "--method", "sieve-plus", "--out", str(out),
            "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads((out / "selection.json").read_text())
    assert doc["warnings"] == []
    assert doc["setup_checks"]["session"] == []


# -- tasks in blocks whose text does not group them; sessions across tasks -----------------

# each task's object and goal
TASK_ROUTES = [
    (OBJECTS[0], GOALS[0]),
    (OBJECTS[1], GOALS[1]),
    (np.array([0.2, 0.0, 0.4]), np.array([-0.3, 0.0, 0.1])),
]


def _annotation(rng: np.random.Generator, task: int, i: int) -> str:
    """A string of its own per episode, as crowd-written text is, or none (3 in 10)."""
    if rng.random() < 0.3:
        return ""
    verb = ["put", "place", "move", "carry"][int(rng.integers(4))]
    where = ["left", "right", "far", "near"][task]
    return f"{verb} the {['red', 'blue', 'green'][task]} block to the {where} bin, take {i}"


def _tasks_in_blocks(root: Path, per_task: int = 30, seed: int = 3) -> tuple[Path, list[str]]:
    rng = np.random.default_rng(seed)
    episodes, texts = [], []
    for task, (obj, goal) in enumerate(TASK_ROUTES):
        for i in range(per_task):
            episodes.append(_episode(rng, [obj, goal, np.zeros(3)]))
            texts.append(_annotation(rng, task, i))
    return _write(root, episodes, tasks=texts), texts


def test_tasks_in_blocks_with_text_that_does_not_group_them_are_not_sessions(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Task after task, each episode with a string of its own or none: the empty strings
    alone are one "task" of 20-odd episodes spanning every task, whose blocks are the tasks.
    The structural task scopes find the tasks, and within them no block shows."""
    root, texts = _tasks_in_blocks(tmp_path / "ds")
    assert sum(t == "" for t in texts) >= 20
    assert len(set(texts)) > 0.6 * len(texts)
    docs = {}
    for method in ("sieve", "sieve-plus"):  # without and with task scopes of its own
        out = tmp_path / method
        text = _select(root, out, capsys, "--method", method, "--proprio-features", "pose")
        docs[method] = doc = json.loads((out / "selection.json").read_text())
        assert doc["warnings"] == [], method
        assert "warning" not in text
        checks = doc["setup_checks"]
        assert checks["session_within"] == "3 structural scopes", method
        [score] = checks["session"]
        assert score["nmi"] - score["chance"] < 0.05
    # the default (sieve-plus, auto features) keeps the pose features
    _select(root, tmp_path / "auto", capsys)
    auto = json.loads((tmp_path / "auto" / "selection.json").read_text())
    assert "proprio_features" not in auto
    assert auto["selected_episodes"] == docs["sieve-plus"]["selected_episodes"]


def test_the_whole_pool_shows_the_task_blocks_the_scopes_explain(tmp_path: Path) -> None:
    """The same pool on arrays: split along the whole pool, the blocks are the tasks (the
    check would fire); split within the tasks they are at chance."""
    rng = np.random.default_rng(4)
    labels, offsets, episodes = _labels(rng, 90, lambda i: 4 * (i >= 30) + 2 * (i >= 60))
    tasks = np.repeat(np.arange(3), 30)
    whole = block_score(labels, offsets, episodes, num_primitives=10)
    within = block_score(labels, offsets, episodes, num_primitives=10, task_id=tasks)
    assert whole is not None
    assert within is not None
    assert session_warning([whole]) is not None
    assert session_warning([within]) is None


def test_sessions_across_tasks_taken_in_turns_are_warned(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Two tasks with clean text taken in turns (episode i is task i % 2) within each of
    the three offset sessions: the blocks are split within each task, and there they are
    the sessions."""
    rng = np.random.default_rng(5)
    episodes, texts = [], []
    for i in range(100):
        obj, goal = TASK_ROUTES[i % 2]
        episodes.append(_episode(rng, [obj, goal, np.zeros(3)], _session_offset(i)))
        texts.append(["pick the red block", "pick the blue block"][i % 2])
    root = _write(tmp_path / "ds", episodes, tasks=texts)
    _select(root, tmp_path / "pose", capsys, "--proprio-features", "pose")
    doc = json.loads((tmp_path / "pose" / "selection.json").read_text())
    assert [w["code"] for w in doc["warnings"]] == ["session-blocks"]
    assert doc["setup_checks"]["session_within"] == "tasks"
    [score] = doc["setup_checks"]["session"]
    assert score["nmi"] > 2 * score["chance"]
    assert score["nmi"] - score["chance"] > 0.15
    _select(root, tmp_path / "auto", capsys)
    switch = json.loads((tmp_path / "auto" / "selection.json").read_text())["proprio_features"]
    assert switch["pose"]["source"] == "episode blocks"

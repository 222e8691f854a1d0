"""Real recordings as they come, end to end through the command line.

Three datasets modelled on published recordings (built in ``tests/real_robots.py``): a
Unitree G1 with two dexterous hands (v2.1, 7 of its 12 episodes without their mp4), a
two-hand robot converted for openpi (``state`` / ``actions``, every ``to_timestamp`` one
frame short) and an SO-101 arm whose larger ``gripper.pos`` is open. On each,
``sieve select DATASET --budget 0.5 --out OUT`` with no other flag must cut at the grasp
events (within the 5-frame persistence rule), print the right closed side with the
dimensions it uses, warn of nothing, and ``sieve export`` must write the subset (v2.1 in,
v2.1 out; the G1 with ``--skip-missing-video``) with its frames, carried files and stats.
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

from factories import expected_frame
from real_robots import (
    CAMERA,
    FPS,
    G1_EVENTS,
    IMAGE_SIZE,
    LEFT_EVENTS,
    RIGHT_EVENTS,
    RIGHT_FINGERS,
    SO101_EVENTS,
    TWO_HAND_NAMES,
    g1_dataset,
    segment_cuts,
    so101_dataset,
    two_hand_dataset,
)
from sieve.cli import main
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot import layout

TOLERANCE = 5  # the default --min-hold: a cut lands within it of the event
G1_MISSING = [1, 2, 4, 6, 8, 9, 11]  # episodes whose mp4 is gone
MODALITY = b'{"state": {"right_hand": {"start": 20, "end": 26}}}\n'
TO_TS = layout.video_column(CAMERA, "to_timestamp")
FROM_TS = layout.video_column(CAMERA, "from_timestamp")


def _run(
    argv: list[str], capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> tuple[int, str]:
    """``sieve ARGV`` as the ``sieve`` program runs it: its exit status and everything it
    printed or logged."""
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="sieve"):
        status = main(argv)
    captured = capsys.readouterr()
    return status, captured.out + captured.err + caplog.text


def _select(
    root: Path, out: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> tuple[str, dict]:
    """``sieve select ROOT --budget 0.5 --out OUT``: what it said and its selection.json."""
    status, text = _run(["select", str(root), "--budget", "0.5", "--out", str(out)], capsys, caplog)
    assert status == 0, text
    selection = json.loads((out / "selection.json").read_text())
    assert selection["warnings"] == [], selection["warnings"]  # a sound setup: no alarm
    assert len(selection["selected_episodes"]) == selection["num_episodes"] // 2
    return text, selection


def _report(
    run: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> tuple[int, list[str]]:
    """``sieve report RUN``: how many frames its gallery shows and the gallery's warnings."""
    status, text = _run(["report", str(run)], capsys, caplog)
    assert status == 0, text
    page = (run / "report.html").read_text()
    said = [
        r.getMessage()
        for r in caplog.records
        if r.name == "sieve.report.gallery" and r.levelno >= logging.WARNING
    ]
    return page.count('src="data:image/jpeg;base64,'), said


def _assert_cuts_at(found: list[tuple[int, int]], events: Sequence[int], ep: int) -> None:
    starts = [s for s, _ in found[1:]]
    assert len(starts) == len(events), (ep, starts, events)
    late = [s - e for s, e in zip(starts, events, strict=True)]
    assert all(0 <= d <= TOLERANCE for d in late), (ep, starts, events)


def _assert_subset(out: Path, source: Path, kept: list[int], columns: list[str]) -> None:
    """The subset at ``out`` holds episodes ``kept`` of ``source``: values and frames."""
    subset, src = open_dataset(out), open_dataset(source)
    meta = json.loads((out / layout.SIEVE_EXPORT_PATH).read_text())
    assert meta["original_episode_index"] == kept
    assert subset.num_episodes == len(kept)
    assert subset.cameras == [CAMERA]
    for new, old in enumerate(kept):
        length = src.episode_length(old)
        assert subset.episode_length(new) == length
        for column in columns:
            np.testing.assert_array_equal(
                subset.read_episode(new, [column])[column], src.read_episode(old, [column])[column]
            )
        frames = subset.read_frames(new, CAMERA, np.arange(length))
        assert frames.shape == (length, *IMAGE_SIZE, 3)
        for t in (0, length // 2, length - 1):
            err = np.abs(frames[t].astype(int) - expected_frame(old, t, IMAGE_SIZE)).max()
            assert err <= 8, (new, old, t, err)


def test_g1_with_two_hands_and_missing_videos(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    root = g1_dataset(tmp_path / "g1", video=True, missing_videos=G1_MISSING)
    (root / "meta" / "modality.json").write_bytes(MODALITY)  # GR00T's map of the dimensions
    status, text = _run(["inspect", str(root)], capsys, caplog)
    assert status == 0, text
    assert "videos       7 episode(s) with video problems (7 videos)" in text
    out = tmp_path / "sel"
    text, selection = _select(root, out, capsys, caplog)
    assert text.count("have missing video files") == 1, text
    assert "7 of 12 episodes have missing video files" in text
    # one finger of the right hand: not its thumb rotation (action[-1]), not the idle left
    used = re.search(r"using (action\[(\d+)\]) \(", text)
    assert used is not None, text
    assert int(used[2]) in RIGHT_FINGERS
    assert "the left arm shows no grasps" in text
    assert re.search(
        rf"{re.escape(used[1])}: closed = below [\d.]+ \(open = larger, where 12 of 12"
        r" episodes start\)",
        text,
    ), text
    found = segment_cuts(out)
    for ep, events in enumerate(G1_EVENTS):
        _assert_cuts_at(found[ep], events, ep)
        assert [g for _, g in found[ep]] == [i % 2 for i in range(len(events) + 1)]

    chosen = selection["selected_episodes"]
    gone = [e for e in chosen if e in G1_MISSING]
    kept = [e for e in chosen if e not in G1_MISSING]
    assert gone  # the selection has both kinds
    assert kept
    # the report's gallery shows what decodes and says once what does not
    images, said = _report(out, capsys, caplog)
    assert 0 < images < 3 * 3 * selection["k"]
    assert len(said) == 1
    assert "cannot be read and are left out" in said[0]
    argv = ["export", str(root), "--selection", str(out / "selection.json")]
    status, text = _run([*argv, "--out", str(tmp_path / "no")], capsys, caplog)
    assert status == 1
    assert f"video problems in {len(gone)} episode(s)" in text
    assert not (tmp_path / "no").exists()
    subset = tmp_path / "subset"
    status, text = _run([*argv, "--out", str(subset), "--skip-missing-video"], capsys, caplog)
    assert status == 0, text
    assert f"left out {len(gone)} episode(s) whose videos cannot be read" in text
    assert "carried over, copied as is: meta/modality.json" in text
    info = json.loads((subset / layout.INFO_PATH).read_text())
    assert info["codebase_version"] == "v2.1"  # v2.1 in, v2.1 out (GR00T reads it)
    assert info["total_episodes"] == len(kept)
    assert (subset / "meta" / "modality.json").read_bytes() == MODALITY
    _assert_subset(subset, root, kept, ["observation.state", "action"])
    _assert_stats_recomputed(subset, root, kept)


def _assert_stats_recomputed(subset: Path, source: Path, kept: list[int]) -> None:
    """The v2.1 subset's stats are its own episodes', not the source's."""
    src = open_dataset(source)
    actions = [src.read_episode(ep, ["action"])["action"] for ep in kept]
    stats = json.loads((subset / layout.STATS_PATH).read_text())["action"]
    whole = np.concatenate(actions)
    np.testing.assert_allclose(stats["min"], whole.min(axis=0), rtol=1e-6)
    np.testing.assert_allclose(stats["max"], whole.max(axis=0), rtol=1e-6)
    np.testing.assert_allclose(stats["mean"], whole.mean(axis=0), rtol=1e-5, atol=1e-6)
    old = json.loads((source / layout.STATS_PATH).read_text())["action"]
    assert not np.allclose(old["mean"], stats["mean"])  # the source's would not do
    lines = (subset / layout.EPISODES_STATS_JSONL).read_text().splitlines()
    rows = [json.loads(line) for line in lines]
    assert [r["episode_index"] for r in rows] == list(range(len(kept)))
    for row, values in zip(rows, actions, strict=True):
        np.testing.assert_allclose(row["stats"]["action"]["mean"], values.mean(axis=0), rtol=1e-5)
        assert row["stats"]["action"]["count"] == [len(values)]


def test_two_hands_with_state_and_actions_and_a_short_video_window(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    root = two_hand_dataset(tmp_path / "two", video=True, short_to_timestamp=True)
    source_eps = pq.read_table(next((root / layout.EPISODES_DIR_V3).rglob("*.parquet")))
    windows = np.subtract(source_eps.column(TO_TS), source_eps.column(FROM_TS))
    np.testing.assert_allclose(windows, 99 / FPS)  # 100 frames, a window of 99
    out = tmp_path / "sel"
    text, selection = _select(root, out, capsys, caplog)
    assert "proprio encoder: describing state and actions" in text
    assert selection["config"]["encoder_options"] == {}  # found by their names, no flag
    assert "missing video" not in text
    used = re.search(r"using actions\[(\d+)\]\|actions\[(\d+)\] \(", text)
    assert used is not None, text
    left, right = int(used[1]), int(used[2])
    # one clean joint per hand, not the noisy joint_0 that moves the other way
    assert TWO_HAND_NAMES[left].startswith("left_hand.")
    assert TWO_HAND_NAMES[right].startswith("right_hand.")
    assert not TWO_HAND_NAMES[left].endswith("joint_0.pos")
    assert not TWO_HAND_NAMES[right].endswith("joint_0.pos")
    assert "every one's flips cut segments" in text
    # each hand's own closed side: the left hand's joints go down, the right hand's up
    assert re.search(rf"actions\[{left}\]: closed = below \S+ \(open = larger", text), text
    assert re.search(rf"actions\[{right}\]: closed = above \S+ \(open = smaller", text), text
    found = segment_cuts(out)
    for ep, (lev, rev) in enumerate(zip(LEFT_EVENTS, RIGHT_EVENTS, strict=True)):
        _assert_cuts_at(found[ep], sorted(lev + rev), ep)
        for start, state in found[ep]:  # closed while either hand holds
            holding = any(ev[0] <= start < ev[1] for ev in (lev, rev))
            assert state == int(holding), (ep, start, found[ep])

    # every example's frames decode, by index, in the short windows
    images, said = _report(out, capsys, caplog)
    assert images == 3 * 3 * selection["k"]  # 3 examples x (start, middle, end) per primitive
    assert said == []

    subset = tmp_path / "subset"
    argv = ["export", str(root), "--selection", str(out / "selection.json"), "--out", str(subset)]
    status, text = _run(argv, capsys, caplog)
    assert status == 0, text
    assert "0 re-encoded" in text  # the frames are copied, by index
    assert json.loads((subset / layout.INFO_PATH).read_text())["codebase_version"] == "v3.0"
    _assert_subset(subset, root, selection["selected_episodes"], ["state", "actions"])
    table = pq.read_table(next((subset / layout.EPISODES_DIR_V3).rglob("*.parquet")))
    windows = np.subtract(table.column(TO_TS), table.column(FROM_TS))
    np.testing.assert_allclose(windows, 100 / FPS)  # the subset's windows are whole


def test_so101_whose_larger_gripper_value_is_open(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    root = so101_dataset(tmp_path / "so101", video=True)
    out = tmp_path / "sel"
    text, selection = _select(root, out, capsys, caplog)
    assert "using action[5] (feature names contain 'gripper': 'gripper.pos')" in text
    assert re.search(
        r"action\[5\]: closed = below [\d.]+ \(open = larger, where 6 of 6 episodes start\)", text
    ), text
    found = segment_cuts(out)
    for ep, events in enumerate(SO101_EVENTS):
        _assert_cuts_at(found[ep], events, ep)
        assert [g for _, g in found[ep]] == [0, 1, 0]  # open, holding, open

    subset = tmp_path / "subset"
    argv = ["export", str(root), "--selection", str(out / "selection.json"), "--out", str(subset)]
    status, text = _run(argv, capsys, caplog)
    assert status == 0, text
    kept = selection["selected_episodes"]
    _assert_subset(subset, root, kept, ["observation.state", "action"])
    # the subset segments as the source did: same cuts, same closed side
    status, text = _run(["segment", str(subset), "--out", str(tmp_path / "seg")], capsys, caplog)
    assert status == 0, text
    assert "open = larger" in text
    again = segment_cuts(tmp_path / "seg")
    assert [again[new] for new in range(len(kept))] == [found[old] for old in kept]

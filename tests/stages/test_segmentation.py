"""Segmentation: the rule of docs/method.md section 1 on arrays, and segment_dataset on datasets."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from factories import closed_mask, make_dataset
from sieve.errors import ConfigError, EpisodeDataError
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot.writer import LeRobotV3Writer
from sieve.stages.segmentation import (
    SEGMENTS_SCHEMA,
    SegmentationConfig,
    binarize,
    read_segments,
    segment_block,
    segment_dataset,
    segment_signal,
    segment_signal_arrays,
    segmentation_info,
    validate_segments,
    write_segments,
)


def runs(*pairs: tuple[int, int]) -> np.ndarray:
    """A binary signal from (state, length) runs."""
    return np.concatenate([np.full(n, s, dtype=bool) for s, n in pairs])


def reference_segments(b: np.ndarray, min_hold: int) -> list[tuple[int, int, int]]:
    """A frame-by-frame reading of the rule, written independently of the vectorised one."""
    n = len(b)
    hold = [all(b[t : t + min_hold] == b[t]) and t + min_hold <= n for t in range(n)]
    first_stable = next((t for t in range(n) if hold[t] and (t == 0 or b[t] != b[t - 1])), None)
    if first_stable is None:
        closed = int(b.sum())
        state = int(b[0]) if 2 * closed == n else int(2 * closed > n)
        return [(0, n, state)]
    state = int(b[first_stable])
    out: list[tuple[int, int, int]] = []
    start = 0
    for t in range(1, n):
        if b[t] != b[t - 1] and int(b[t]) != state and hold[t]:
            out.append((start, t, state))
            start, state = t, int(b[t])
    out.append((start, n, state))
    return out


# -- the rule -------------------------------------------------------------------------------
def test_no_flip_is_one_segment() -> None:
    assert segment_signal(np.zeros(30, bool), 5) == [(0, 30, 0)]
    assert segment_signal(np.ones(7, bool), 5) == [(0, 7, 1)]


def test_flip_that_holds_is_a_boundary_at_its_first_frame() -> None:
    b = runs((0, 12), (1, 20), (0, 9))
    assert segment_signal(b, 5) == [(0, 12, 0), (12, 32, 1), (32, 41, 0)]


def test_jitter_shorter_than_min_hold_is_ignored() -> None:
    # closed for 4 frames (< 5) inside an open stretch, then for 1 frame: no boundary at all.
    b = runs((0, 10), (1, 4), (0, 6), (1, 1), (0, 10))
    assert segment_signal(b, 5) == [(0, 31, 0)]


def test_flip_of_exactly_min_hold_frames_counts_and_one_less_does_not() -> None:
    assert segment_signal(runs((0, 10), (1, 5), (0, 10)), 5) == [
        (0, 10, 0),
        (10, 15, 1),
        (15, 25, 0),
    ]
    assert segment_signal(runs((0, 10), (1, 4), (0, 10)), 5) == [(0, 24, 0)]


def test_jitter_before_an_accepted_flip_stays_in_the_earlier_segment() -> None:
    # open ... closed(2) open(1) closed(8): the boundary is at the run that holds (frame 13).
    b = runs((0, 10), (1, 2), (0, 1), (1, 8))
    assert segment_signal(b, 5) == [(0, 13, 0), (13, 21, 1)]


def test_same_state_after_jitter_continues_the_segment() -> None:
    b = runs((1, 8), (0, 2), (1, 8), (0, 6))
    assert segment_signal(b, 5) == [(0, 18, 1), (18, 24, 0)]


def test_leading_jitter_takes_the_first_stable_state() -> None:
    b = runs((1, 3), (0, 10), (1, 6))
    assert segment_signal(b, 5) == [(0, 13, 0), (13, 19, 1)]


def test_flip_with_fewer_than_min_hold_frames_left_is_not_a_boundary() -> None:
    b = runs((0, 20), (1, 4))
    assert segment_signal(b, 5) == [(0, 24, 0)]


def test_nothing_stable_gives_majority_state() -> None:
    assert segment_signal(runs((1, 3), (0, 1), (1, 2)), 5) == [(0, 6, 1)]
    assert segment_signal(runs((1, 2), (0, 2)), 5) == [(0, 4, 1)]  # tie: frame 0


def test_min_hold_one_cuts_at_every_change() -> None:
    b = np.array([0, 1, 1, 0, 1], bool)
    assert segment_signal(b, 1) == [(0, 1, 0), (1, 3, 1), (3, 4, 0), (4, 5, 1)]


@pytest.mark.parametrize("bad", [0, -2, 1.5, True])
def test_bad_min_hold(bad: object) -> None:
    with pytest.raises(ConfigError, match="min_hold must be an integer >= 1"):
        segment_signal(np.zeros(4, bool), bad)  # type: ignore[arg-type]


def test_empty_signal_is_an_error() -> None:
    with pytest.raises(EpisodeDataError, match="empty signal"):
        segment_signal(np.zeros(0, bool), 5)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.tuples(st.booleans(), st.integers(1, 9)), min_size=1, max_size=25),
    st.integers(1, 8),
)
def test_segments_cover_every_frame_and_match_the_frame_by_frame_rule(
    pairs: list[tuple[bool, int]], min_hold: int
) -> None:
    b = runs(*[(int(s), n) for s, n in pairs])
    segs = segment_signal(b, min_hold)
    # contiguous cover of [0, T)
    assert segs[0][0] == 0
    assert segs[-1][1] == len(b)
    assert all(s < e for s, e, _ in segs)
    assert all(a[1] == c[0] for a, c in itertools.pairwise(segs))
    # adjacent segments differ in state; every boundary starts a run that holds min_hold
    assert all(a[2] != c[2] for a, c in itertools.pairwise(segs))
    for s, _, state in segs[1:]:
        assert s + min_hold <= len(b)
        assert np.all(b[s : s + min_hold] == bool(state))
        assert b[s - 1] != b[s]
    assert segs == reference_segments(b, min_hold)
    starts, ends, states = segment_signal_arrays(b, min_hold)
    assert (starts.dtype, ends.dtype, states.dtype) == (np.int64, np.int64, np.int8)
    assert list(zip(starts.tolist(), ends.tolist(), states.tolist(), strict=True)) == segs


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.booleans(), st.integers(1, 9)), min_size=1, max_size=20))
def test_invert_changes_states_not_boundaries(pairs: list[tuple[bool, int]]) -> None:
    signal = np.concatenate([np.full(n, 0.9 if s else 0.1) for s, n in pairs])
    plain = segment_signal(binarize(signal, 0.5), 5)
    inverted = segment_signal(binarize(signal, 0.5, invert=True), 5)
    assert [(s, e) for s, e, _ in plain] == [(s, e) for s, e, _ in inverted]
    assert [1 - g for _, _, g in plain] == [g for _, _, g in inverted]


def test_binarize_threshold_and_invert() -> None:
    x = np.array([-1.0, 0.0, 0.2, 1.0])
    assert binarize(x, 0.0).tolist() == [False, False, True, True]
    assert binarize(x, 0.0, invert=True).tolist() == [True, False, False, False]


def test_long_random_signal_matches_the_reference() -> None:
    rng = np.random.default_rng(0)
    lengths = rng.integers(1, 12, size=3_000)
    b = np.repeat((np.arange(len(lengths)) % 2).astype(bool), lengths)
    segs = segment_signal(b, 5)
    assert segs == reference_segments(b, 5)
    assert 10 < len(segs) < len(lengths)


# -- config ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"min_hold": 0}, "min_hold must be >= 1 and <= 1000000, got 0"),
        ({"min_hold": 2.5}, "min_hold must be a whole number >= 1 and <= 1000000, got 2.5"),
        ({"threshold": float("nan")}, r"gripper_threshold .*, got nan \(SegmentConfig.thr"),
        ({"threshold": "0.5"}, "gripper_threshold must be a number"),
        ({"invert": 1}, "gripper_invert must be True or False, got 1"),
        ({"gripper": "action[1:x]"}, "cannot parse index '1:x'"),
        ({"gripper": 3}, "gripper must be a text or None, got 3"),
    ],
)
def test_config_validation(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        SegmentationConfig(**kwargs)  # type: ignore[arg-type]


# -- table validation -----------------------------------------------------------------------
def _table(ep: list[int], seg: list[int], start: list[int], end: list[int]) -> pa.Table:
    return pa.table(
        {
            "episode_index": pa.array(ep, pa.int64()),
            "segment_index": pa.array(seg, pa.int64()),
            "start_frame": pa.array(start, pa.int64()),
            "end_frame": pa.array(end, pa.int64()),
            "gripper_state": pa.array([0] * len(ep), pa.int8()),
        }
    )


def test_validate_segments_accepts_a_good_table() -> None:
    t = validate_segments(_table([0, 0, 1], [0, 1, 0], [0, 5, 0], [5, 9, 3]))
    assert t.schema.equals(SEGMENTS_SCHEMA)


@pytest.mark.parametrize(
    ("table", "match"),
    [
        (_table([0, 0], [0, 1], [0, 6], [5, 9]), "episode 0 segment 1 breaks contiguity"),
        (_table([0, 0], [0, 2], [0, 5], [5, 9]), "episode 0 segment 2 breaks contiguity"),
        (_table([0], [0], [1], [5]), "episode 0 segment 0 breaks contiguity"),
        (_table([1, 0], [0, 0], [0, 0], [5, 5]), "not sorted"),
        (_table([0], [0], [4], [4]), "empty or reversed"),
    ],
)
def test_validate_segments_rejects(table: pa.Table, match: str) -> None:
    with pytest.raises(EpisodeDataError, match=match):
        validate_segments(table)


def test_validate_segments_missing_column() -> None:
    t = _table([0], [0], [0], [5]).drop_columns(["gripper_state"])
    with pytest.raises(EpisodeDataError, match="lacks column\\(s\\) gripper_state"):
        validate_segments(t)


# -- segment_dataset on datasets written to disk --------------------------------------------
def _expected(mask: np.ndarray, min_hold: int = 5) -> list[tuple[int, int, int]]:
    return reference_segments(mask, min_hold)


@pytest.mark.parametrize("version", ["v3.0", "v2.1", "v2.0"])
def test_segment_dataset_default_gripper_and_threshold(tmp_path: Path, version: str) -> None:
    lengths = [30, 36, 42]
    root = make_dataset(
        tmp_path / "ds", version=version, n_episodes=3, lengths=lengths, with_video=False
    )
    table = segment_dataset(open_dataset(root))
    assert table.schema.remove_metadata().equals(SEGMENTS_SCHEMA)
    rows = table.to_pylist()
    # the factory closes at T//3 and opens at 2T//3
    expected = []
    for ep, n in enumerate(lengths):
        cuts = [0, n // 3, 2 * n // 3, n]
        for j in range(3):
            expected.append(
                {
                    "episode_index": ep,
                    "segment_index": j,
                    "start_frame": cuts[j],
                    "end_frame": cuts[j + 1],
                    "gripper_state": j % 2,
                }
            )
    assert rows == expected
    info = segmentation_info(table)
    assert info["gripper"] == "action[3]"
    assert info["threshold"] == 0.0
    assert info["signal_range"] == [-1.0, 1.0]
    assert info["threshold_source"] == "midpoint"


def test_segment_dataset_jitter_and_flip_at_the_right_frame(tmp_path: Path) -> None:
    # ep 0: a 3-frame close (jitter) at 5, then a real close at 20 and open at 33;
    # ep 1: closes at 10, a 4-frame open blip at 18, opens for real at 30, a 2-frame tail.
    toggles = [[5, 8, 20, 33], [10, 18, 22, 30, 38]]
    root = make_dataset(
        tmp_path / "ds", n_episodes=2, lengths=[40, 40], with_video=False, gripper=toggles
    )
    table = segment_dataset(open_dataset(root), SegmentationConfig(gripper="action[-1]"))
    got = [
        (r["episode_index"], r["start_frame"], r["end_frame"], r["gripper_state"])
        for r in table.to_pylist()
    ]
    assert got == [
        (0, 0, 20, 0),
        (0, 20, 33, 1),
        (0, 33, 40, 0),
        (1, 0, 10, 0),
        (1, 10, 30, 1),
        (1, 30, 40, 0),
    ]
    for ep in range(2):
        mask = closed_mask(toggles, ep, 40)
        ours = [(s, e, g) for e_, s, e, g in got if e_ == ep]
        assert ours == _expected(mask)
    # min_hold 3 accepts the 3-frame close (and ep 1's 4-frame blip), not the 2-frame tail
    t2 = segment_dataset(
        open_dataset(root), SegmentationConfig(gripper="action[-1]", min_hold=3)
    ).to_pylist()
    assert [(r["start_frame"], r["end_frame"]) for r in t2 if r["episode_index"] == 0] == [
        (0, 5),
        (5, 8),
        (8, 20),
        (20, 33),
        (33, 40),
    ]


def test_segment_dataset_state_signal_needs_invert_for_labels(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "ds", n_episodes=2, with_video=False)
    reader = open_dataset(root)
    plain = segment_dataset(reader, SegmentationConfig(gripper="observation.state[-1]"))
    inv = segment_dataset(reader, SegmentationConfig(gripper="observation.state[-1]", invert=True))
    by_action = segment_dataset(reader)
    cols = ["episode_index", "segment_index", "start_frame", "end_frame"]
    assert plain.select(cols).equals(by_action.select(cols))
    assert inv.select(cols).equals(by_action.select(cols))
    # state[-1] is an opening (1 = open): only the inverted reading labels closed correctly
    assert inv.column("gripper_state").equals(by_action.column("gripper_state"))
    assert plain.column("gripper_state").to_pylist() == [
        1 - g for g in by_action.column("gripper_state").to_pylist()
    ]


def test_segment_dataset_given_threshold(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "ds", n_episodes=2, with_video=False)
    # above every value: nothing is closed, every episode is one open segment
    table = segment_dataset(open_dataset(root), SegmentationConfig(threshold=5.0))
    assert table.column("segment_index").to_pylist() == [0, 0]
    assert table.column("gripper_state").to_pylist() == [0, 0]
    assert segmentation_info(table)["threshold_source"] == "given"


def test_segment_dataset_dexterous_multi_index(tmp_path: Path) -> None:
    # a 12-dim state whose dims 7..11 are finger closures: they close at frame 8 and open
    # at frame 20, one finger at a time a frame apart, each with its own gain and noise
    rng = np.random.default_rng(3)
    length = 30
    feats = {"observation.state": {"dtype": "float32", "shape": [12], "names": None}}
    with LeRobotV3Writer(tmp_path / "ds", fps=10, features=feats) as writer:
        state = rng.normal(0.0, 0.02, size=(length, 12))
        for k, dim in enumerate(range(7, 12)):
            closure = np.zeros(length)
            closure[8 + k % 2 : 20 + k % 2] = 0.6 + 0.1 * k
            state[:, dim] += closure
        state[:, :7] += rng.normal(0.0, 5.0, size=(length, 7))  # unrelated joints swing widely
        writer.add_episode({"observation.state": state.astype(np.float32)}, task="t")
    reader = open_dataset(tmp_path / "ds")
    table = segment_dataset(
        reader, SegmentationConfig(gripper="observation.state[7:10,10:12]", min_hold=3)
    )
    got = [(r["start_frame"], r["end_frame"], r["gripper_state"]) for r in table.to_pylist()]
    # the mean of the five fingers crosses the midpoint at 8 (3 of 5 closed) and 20
    assert got == [(0, 8, 0), (8, 20, 1), (20, 30, 0)]
    # the unrelated joints would not give these segments
    wrong = segment_dataset(reader, SegmentationConfig(gripper="observation.state[0:7]"))
    assert [(r["start_frame"], r["end_frame"]) for r in wrong.to_pylist()] != [
        (s, e) for s, e, _ in got
    ]


def test_segment_dataset_missing_column_lists_existing(tmp_path: Path) -> None:
    reader = open_dataset(make_dataset(tmp_path / "ds", n_episodes=1, with_video=False))
    with pytest.raises(
        EpisodeDataError,
        match=r"gripper column 'actions' does not exist .*numeric columns: .*action \[4\]",
    ):
        segment_dataset(reader, SegmentationConfig(gripper="actions[-1]"))


def test_segment_dataset_index_out_of_range(tmp_path: Path) -> None:
    reader = open_dataset(make_dataset(tmp_path / "ds", n_episodes=1, with_video=False))
    with pytest.raises(EpisodeDataError, match=r"index 4 is out of range .* has width 4"):
        segment_dataset(reader, SegmentationConfig(gripper="action[4]"))


def test_segment_dataset_nan_names_episode_and_frame(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    feats = {"action": {"dtype": "float32", "shape": [2], "names": ["x", "gripper"]}}
    # the writer computes stats over the bad values: silence numpy there
    with np.errstate(invalid="ignore"), LeRobotV3Writer(root, fps=10, features=feats) as writer:
        for ep in range(3):
            action = np.zeros((12, 2), np.float32)
            if ep == 2:
                action[9, 1] = np.inf
            writer.add_episode({"action": action}, task="t")
    with pytest.raises(EpisodeDataError, match=r"in episode 2 is inf at frame 9"):
        segment_dataset(open_dataset(root))


def test_segment_dataset_empty_episode(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "ds", version="v2.1", n_episodes=2, with_video=False)
    # empty episode 1 on disk: a parquet file with the schema and no rows, length 0
    path = root / "data/chunk-000/episode_000001.parquet"
    table = pq.read_table(path)
    pq.write_table(table.slice(0, 0), path)
    episodes = [json.loads(x) for x in (root / "meta/episodes.jsonl").read_text().splitlines()]
    episodes[1]["length"] = 0
    (root / "meta/episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in episodes))
    with pytest.raises(EpisodeDataError, match=r"episode 1 .*(no frames|empty|0 frames)"):
        segment_dataset(open_dataset(root), SegmentationConfig(gripper="action[-1]"))


def test_write_read_segments_roundtrip(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "ds", n_episodes=3, with_video=False)
    reader = open_dataset(root)
    table = segment_dataset(reader)
    out = write_segments(table, tmp_path / "out" / "segments.parquet")
    assert [p.name for p in out.parent.iterdir()] == ["segments.parquet"]
    back = read_segments(out, reader=reader)
    assert back.equals(table)
    assert segmentation_info(back) == segmentation_info(table)
    other = open_dataset(make_dataset(tmp_path / "ds2", n_episodes=2, with_video=False))
    with pytest.raises(EpisodeDataError, match="does not match dataset"):
        read_segments(out, reader=other)
    with pytest.raises(EpisodeDataError, match="does not exist"):
        read_segments(tmp_path / "nope.parquet")


@settings(max_examples=300, deadline=None)
@given(
    episodes=st.lists(
        st.lists(st.booleans(), min_size=1, max_size=40).map(np.array), min_size=1, max_size=6
    ),
    min_hold=st.integers(1, 8),
)
def test_segment_block_equals_segment_signal_per_episode(episodes, min_hold):
    offsets = np.concatenate(([0], np.cumsum([len(e) for e in episodes])))
    position, starts, ends, states = segment_block(np.concatenate(episodes), offsets, min_hold)
    got = list(zip(position.tolist(), starts.tolist(), ends.tolist(), states.tolist(), strict=True))
    want = [
        (i, *segment) for i, ep in enumerate(episodes) for segment in segment_signal(ep, min_hold)
    ]
    assert got == want


def test_segment_block_refuses_an_empty_episode():
    with pytest.raises(EpisodeDataError, match="0 frames"):
        segment_block(np.array([True, False]), np.array([0, 2, 2]), 1)


@pytest.mark.parametrize("one_group", [False, True])
def test_segments_are_the_same_whatever_the_row_groups(tmp_path, one_group):
    root = make_dataset(tmp_path / "ds", n_episodes=9, with_video=False, seed=4)
    reference = segment_dataset(open_dataset(root))
    if one_group:  # rewrite the data file as one row group holding every episode
        for path in (root / "data").rglob("*.parquet"):
            table = pq.read_table(path)
            pq.write_table(table, path, row_group_size=table.num_rows)
    again = segment_dataset(open_dataset(root))
    assert again.equals(reference)
    # a restricted reader: blocks with gaps between their episodes
    reader = open_dataset(root).restrict([0, 2, 3, 7])
    subset = segment_dataset(reader)
    keep = np.isin(reference.column("episode_index").to_numpy(), [0, 2, 3, 7])
    assert subset.select(reference.column_names).equals(reference.filter(pa.array(keep)))


def test_an_inferred_closed_side_swaps_labels_but_never_moves_a_cut() -> None:
    """A value at the threshold (a Meta-World effort of exactly 0) is open under the default
    rule; when the closed side is inferred as "below", the same frames split the same way."""
    signal = np.array([0.0, 0.0, 1.0, 1.0, 0.0, -1.0, -1.0, 0.0, 1.0])
    default = binarize(signal, 0.0)
    inferred = binarize(signal, 0.0, invert=True, same_cuts=True)
    assert np.array_equal(inferred, ~default)
    # a given --gripper-invert keeps its strict rule: a value at the threshold is open
    assert binarize(signal, 0.0, invert=True).tolist() == [False] * 5 + [True, True] + [False] * 2


def test_no_clear_start_side_keeps_the_default_closed_above(tmp_path: Path) -> None:
    """Four of seven episodes start closed (above the threshold), short of two thirds: the
    side is not inferred, closed stays above (as in 0.3), and the cuts are the default's."""
    lengths = [30] * 7
    flips = [[10, 20] if ep % 2 else [0, 10, 20] for ep in range(7)]
    root = make_dataset(tmp_path / "ds", n_episodes=7, lengths=lengths, gripper=flips,
                        with_video=False)  # fmt: skip
    table = segment_dataset(open_dataset(root), SegmentationConfig())
    (signal,) = segmentation_info(table)["signals"]
    assert signal["closed"] == "above"
    assert "no clear side" in signal["polarity"]
    for ep in range(7):
        rows = [r for r in table.to_pylist() if r["episode_index"] == ep]
        closed = closed_mask(flips, ep, 30)
        assert [bool(r["gripper_state"]) for r in rows] == [
            bool(closed[r["start_frame"]]) for r in rows
        ]

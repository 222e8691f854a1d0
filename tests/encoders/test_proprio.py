"""The weight-free proprioceptive segment encoder on datasets written to disk."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from factories import make_dataset
from sieve.encoders.base import SegmentEncoder, make_encoder
from sieve.encoders.embed import embed_segments, spans_by_episode
from sieve.encoders.proprio import ProprioEncoder
from sieve.errors import ConfigError, EncoderError, EpisodeDataError
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot.reader import LeRobotReader
from sieve.io.lerobot.writer import LeRobotV3Writer
from sieve.stages.segmentation import segment_dataset


def reference_raw(
    data: dict[str, np.ndarray], spans: list[tuple[int, int]], fps: float
) -> np.ndarray:
    """Raw features by plain loops: start/middle/end/mean/std per column, then durations."""
    rows = []
    for s, e in spans:
        seg = []
        for col in ("observation.state", "action"):
            x = np.asarray(data[col], np.float64)
            w = x[s:e]
            seg += [x[s], x[(s + e - 1) // 2], x[e - 1], w.mean(0), w.std(0)]
        seg += [np.array([(e - s) / fps]), np.array([np.log(e - s)])]
        rows.append(np.concatenate(seg))
    return np.stack(rows)


@pytest.fixture
def dataset(tmp_path: Path) -> tuple[LeRobotReader, dict[int, list[tuple[int, int]]]]:
    root = make_dataset(
        tmp_path / "ds", n_episodes=5, lengths=[30, 36, 42, 48, 25], with_video=False
    )
    reader = open_dataset(root)
    return reader, spans_by_episode(segment_dataset(reader))


def test_matches_a_loop_reference_standardised_over_the_dataset(
    dataset: tuple[LeRobotReader, dict[int, list[tuple[int, int]]]],
) -> None:
    reader, spans = dataset
    enc = ProprioEncoder().fit(reader, spans)
    assert isinstance(enc, SegmentEncoder)
    assert enc.dim == 5 * 8 + 5 * 4 + 2
    assert len(enc.feature_names_) == enc.dim
    assert enc.feature_names_[0] == "observation.state[0]@start"
    raw = np.concatenate(
        [reference_raw(reader.read_episode(ep), spans[ep], reader.fps) for ep in sorted(spans)]
    )
    mean, std = raw.mean(0), raw.std(0)
    constant = std < 1e-9
    expected = (raw - mean) / np.where(constant, 1.0, std)
    got = np.concatenate([enc.encode_episode(reader, ep, spans[ep]) for ep in sorted(spans)])
    assert got.dtype == np.float32
    assert np.isfinite(got).all()
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-4)
    # the gripper columns never change inside a segment, so their std dims are 0 over the
    # whole dataset: such constant dims encode as exactly 0 (not standardised noise)
    gripper_std = [
        enc.feature_names_.index(n) for n in ("observation.state[7]@std", "action[3]@std")
    ]
    assert np.flatnonzero(constant).tolist() == gripper_std
    np.testing.assert_array_equal(got[:, constant], 0.0)
    # non-constant dims are standardised
    np.testing.assert_allclose(got[:, ~constant].mean(0), 0.0, atol=1e-5)
    np.testing.assert_allclose(got[:, ~constant].std(0), 1.0, atol=1e-4)


def test_encode_without_cache_equals_cached(
    dataset: tuple[LeRobotReader, dict[int, list[tuple[int, int]]]],
) -> None:
    reader, spans = dataset
    a = ProprioEncoder().fit(reader, spans)
    first = a.encode_episode(reader, 2, spans[2])  # from the fit cache
    again = a.encode_episode(reader, 2, spans[2])  # read again
    np.testing.assert_array_equal(first, again)
    # other spans than those fitted are read and encoded too
    part = a.encode_episode(reader, 2, [(0, 5), (5, 42)])
    assert part.shape == (2, a.dim)


def test_settings_identify_output(
    dataset: tuple[LeRobotReader, dict[int, list[tuple[int, int]]]],
) -> None:
    reader, spans = dataset
    enc = make_encoder("proprio")
    assert enc.settings["columns"] is None
    enc.fit(reader, spans)
    s = enc.settings
    assert s["name"] == "proprio"
    assert s["columns"] == ["observation.state", "action"]
    assert s["dim"] == enc.dim
    sub = {ep: spans[ep] for ep in (0, 1)}
    assert ProprioEncoder().fit(reader, sub).settings["stats_sha256"] != s["stats_sha256"]


def test_options_columns_position_gripper(
    dataset: tuple[LeRobotReader, dict[int, list[tuple[int, int]]]],
) -> None:
    reader, spans = dataset
    enc = ProprioEncoder(
        columns="action", position="observation.state[0:3]", gripper="action[-1]"
    ).fit(reader, spans)
    assert enc.dim == 5 * 4 + 2 + 5 + 3
    assert enc.feature_names_[-8:] == [
        "ee_dx",
        "ee_dy",
        "ee_dz",
        "ee_displacement",
        "ee_path_length",
        "gripper@start",
        "gripper@end",
        "gripper@mean",
    ]
    out = enc.encode_episode(reader, 0, spans[0])
    assert out.shape == (len(spans[0]), enc.dim)
    # raw path length >= raw displacement, checked on the unstandardised features
    data = reader.read_episode(0)
    raw = enc._raw_features(data, 0, tuple(spans[0]), reader.fps)
    assert np.all(raw[:, -4] >= raw[:, -5] - 1e-9)
    xyz = np.asarray(data["observation.state"], np.float64)[:, :3]
    s, e = spans[0][1]
    np.testing.assert_allclose(raw[1, -8:-5], xyz[e - 1] - xyz[s])
    np.testing.assert_allclose(raw[1, -4], np.linalg.norm(np.diff(xyz[s:e], axis=0), axis=1).sum())


def test_position_auto_detected_from_xyz_names(tmp_path: Path) -> None:
    feats = {
        "observation.state": {
            "dtype": "float32",
            "shape": [5],
            "names": ["hand_x", "hand_y", "hand_z", "gripper", "other"],
        },
        "action": {"dtype": "float32", "shape": [2], "names": None},
    }
    rng = np.random.default_rng(1)
    with LeRobotV3Writer(tmp_path / "ds", fps=10, features=feats) as w:
        for _ in range(3):
            w.add_episode(
                {
                    "observation.state": rng.normal(size=(20, 5)).astype(np.float32),
                    "action": rng.normal(size=(20, 2)).astype(np.float32),
                },
                task="t",
            )
    reader = open_dataset(tmp_path / "ds")
    spans = {ep: [(0, 10), (10, 20)] for ep in range(3)}
    enc = ProprioEncoder().fit(reader, spans)
    assert enc.settings["position"] == "observation.state[0:3]"
    assert "ee_path_length" in enc.feature_names_
    assert ProprioEncoder(position=None).fit(reader, spans).dim == enc.dim - 5


def test_embed_segments_runs_the_encoder(
    dataset: tuple[LeRobotReader, dict[int, list[tuple[int, int]]]],
) -> None:
    reader, _ = dataset
    table = segment_dataset(reader)
    feats = embed_segments(reader, table, make_encoder("proprio"))
    assert feats.values.shape == (table.num_rows, 5 * 8 + 5 * 4 + 2)
    assert feats.episode_index.tolist() == table.column("episode_index").to_pylist()


def test_errors(dataset: tuple[LeRobotReader, dict[int, list[tuple[int, int]]]]) -> None:
    reader, spans = dataset
    with pytest.raises(EncoderError, match="not fitted"):
        ProprioEncoder().encode_episode(reader, 0, spans[0])
    with pytest.raises(ConfigError, match=r"column\(s\) joints not in .*numeric columns: "):
        ProprioEncoder(columns=["joints"]).fit(reader, spans)
    with pytest.raises(ConfigError, match="must select exactly 3 dimensions"):
        ProprioEncoder(position="observation.state[0:2]").fit(reader, spans)
    with pytest.raises(ConfigError, match="non-empty list"):
        ProprioEncoder(columns=[])
    enc = ProprioEncoder().fit(reader, spans)
    with pytest.raises(EpisodeDataError, match=r"episode 0: segment 1 spans frames \[10, 31\)"):
        enc.encode_episode(reader, 0, [(0, 10), (10, 31)])


def test_nan_in_state_names_episode_and_frame(tmp_path: Path) -> None:
    feats = {
        "observation.state": {"dtype": "float32", "shape": [3], "names": None},
        "action": {"dtype": "float32", "shape": [2], "names": None},
    }
    # the writer computes stats over the bad values: silence numpy there
    with (
        np.errstate(invalid="ignore"),
        LeRobotV3Writer(tmp_path / "ds", fps=10, features=feats) as w,
    ):
        for ep in range(2):
            state = np.zeros((15, 3), np.float32)
            if ep == 1:
                state[11, 2] = np.nan
            w.add_episode({"observation.state": state, "action": np.zeros((15, 2))}, task="t")
    reader = open_dataset(tmp_path / "ds")
    with pytest.raises(
        EpisodeDataError,
        match=r"episode 1: column 'observation.state' holds NaN/inf at frame 11",
    ):
        ProprioEncoder().fit(reader, {0: [(0, 15)], 1: [(0, 15)]})


def test_constant_dataset_gives_zeros_not_nan(tmp_path: Path) -> None:
    feats = {"action": {"dtype": "float32", "shape": [2], "names": None}}
    with LeRobotV3Writer(tmp_path / "ds", fps=10, features=feats) as w:
        for _ in range(2):
            w.add_episode({"action": np.ones((10, 2), np.float32)}, task="t")
    reader = open_dataset(tmp_path / "ds")
    spans = {0: [(0, 10)], 1: [(0, 10)]}
    enc = ProprioEncoder().fit(reader, spans)
    out = enc.encode_episode(reader, 1, spans[1])
    np.testing.assert_array_equal(out, 0.0)


def _plain_fit(enc: ProprioEncoder, reader: LeRobotReader, spans: dict) -> tuple:
    """fit's statistics computed plainly: every segment's raw features (one episode at a
    time) stacked, then their mean and population variance."""
    raw = np.concatenate(
        [
            enc._raw_features(reader.read_episode(ep, enc._read_columns), ep, spans[ep], 10)
            for ep in spans
            if spans[ep]
        ]
    )
    return raw.mean(axis=0), raw.var(axis=0)


@pytest.mark.parametrize("one_group", [False, True])
@pytest.mark.parametrize(
    "options",
    [
        {},
        {"gripper": "action[-1]"},
        {"gripper": "action[-1]", "position": "observation.state[0:3]"},
    ],
)
def test_blocks_give_the_values_of_one_episode_at_a_time(
    tmp_path: Path, one_group: bool, options: dict
) -> None:
    import pyarrow.parquet as pq

    root = make_dataset(tmp_path / "ds", n_episodes=12, with_video=False, seed=5)
    if one_group:
        for path in (root / "data").rglob("*.parquet"):
            table = pq.read_table(path)
            pq.write_table(table, path, row_group_size=table.num_rows)
    reader = open_dataset(root)
    spans = spans_by_episode(segment_dataset(reader))
    enc = ProprioEncoder(**options).fit(reader, spans)
    mean, var = _plain_fit(enc, reader, spans)
    # the blocks' statistics merged: the plain ones to float rounding
    np.testing.assert_allclose(enc.mean_, mean, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(enc.scale_[var > 0], np.sqrt(var)[var > 0], rtol=1e-12)
    enc._cache.clear()  # read again, a block at a time
    blocks = dict(enc.encode_episodes(reader, spans, sorted(spans)))
    assert list(blocks) == sorted(spans)
    for ep in sorted(spans):
        one = enc.encode_episode(reader, ep, spans[ep])
        np.testing.assert_array_equal(blocks[ep], one)


def test_a_bad_episode_in_a_block_is_named_and_skippable(tmp_path: Path) -> None:
    feats = {
        "observation.state": {"dtype": "float32", "shape": [3], "names": None},
        "action": {"dtype": "float32", "shape": [2], "names": None},
    }
    with (
        np.errstate(invalid="ignore"),
        LeRobotV3Writer(tmp_path / "ds", fps=10, features=feats) as w,
    ):
        for ep in range(4):
            state = np.random.default_rng(ep).normal(size=(15, 3)).astype(np.float32)
            if ep == 2:
                state[9, 1] = np.inf
            w.add_episode({"observation.state": state, "action": np.zeros((15, 2))}, task="t")
    reader = open_dataset(tmp_path / "ds")
    spans = {ep: [(0, 7), (7, 15)] for ep in range(4)}
    enc = ProprioEncoder().fit(reader.restrict([0, 1, 3]), {e: spans[e] for e in (0, 1, 3)})
    enc._cache.clear()
    with pytest.raises(EpisodeDataError, match=r"episode 2: column 'observation.state'.*frame 9"):
        list(enc.encode_episodes(reader, spans, [0, 1, 2, 3]))
    # the embedding loop goes on from the bad episode one by one and skips it on request
    from sieve.encoders.embed import _run_local
    from sieve.encoders.engine import Sink

    sink = Sink(None, 64)
    _run_local(reader, spans, [0, 1, 2, 3], enc, sink, progress=None, skip_bad=True)
    sink.flush()
    assert sorted(sink.skipped) == [2]
    assert sorted(sink.memory) == [0, 1, 3]
    np.testing.assert_array_equal(sink.memory[3], enc.encode_episode(reader, 3, spans[3]))


def _rowwise_mean_std(x: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> tuple:
    """Per-span mean and std the way 0.3 computed them: the span rows gathered in float64
    and reduced along the rows with reduceat."""
    x = x.astype(np.float64)
    lengths = ends - starts
    offsets = np.concatenate(([0], np.cumsum(lengths)[:-1]))
    g = x[np.repeat(starts - offsets, lengths) + np.arange(int(lengths.sum()))]
    n = lengths[:, None].astype(np.float64)
    mean = np.add.reduceat(g, offsets, axis=0) / n
    dev = g - np.repeat(mean, lengths, axis=0)
    std = np.sqrt(np.add.reduceat(dev * dev, offsets, axis=0) / n)
    flat = np.minimum.reduceat(g, offsets, axis=0) == np.maximum.reduceat(g, offsets, axis=0)
    return mean, np.where(flat, 0.0, std)


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int16])
def test_span_statistics_are_the_row_wise_ones_bit_for_bit(dtype: type) -> None:
    from sieve.encoders.proprio import _span_mean_std

    rng = np.random.default_rng(11)
    x = (rng.normal(size=(700, 5)) * 50).astype(dtype)
    x[100:140, 2] = x[100, 2]  # constant within a span: std exactly 0
    lengths = rng.integers(1, 200, size=12)
    ends = np.cumsum(lengths)
    ends = ends[ends <= len(x)]
    starts = np.concatenate(([0], ends[:-1]))
    starts[3] += 1  # one span starts a frame late: the spans no longer tile the rows
    tiled_ends = np.append(ends[1:], len(x))  # from row 0 to the last row, no gap
    tiled_starts = np.concatenate(([0], tiled_ends[:-1]))
    for first, stop, tiled in [(starts, ends, False), (tiled_starts, tiled_ends, True)]:
        got = _span_mean_std(x, first, stop, tiled=tiled)
        assert got is not None
        want = _rowwise_mean_std(x, first, stop)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
    if dtype != np.int16:
        x[150, 1] = np.nan
        assert _span_mean_std(x, tiled_starts, tiled_ends, tiled=True) is None

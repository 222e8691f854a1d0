"""embed_segments / run_embedding: the local loop over real small LeRobot datasets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from encoder_helpers import corrupt_episode_video, save_tiny_vjepa2, spans_table
from factories import make_dataset
from sieve.encoders import make_encoder
from sieve.encoders.embed import embed_segments, episode_groups, run_embedding, spans_by_episode
from sieve.errors import ConfigError, EncoderError, EpisodeDataError, VideoError
from sieve.io.dispatch import open_dataset
from sieve.stages.segmentation import segment_dataset


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_tiny_vjepa2(tmp_path_factory.mktemp("vjepa2") / "tiny")


@pytest.fixture(scope="module")
def reader(tmp_path_factory: pytest.TempPathFactory):
    return open_dataset(make_dataset(tmp_path_factory.mktemp("ds") / "ds", n_episodes=5))


def test_proprio_features_follow_segments_table(reader) -> None:
    segments = segment_dataset(reader)
    enc = make_encoder("proprio")
    feats = embed_segments(reader, segments, enc)
    assert feats.values.shape == (segments.num_rows, enc.dim)
    np.testing.assert_array_equal(feats.episode_index, segments.column("episode_index").to_numpy())
    np.testing.assert_array_equal(feats.segment_index, segments.column("segment_index").to_numpy())
    # Row for (episode 3, all segments) equals what the encoder gives for that episode.
    spans = spans_by_episode(segments)
    rows = feats.values[feats.episode_index == 3]
    np.testing.assert_allclose(rows, enc.encode_episode(reader, 3, spans[3]), rtol=1e-6)


def test_clip_encoder_batches_across_episodes_like_one_by_one(reader, ckpt: Path) -> None:
    segments = segment_dataset(reader)
    spans = spans_by_episode(segments)
    big = run_embedding(reader, segments, make_encoder("vjepa2", model_path=ckpt, batch_size=7))
    enc = make_encoder("vjepa2", model_path=ckpt, batch_size=1).fit(reader, spans)
    single = np.concatenate([enc.encode_episode(reader, ep, spans[ep]) for ep in sorted(spans)])
    np.testing.assert_allclose(big.features.values, single, rtol=1e-4, atol=1e-5)
    assert big.computed_episodes == 5
    assert big.computed_segments == segments.num_rows
    assert big.skipped == {}
    assert big.reused_episodes == 0


def test_decode_workers_and_progress_bars(reader, ckpt: Path) -> None:
    segments = segment_dataset(reader)
    bars: dict[str, list[int]] = {}

    class Bar:
        def __init__(self, *, desc: str, total: int, unit: str) -> None:
            assert unit == "clip"
            self.desc = desc
            bars[desc] = [total, 0, 0]

        def update(self, n: int = 1) -> None:
            bars[self.desc][1] += n

        def close(self) -> None:
            bars[self.desc][2] += 1

    one = embed_segments(reader, segments, make_encoder("vjepa2", model_path=ckpt, batch_size=2))
    many = run_embedding(
        reader,
        segments,
        make_encoder("vjepa2", model_path=ckpt, batch_size=2),
        progress=Bar,
        decode_workers=3,
    )
    np.testing.assert_allclose(many.features.values, one.values, rtol=1e-5, atol=1e-6)
    n = segments.num_rows
    assert bars == {"decode": [n, n, 1], "encode": [n, n, 1]}


def test_episode_groups_reach_batch_size() -> None:
    spans = {0: [(0, 1)] * 3, 1: [(0, 1)], 2: [(0, 1)] * 2, 3: [(0, 1)]}
    assert list(episode_groups([0, 1, 2, 3], spans, 4)) == [[0, 1], [2, 3]]
    assert list(episode_groups([0, 1, 2, 3], spans, 100)) == [[0, 1, 2, 3]]


def test_segments_table_validated(reader) -> None:
    enc = make_encoder("proprio")
    with pytest.raises(ConfigError, match="lacks column"):
        embed_segments(reader, spans_table({0: [(0, 5)]}).drop(["end_frame"]), enc)
    bad = spans_table({0: [(0, 5), (5, 9)]})
    bad = bad.set_column(1, "segment_index", pa.array(bad.column("segment_index").to_numpy() * 2))
    with pytest.raises(ConfigError, match=r"episode 0: segment indices must run 0\.\.L-1"):
        embed_segments(reader, bad, enc)
    with pytest.raises(ConfigError, match="episode 1 segment 0: empty or negative span"):
        embed_segments(reader, spans_table({1: [(4, 4)]}), enc)
    with pytest.raises(EpisodeDataError, match=r"episode\(s\) \[42\]"):
        embed_segments(reader, spans_table({42: [(0, 5)]}), enc)


def test_corrupt_video_names_episode_and_skip_bad_goes_on(tmp_path: Path, ckpt: Path) -> None:
    root = make_dataset(tmp_path / "ds", version="v2.1", n_episodes=4)
    corrupt_episode_video(root, 2)
    reader = open_dataset(root)
    segments = segment_dataset(reader)
    with pytest.raises(VideoError, match="episode 2"):
        embed_segments(reader, segments, make_encoder("vjepa2", model_path=ckpt))
    res = run_embedding(reader, segments, make_encoder("vjepa2", model_path=ckpt), skip_bad=True)
    assert sorted(res.skipped) == [2]
    assert "episode 2" in res.skipped[2]
    assert sorted(set(res.features.episode_index.tolist())) == [0, 1, 3]


def test_encoder_output_contract_enforced(reader) -> None:
    class Wrong:
        name, dim, settings = "wrong", 4, {}

        def fit(self, reader, spans):
            return self

        def encode_episode(self, reader, ep, spans):
            return np.full((len(spans), 4), np.nan if ep == 1 else 0.0)

    with pytest.raises(EncoderError, match="NaN/inf features for episode 1"):
        embed_segments(reader, spans_table({0: [(0, 3)], 1: [(0, 3)]}), Wrong())
    Wrong.dim = 5
    with pytest.raises(EncoderError, match=r"shape \(1, 4\) for episode 0; expected \(1, 5\)"):
        embed_segments(reader, spans_table({0: [(0, 3)]}), Wrong())

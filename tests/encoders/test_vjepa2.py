"""V-JEPA 2 segment encoder on a real small LeRobot dataset with a tiny random model."""

from __future__ import annotations

import logging
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from encoder_helpers import TINY_VJEPA2, save_tiny_vjepa2, spans_table
from factories import make_dataset
from sieve.encoders import make_encoder
from sieve.encoders._clips import resize_crop, sample_indices
from sieve.encoders.embed import embed_segments
from sieve.encoders.vjepa2 import VJEPA2Encoder, pool_patch_tokens
from sieve.errors import ConfigError, EncoderError, MissingDependencyError
from sieve.io.dispatch import open_dataset

D = TINY_VJEPA2["hidden_size"]


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_tiny_vjepa2(tmp_path_factory.mktemp("vjepa2") / "tiny")


@pytest.fixture(scope="module")
def reader(tmp_path_factory: pytest.TempPathFactory):
    root = make_dataset(
        tmp_path_factory.mktemp("ds") / "ds",
        n_episodes=3,
        lengths=[30, 36, 24],
        image_size=(40, 56),
    )
    return open_dataset(root)


def _encoder(ckpt: Path, **kw) -> VJEPA2Encoder:
    return make_encoder("vjepa2", model_path=ckpt, device="cpu", batch_size=3, **kw)


SPANS = {0: [(0, 10), (10, 30)], 1: [(0, 36)], 2: [(3, 6), (6, 24)]}


def test_sample_indices_cover_segment_inclusive() -> None:
    np.testing.assert_array_equal(sample_indices(0, 10, 8), [0, 1, 3, 4, 5, 6, 8, 9])
    np.testing.assert_array_equal(sample_indices(10, 18, 8), np.arange(10, 18))
    short = sample_indices(5, 8, 8)
    assert short.min() == 5
    assert short.max() == 7
    assert len(short) == 8
    np.testing.assert_array_equal(np.diff(short) >= 0, True)


def test_resize_crop_matches_simple_reference() -> None:
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(2, 3, 36, 50, 3), dtype=np.uint8)
    # Shortest edge already at the target: a pure centre crop.
    out = resize_crop(frames, shortest_edge=36, crop=32)
    np.testing.assert_array_equal(out, frames[:, :, 2:34, 9:41])
    # Down-scaling agrees with PIL's antialiased bilinear resize (the reference the
    # Hugging Face image processors follow) to one grey level.
    from PIL import Image

    img = rng.integers(0, 256, size=(40, 56, 3), dtype=np.uint8)
    ref = np.asarray(Image.fromarray(img).resize((50, 36), Image.BILINEAR))[2:34, 9:41]
    got = resize_crop(img[None], shortest_edge=36, crop=32)[0]
    assert np.abs(got.astype(int) - ref).max() <= 1


def test_features_shape_and_settings(ckpt: Path, reader) -> None:
    enc = _encoder(ckpt)
    feats = embed_segments(reader, spans_table(SPANS), enc)
    assert feats.values.shape == (5, 3 * D)
    assert feats.values.dtype == np.float32
    assert np.isfinite(feats.values).all()
    np.testing.assert_array_equal(feats.episode_index, [0, 0, 1, 2, 2])
    np.testing.assert_array_equal(feats.segment_index, [0, 1, 0, 0, 1])
    assert enc.dim == 3 * D
    s = enc.settings
    assert s["camera"] == "observation.images.main"
    assert (s["crop"], s["shortest_edge"], s["num_frames"], s["precision"]) == (32, 36, 8, "fp32")


def test_pooling_matches_manual_computation(ckpt: Path, reader) -> None:
    from transformers import VJEPA2Model

    enc = _encoder(ckpt).fit(reader, SPANS)
    got = enc.encode_episode(reader, 0, SPANS[0])

    # Manual: frames at the sampled indices, resize 40x56 -> 36x50, crop 32, normalise.
    model = VJEPA2Model.from_pretrained(ckpt).eval()
    mean = np.array([0.485, 0.456, 0.406], dtype=np.float32)
    std = np.array([0.229, 0.224, 0.225], dtype=np.float32)
    for row, (s, e) in enumerate(SPANS[0]):
        frames = reader.read_frames(0, "observation.images.main", sample_indices(s, e, 8))
        crop = resize_crop(frames, shortest_edge=36, crop=32)
        x = (crop.astype(np.float32) / 255.0 - mean) / std  # (T, H, W, C)
        x = torch.from_numpy(x.transpose(0, 3, 1, 2)[None].copy())  # (1, T, C, H, W)
        with torch.no_grad():
            tokens = model(pixel_values_videos=x, skip_predictor=True).last_hidden_state[0].numpy()
        g = 32 // 16
        assert tokens.shape == (8 // 2 * g * g, D)
        sums = np.zeros((4, D))
        for n in range(len(tokens)):  # token n sits at time n // g^2
            sums[n // (g * g)] += tokens[n]
        per_time = sums / (g * g)
        want = np.concatenate([per_time[0], per_time[2], per_time[3]])
        np.testing.assert_allclose(got[row], want, rtol=1e-4, atol=1e-5)


def test_pool_patch_tokens_layout() -> None:
    # Token value = its time index: the pooled first/middle/last blocks are 0, 2, 3.
    t, g, d = 4, 3, 5
    tokens = torch.arange(t).repeat_interleave(g * g)[None, :, None].float().expand(2, -1, d)
    out = pool_patch_tokens(tokens, frames=8, tubelet=2, grid=g)
    np.testing.assert_array_equal(out[0].numpy(), np.repeat([0.0, 2.0, 3.0], d))
    with pytest.raises(EncoderError, match="expected 4\\*3\\*3 = 36"):
        pool_patch_tokens(tokens[:, :-1], frames=8, tubelet=2, grid=g)


def test_different_clips_differ_same_clip_repeats(ckpt: Path, reader) -> None:
    enc = _encoder(ckpt).fit(reader, SPANS)
    a = enc.encode_episode(reader, 1, [(0, 12), (12, 24), (24, 36), (0, 12)])
    dist = np.linalg.norm(a[:, None] - a[None], axis=-1)
    assert dist[0, 1] > 1e-3
    assert dist[1, 2] > 1e-3
    assert dist[0, 2] > 1e-3
    np.testing.assert_allclose(a[0], a[3], atol=1e-6)
    # Batching does not change the result.
    one = np.concatenate([enc.encode_episode(reader, 1, [sp]) for sp in [(0, 12), (12, 24)]])
    np.testing.assert_allclose(one, a[:2], rtol=1e-4, atol=1e-5)


def test_short_segment_sampled_with_repetition_and_logged(ckpt: Path, reader, caplog) -> None:
    import sieve.encoders._clips as clips

    clips._short_logged = False
    enc = _encoder(ckpt).fit(reader, SPANS)
    with caplog.at_level(logging.INFO, logger="sieve.encoders._clips"):
        out = enc.encode_episode(reader, 2, [(3, 6)])
    assert out.shape == (1, 3 * D)
    assert np.isfinite(out).all()
    assert "1 segment(s) shorter than 8 frames" in caplog.text
    assert "sampled with repetition" in caplog.text


def test_unknown_camera_lists_cameras(ckpt: Path, reader) -> None:
    with pytest.raises(
        ConfigError, match=r"camera 'wrist' does not exist.*observation.images.main"
    ):
        _encoder(ckpt, camera="wrist").fit(reader, SPANS)
    assert _encoder(ckpt, camera="main").fit(reader, SPANS).camera_ == "observation.images.main"


def test_checkpoint_not_cached_says_where_and_how(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    enc = make_encoder("vjepa2", model_id="facebook/vjepa2-vitl-fpc64-256", device="cpu")
    with pytest.raises(EncoderError) as info:
        enc.settings  # noqa: B018 - resolving the checkpoint
    msg = str(info.value)
    assert "not in the local Hugging Face cache" in msg
    assert "hf download facebook/vjepa2-vitl-fpc64-256" in msg
    assert "huggingface-cli download facebook/vjepa2-vitl-fpc64-256" in msg
    assert "--encoder-path" in msg
    with pytest.raises(EncoderError, match="does not exist"):
        make_encoder("vjepa2", model_path=tmp_path / "nope").settings  # noqa: B018
    (tmp_path / "empty").mkdir()
    with pytest.raises(EncoderError, match=r"no config\.json"):
        make_encoder("vjepa2", model_path=tmp_path / "empty").settings  # noqa: B018


def test_missing_transformers_names_the_extra(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "transformers", None)
    with pytest.raises(MissingDependencyError, match=r"pip install 'sieve-vla\[video\]'"):
        make_encoder("vjepa2")


def test_pickled_encoder_reloads_weights_and_matches(ckpt: Path, reader) -> None:
    enc = _encoder(ckpt).fit(reader, SPANS)
    want = enc.encode_episode(reader, 0, SPANS[0])
    clone = pickle.loads(pickle.dumps(enc))
    assert clone._model is None  # weights are not shipped, they reload from the path
    np.testing.assert_allclose(clone.encode_episode(reader, 0, SPANS[0]), want, atol=1e-6)


def test_bf16_runs_close_to_fp32(ckpt: Path, reader) -> None:
    a = _encoder(ckpt).fit(reader, SPANS).encode_episode(reader, 0, SPANS[0])
    b = _encoder(ckpt, precision="bf16").fit(reader, SPANS).encode_episode(reader, 0, SPANS[0])
    assert b.dtype == np.float32
    cos = (a * b).sum(1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    assert cos.min() > 0.98


def test_bad_options_rejected() -> None:
    with pytest.raises(ConfigError, match="batch_size must be >= 1, got 0"):
        make_encoder("vjepa2", batch_size=0)
    with pytest.raises(ConfigError, match="num_frames must be an even number"):
        make_encoder("vjepa2", num_frames=7)
    with pytest.raises(ConfigError, match="device must be one of"):
        make_encoder("vjepa2", device="tpu")


def test_loads_from_local_hf_cache_by_model_id(ckpt: Path, reader, tmp_path, monkeypatch) -> None:
    import shutil

    from huggingface_hub import constants

    # The layout huggingface_hub writes: models--org--name/{refs/main, snapshots/<rev>/}.
    repo = tmp_path / "hub" / "models--someone--tiny-vjepa2"
    shutil.copytree(ckpt, repo / "snapshots" / "0123abcd")
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text("0123abcd")
    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(tmp_path / "hub"))
    by_id = make_encoder("vjepa2", model_id="someone/tiny-vjepa2", device="cpu")
    by_path = _encoder(ckpt)
    a = by_id.fit(reader, SPANS).encode_episode(reader, 0, SPANS[0])
    b = by_path.fit(reader, SPANS).encode_episode(reader, 0, SPANS[0])
    np.testing.assert_allclose(a, b, atol=1e-6)
    assert by_id.settings["model"] == "someone/tiny-vjepa2"
    # --encoder-path also accepts a hub id that is in the cache.
    assert make_encoder("vjepa2", model_path="someone/tiny-vjepa2").settings["crop"] == 32


def test_checkpoint_preprocessor_config_overrides_defaults(ckpt: Path, reader, tmp_path) -> None:
    import json
    import shutil

    custom = tmp_path / "custom"
    shutil.copytree(ckpt, custom)
    (custom / "video_preprocessor_config.json").write_text(
        json.dumps({"size": {"shortest_edge": 48}, "image_mean": [0.5] * 3, "image_std": [0.5] * 3})
    )
    enc = _encoder(custom).fit(reader, SPANS)
    assert enc.settings["shortest_edge"] == 48
    a = enc.encode_episode(reader, 0, SPANS[0])
    b = _encoder(ckpt).fit(reader, SPANS).encode_episode(reader, 0, SPANS[0])
    assert np.abs(a - b).max() > 1e-3

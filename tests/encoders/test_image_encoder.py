"""The frame-wise image-model adapter with a tiny random transformers ViT and a torch module."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from encoder_helpers import save_tiny_vit, spans_table
from factories import make_dataset
from sieve.encoders import available_encoders, make_encoder
from sieve.encoders._clips import resize_crop, sample_indices
from sieve.encoders.embed import embed_segments
from sieve.errors import ConfigError
from sieve.io.dispatch import open_dataset

SPANS = {0: [(0, 10), (10, 30)], 1: [(0, 36)]}


@pytest.fixture(scope="module")
def reader(tmp_path_factory: pytest.TempPathFactory):
    root = make_dataset(tmp_path_factory.mktemp("ds") / "ds", n_episodes=2, image_size=(40, 40))
    return open_dataset(root)


@pytest.fixture(scope="module")
def vit(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_tiny_vit(tmp_path_factory.mktemp("vit") / "tiny")


def test_registered() -> None:
    assert {"image", "vjepa2", "proprio"} <= set(available_encoders())


def test_transformers_backbone_concat_start_middle_end(reader, vit: Path) -> None:
    from transformers import ViTModel

    enc = make_encoder("image", model_path=vit, device="cpu")
    feats = embed_segments(reader, spans_table(SPANS), enc)
    assert enc.dim == 3 * 16
    assert feats.values.shape == (3, 48)
    assert enc.settings["image_size"] == 32  # from the model config

    model = ViTModel.from_pretrained(vit).eval()
    mean = np.array([0.485, 0.456, 0.406], np.float32)
    std = np.array([0.229, 0.224, 0.225], np.float32)
    frames = reader.read_frames(0, "observation.images.main", sample_indices(10, 30, 3))
    np.testing.assert_array_equal(sample_indices(10, 30, 3), [10, 20, 29])
    x = (resize_crop(frames, shortest_edge=37, crop=32).astype(np.float32) / 255 - mean) / std
    with torch.no_grad():
        want = model(pixel_values=torch.from_numpy(x.transpose(0, 3, 1, 2).copy())).pooler_output
    np.testing.assert_allclose(feats.values[1], want.numpy().reshape(-1), rtol=1e-4, atol=1e-5)
    assert np.linalg.norm(feats.values[0] - feats.values[1]) > 1e-3


def test_torch_module_with_mean_pooling(reader) -> None:
    torch.manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Conv2d(3, 6, 3), torch.nn.ReLU(), torch.nn.AdaptiveAvgPool2d(1), torch.nn.Flatten()
    )
    enc = make_encoder("image", model=net, image_size=24, pooling="mean", device="cpu")
    feats = embed_segments(reader, spans_table(SPANS), enc)
    assert feats.values.shape == (3, 6)
    concat = make_encoder("image", model=net, image_size=24, device="cpu")
    c = embed_segments(reader, spans_table(SPANS), concat).values.reshape(3, 3, 6)
    np.testing.assert_allclose(feats.values, c.mean(axis=1), rtol=1e-5, atol=1e-6)
    assert enc.settings["model"].startswith("callable-Sequential-")


def test_options_validated() -> None:
    with pytest.raises(ConfigError, match="exactly one of model="):
        make_encoder("image")
    with pytest.raises(ConfigError, match="pooling must be one of"):
        make_encoder("image", model=torch.nn.Identity(), pooling="max")

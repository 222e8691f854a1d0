"""Tiny randomly initialised models and small datasets for the encoder tests."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import torch

from sieve.encoders.base import SegmentSpan

TINY_VJEPA2 = {
    "hidden_size": 32,
    "num_hidden_layers": 2,
    "num_attention_heads": 2,
    "mlp_ratio": 2.0,
    "crop_size": 32,
    "patch_size": 16,
    "tubelet_size": 2,
    "frames_per_clip": 8,
    "pred_hidden_size": 16,
    "pred_num_hidden_layers": 1,
    "pred_num_attention_heads": 2,
    "num_pooler_layers": 1,
}


def save_tiny_vjepa2(path: Path, *, seed: int = 0, **overrides: Any) -> Path:
    """A randomly initialised VJEPA2Model (same class as the real one) saved at ``path``."""
    from transformers import VJEPA2Config, VJEPA2Model

    torch.manual_seed(seed)
    model = VJEPA2Model(VJEPA2Config(**{**TINY_VJEPA2, **overrides}))
    model.save_pretrained(path)
    return path


def save_tiny_vit(path: Path, *, seed: int = 0) -> Path:
    """A randomly initialised transformers ViTModel image backbone saved at ``path``."""
    from transformers import ViTConfig, ViTModel

    torch.manual_seed(seed)
    cfg = ViTConfig(
        hidden_size=16,
        num_hidden_layers=1,
        num_attention_heads=2,
        intermediate_size=32,
        image_size=32,
        patch_size=8,
    )
    ViTModel(cfg).save_pretrained(path)
    return path


def spans_table(spans: dict[int, list[SegmentSpan]]) -> pa.Table:
    """A segments table (the columns embed_segments reads) from ``{ep: [(start, end)]}``."""
    rows = [(ep, i, s, e) for ep in sorted(spans) for i, (s, e) in enumerate(spans[ep])]
    ep, seg, start, end = (np.array(c, dtype=np.int64) for c in zip(*rows, strict=True))
    return pa.table(
        {
            "episode_index": ep,
            "segment_index": seg,
            "start_frame": start,
            "end_frame": end,
            "gripper_state": np.zeros(len(ep), dtype=np.int8),
        }
    )


def corrupt_episode_video(root: Path, episode: int) -> bytes:
    """Truncate the (v2.x, one file per episode) mp4 of ``episode`` to a third.

    Returns the original bytes (to repair it with :func:`restore_episode_video`).
    """
    path = _episode_video(root, episode)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])
    return data


def restore_episode_video(root: Path, episode: int, data: bytes) -> None:
    _episode_video(root, episode).write_bytes(data)


def _episode_video(root: Path, episode: int) -> Path:
    paths = sorted(root.glob(f"videos/**/episode_{episode:06d}.mp4"))
    assert len(paths) == 1, paths
    return paths[0]


class CountingEncoder:
    """Wraps an encoder, counts encode_episode calls, and can fail after N episodes."""

    def __init__(self, inner: Any, *, fail_after: int | None = None) -> None:
        self.inner = inner
        self.name = inner.name
        self.fail_after = fail_after
        self.calls: list[int] = []

    @property
    def dim(self) -> int:
        return int(self.inner.dim)

    @property
    def settings(self) -> dict[str, Any]:
        return self.inner.settings

    def fit(self, reader: Any, spans: Any) -> CountingEncoder:
        self.inner.fit(reader, spans)
        return self

    def encode_episode(self, reader: Any, ep: int, spans: Any) -> np.ndarray:
        if self.fail_after is not None and len(self.calls) >= self.fail_after:
            raise RuntimeError(f"simulated crash before episode {ep}")
        self.calls.append(ep)
        return self.inner.encode_episode(reader, ep, spans)

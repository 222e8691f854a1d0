"""Weight-free per-frame image features for the baselines: decoded camera frames,
box-downsampled to a small square and flattened (values in [0, 1]).

This stands in for the pretrained image networks of the original methods (DemInf's ResNet-18
VAE branch, SCIZOR's Cosmos video tokenizer), which cannot be fetched at run time here. It is
only used when a ``camera`` is named in the method options."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sieve.errors import ConfigError

if TYPE_CHECKING:
    from sieve.io.protocol import DatasetReader

__all__: list[str] = []


def downsample(frames: np.ndarray, size: int) -> np.ndarray:
    """``(n, H, W, 3)`` uint8 -> ``(n, size*size*3)`` float32, by block averaging."""
    n, h, w, c = frames.shape
    ys = np.linspace(0, h, size + 1).astype(int)
    xs = np.linspace(0, w, size + 1).astype(int)
    f = frames.astype(np.float32) / 255.0
    # integral image for exact block means of unequal blocks
    ii = np.zeros((n, h + 1, w + 1, c), dtype=np.float64)
    ii[:, 1:, 1:] = f.cumsum(axis=1).cumsum(axis=2)
    y0, y1 = ys[:-1], np.maximum(ys[1:], ys[:-1] + 1)
    x0, x1 = xs[:-1], np.maximum(xs[1:], xs[:-1] + 1)
    tot = ii[:, y1][:, :, x1] - ii[:, y0][:, :, x1] - ii[:, y1][:, :, x0] + ii[:, y0][:, :, x0]
    area = (y1 - y0)[:, None] * (x1 - x0)[None, :]
    out: np.ndarray = (tot / area[None, :, :, None]).reshape(n, -1).astype(np.float32)
    return out


def check_camera(reader: DatasetReader | None, camera: str | None, *, method: str) -> None:
    if camera is None:
        return
    cams = list(reader.cameras) if reader is not None else []
    if camera not in cams:
        raise ConfigError(
            f"{method}: camera {camera!r} is not in the dataset; cameras: "
            f"{', '.join(cams) or '(none)'}"
        )


def episode_pixels(
    reader: DatasetReader, ep: int, camera: str, frame_indices: np.ndarray, size: int
) -> np.ndarray:
    frames = reader.read_frames(ep, camera, np.asarray(frame_indices, dtype=np.int64))
    return downsample(np.asarray(frames), size)

"""Shared parts of the video encoders: frame sampling, camera choice, resizing, devices.

Preprocessing is written with numpy/torch ops (PyPI torchvision does not load beside the
CPU torch build used here): resize so the shortest edge has a given length (bilinear,
antialiased), centre crop to a square, then scale to [0, 1] and normalise with a mean/std.
Resizing and cropping happen in the decode stage and give uint8 arrays, as the Hugging Face
processors do with uint8 inputs; normalisation happens in the encode stage on the device.
"""

from __future__ import annotations

import contextlib
import json
import logging
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sieve._deps import require
from sieve.encoders.base import SegmentSpan
from sieve.errors import ConfigError, EncoderError, VideoError

if TYPE_CHECKING:
    import torch

    from sieve.io.protocol import DatasetReader

logger = logging.getLogger(__name__)

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
PREPROCESSOR_FILES = ("video_preprocessor_config.json", "preprocessor_config.json")
DEVICES = ("auto", "cpu", "cuda")
PRECISIONS = ("auto", "fp32", "bf16")

_short_logged = False


def require_torch(purpose: str) -> Any:
    return require("torch", extra="video", purpose=purpose)


def sample_indices(start: int, end: int, n: int) -> np.ndarray:
    """``n`` frame indices spread uniformly over ``[start, end)`` (end exclusive).

    The first and last frames of the segment are always included: the indices are
    ``linspace(start, end - 1, n)`` rounded half up. A segment shorter than ``n`` frames
    repeats frames.
    """
    if end <= start:
        raise ConfigError(f"empty segment [{start}, {end})")
    return np.floor(np.linspace(start, end - 1, n) + 0.5).astype(np.int64)


def resolve_camera(reader: DatasetReader, camera: str | None) -> str:
    """The camera to read: ``camera`` if the dataset has it, else the first one."""
    cameras = list(reader.cameras)
    if not cameras:
        raise ConfigError(
            f"the dataset at {reader.root} has no video streams; use --encoder proprio"
        )
    if camera is None:
        return cameras[0]
    if camera in cameras:
        return camera
    # Accept the short name ("main" for "observation.images.main").
    short = [c for c in cameras if c.split(".")[-1] == camera]
    if len(short) == 1:
        return short[0]
    raise ConfigError(f"camera {camera!r} does not exist; the dataset has: {', '.join(cameras)}")


def load_span_frames(
    reader: DatasetReader,
    episode_index: int,
    camera: str,
    spans: Sequence[SegmentSpan],
    n: int,
) -> np.ndarray:
    """Frames of every span, ``(len(spans), n, H, W, 3)`` uint8, read in one call."""
    global _short_logged
    idx = np.stack([sample_indices(s, e, n) for s, e in spans])
    short = sum(1 for s, e in spans if e - s < n)
    if short:
        level = logging.DEBUG if _short_logged else logging.INFO
        logger.log(
            level,
            "episode %d: %d segment(s) shorter than %d frames; their frames are sampled"
            " with repetition%s",
            episode_index,
            short,
            n,
            "" if _short_logged else " (further episodes like this are logged at DEBUG)",
        )
        _short_logged = True
    unique, inverse = np.unique(idx, return_inverse=True)
    frames = np.asarray(reader.read_frames(episode_index, camera, unique))
    if frames.ndim != 4 or frames.shape[0] != len(unique) or frames.shape[-1] != 3:
        raise VideoError(
            f"episode {episode_index}: camera {camera!r} returned frames of shape"
            f" {frames.shape} for {len(unique)} requested frames; the video may be truncated"
        )
    return frames[inverse.reshape(idx.shape)]


def resize_crop(frames: np.ndarray, *, shortest_edge: int, crop: int) -> np.ndarray:
    """Resize ``(..., H, W, 3)`` uint8 frames (shortest edge), centre crop, return uint8."""
    torch = require_torch("video preprocessing")
    lead = frames.shape[:-3]
    h, w = frames.shape[-3:-1]
    x = torch.from_numpy(np.ascontiguousarray(frames.reshape(-1, h, w, 3)))
    x = x.permute(0, 3, 1, 2).float()
    scale = shortest_edge / min(h, w)
    nh, nw = max(crop, round(h * scale)), max(crop, round(w * scale))
    if (nh, nw) != (h, w):
        x = torch.nn.functional.interpolate(
            x, size=(nh, nw), mode="bilinear", align_corners=False, antialias=True
        )
    top, left = (nh - crop) // 2, (nw - crop) // 2
    x = x[:, :, top : top + crop, left : left + crop]
    out: np.ndarray = x.round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1).numpy()
    return out.reshape(*lead, crop, crop, 3)


def normalise(x: torch.Tensor, mean: Sequence[float], std: Sequence[float]) -> torch.Tensor:
    """uint8 ``(..., H, W, 3)`` -> float ``(..., 3, H, W)`` scaled to [0,1] and normalised."""
    th = require_torch("video preprocessing")
    x = x.movedim(-1, -3).float().div_(255.0)
    shape = [1] * (x.ndim - 3) + [3, 1, 1]
    m = th.tensor(mean, dtype=x.dtype, device=x.device).reshape(shape)
    s = th.tensor(std, dtype=x.dtype, device=x.device).reshape(shape)
    out: torch.Tensor = (x - m) / s
    return out


def resolve_device(device: str) -> str:
    if device not in DEVICES:
        raise ConfigError(f"device must be one of {DEVICES}, got {device!r}")
    torch = require_torch("running a video encoder")
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device 'cuda' asked for but torch sees no CUDA GPU; use --device cpu")
    return device


def resolve_precision(precision: str, device: str) -> str:
    if precision not in PRECISIONS:
        raise ConfigError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision == "auto":
        return "bf16" if device == "cuda" else "fp32"
    return precision


def torch_dtype(precision: str) -> Any:
    torch = require_torch("running a video encoder")
    return torch.bfloat16 if precision == "bf16" else torch.float32


@contextlib.contextmanager
def quiet_transformers(transformers: Any) -> Iterator[None]:
    """Hide transformers' own loading progress bars (bars belong to the CLI)."""
    tlog = transformers.utils.logging
    was_enabled = tlog.is_progress_bar_enabled()
    tlog.disable_progress_bar()
    try:
        yield
    finally:
        if was_enabled:
            tlog.enable_progress_bar()


def read_preprocessor_config(model_dir: Path | None) -> dict[str, Any]:
    """The Hugging Face preprocessor JSON next to a checkpoint, or ``{}``."""
    if model_dir is None:
        return {}
    for name in PREPROCESSOR_FILES:
        p = model_dir / name
        if p.is_file():
            try:
                data = json.loads(p.read_text())
            except json.JSONDecodeError as exc:
                raise EncoderError(f"{p} is not valid JSON: {exc}") from exc
            return data if isinstance(data, dict) else {}
    return {}


def mean_std(pre: dict[str, Any]) -> tuple[tuple[float, ...], tuple[float, ...]]:
    mean = tuple(float(v) for v in pre.get("image_mean", IMAGENET_MEAN))
    std = tuple(float(v) for v in pre.get("image_std", IMAGENET_STD))
    if len(mean) != 3 or len(std) != 3 or min(std) <= 0:
        raise EncoderError(f"preprocessor mean/std must be 3 positive values, got {mean}, {std}")
    return mean, std


def hub_fetch_hint(model_id: str) -> str:
    return (
        f"fetch it once with `hf download {model_id}` (older huggingface_hub:"
        f" `huggingface-cli download {model_id}`), pass --encoder-path DIR pointing at a"
        " saved checkpoint, or allow downloading explicitly with --allow-download"
        " (allow_download=True in Python)"
    )


def resolve_checkpoint(
    path: str | Path | None, model_id: str, *, allow_download: bool, what: str
) -> Path:
    """A local checkpoint directory: ``path`` if given, else ``model_id`` in the HF cache.

    Never touches the network unless ``allow_download``.
    """
    if path is not None:
        p = Path(path).expanduser()
        if p.is_dir():
            if not (p / "config.json").is_file():
                raise EncoderError(
                    f"{p} has no config.json: not a saved Hugging Face {what} checkpoint"
                )
            return p
        if p.exists():
            raise EncoderError(f"--encoder-path {p} is a file; give the checkpoint directory")
        if "/" not in str(path) or str(path).startswith((".", "/", "~")):
            raise EncoderError(f"--encoder-path {p} does not exist")
        model_id = str(path)  # looks like a hub id: look it up in the cache
    hub = require("huggingface_hub", extra="video", purpose=f"loading {what} checkpoints")
    from huggingface_hub import constants

    try:
        return Path(hub.snapshot_download(model_id, local_files_only=not allow_download))
    except Exception as exc:  # LocalEntryNotFoundError, or a network/auth error
        if allow_download:
            raise EncoderError(f"could not download {model_id}: {exc}") from exc
        raise EncoderError(
            f"{what} checkpoint {model_id!r} is not in the local Hugging Face cache"
            f" (looked in {constants.HF_HUB_CACHE}; set HF_HUB_CACHE or HF_HOME to look"
            f" elsewhere). SIEVE never downloads on its own: {hub_fetch_hint(model_id)}"
        ) from exc

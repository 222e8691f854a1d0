"""``--encoder image``: any image model applied frame-wise, pooled over the segment.

Per segment, ``num_frames`` frames at ``round(linspace(start, end - 1, num_frames))`` (3 by
default: the first, middle and last frame) are resized (shortest edge), centre-cropped to
``image_size``, normalised, and encoded one by one by an image model mapping
``(N, 3, H, W)`` float tensors to ``(N, D)``. The per-frame vectors are concatenated
(``pooling="concat"``, ``num_frames * D``) or averaged (``pooling="mean"``, ``D``).

The model is either a callable / ``torch.nn.Module`` given as ``model=`` (Python API), or
a Hugging Face image backbone loaded with ``transformers.AutoModel`` from ``model_path``
(a directory or a hub id in the local cache; never downloaded unless ``allow_download``).
For a transformers model the frame vector is ``pooler_output`` when the model has one,
else the mean of ``last_hidden_state`` over tokens (or over space for conv feature maps).
"""

from __future__ import annotations

import hashlib
import inspect
import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sieve._deps import require
from sieve.encoders import _clips
from sieve.encoders.base import SegmentSpan, register_encoder
from sieve.errors import ConfigError, EncoderError

if TYPE_CHECKING:
    from sieve.io.protocol import DatasetReader

__all__ = ["ImageEncoder", "frame_vectors"]

logger = logging.getLogger(__name__)

POOLINGS = ("concat", "mean")


def frame_vectors(output: Any) -> Any:
    """The per-image vectors ``(N, D)`` of a model output (tensor or transformers output)."""
    torch = _clips.require_torch("the image encoder")
    if not isinstance(output, torch.Tensor):
        pooled = getattr(output, "pooler_output", None)
        if pooled is not None:
            output = pooled
        elif getattr(output, "last_hidden_state", None) is not None:
            output = output.last_hidden_state
        elif isinstance(output, (tuple, list)) and output:
            output = output[0]
        else:
            raise EncoderError(
                f"image model returned {type(output).__name__}; expected a tensor or an output"
                " with pooler_output / last_hidden_state"
            )
    if output.ndim == 4:  # (N, C, h, w) feature maps
        output = output.mean(dim=(2, 3))
    elif output.ndim == 3:  # (N, tokens, D)
        output = output.mean(dim=1)
    elif output.ndim > 4 or output.ndim < 2:
        raise EncoderError(f"image model output has shape {tuple(output.shape)}; expected (N, D)")
    return output.reshape(output.shape[0], -1)


class ImageEncoder:
    """Frame-wise image-model segment encoder (a :class:`~sieve.encoders.embed.ClipEncoder`)."""

    name = "image"

    def __init__(
        self,
        *,
        model: Callable[[Any], Any] | None = None,
        model_path: str | Path | None = None,
        camera: str | None = None,
        image_size: int | None = None,
        num_frames: int = 3,
        pooling: str = "concat",
        mean: Sequence[float] | None = None,
        std: Sequence[float] | None = None,
        device: str = "auto",
        precision: str = "auto",
        batch_size: int = 64,
        allow_download: bool = False,
    ) -> None:
        if (model is None) == (model_path is None):
            raise ConfigError(
                "the image encoder needs exactly one of model= (a callable) or model_path="
                " (--encoder-path: a transformers image backbone)"
            )
        if num_frames < 1:
            raise ConfigError(f"num_frames must be >= 1, got {num_frames!r}")
        if pooling not in POOLINGS:
            raise ConfigError(f"pooling must be one of {POOLINGS}, got {pooling!r}")
        if batch_size < 1:
            raise ConfigError(f"batch_size must be >= 1, got {batch_size!r}")
        if image_size is not None and image_size < 8:
            raise ConfigError(f"image_size must be >= 8 pixels, got {image_size!r}")
        if device not in _clips.DEVICES:
            raise ConfigError(f"device must be one of {_clips.DEVICES}, got {device!r}")
        if precision not in _clips.PRECISIONS:
            raise ConfigError(f"precision must be one of {_clips.PRECISIONS}, got {precision!r}")
        _clips.require_torch("the image encoder")
        self._model = model
        self.model_path = model_path
        self.camera = camera
        self.image_size = image_size
        self.num_frames = num_frames
        self.pooling = pooling
        self.mean = tuple(mean) if mean is not None else None
        self.std = tuple(std) if std is not None else None
        self.device = device
        self.precision = precision
        self.batch_size = batch_size
        self.allow_download = allow_download
        self._checkpoint: Path | None = None
        self.camera_: str | None = None
        self.size_: int | None = None
        self.frame_dim_: int | None = None
        self.dim = 0

    @property
    def settings(self) -> dict[str, Any]:
        if self._checkpoint is not None:
            model = str(self.model_path)
        else:
            model = f"callable-{type(self._model).__name__}"
            state = getattr(self._model, "state_dict", None)
            if callable(state):  # identify an in-memory torch module by its weights
                h = hashlib.sha256()
                for k, v in state().items():
                    h.update(k.encode())
                    h.update(v.detach().cpu().float().numpy().tobytes())
                model += "-" + h.hexdigest()[:12]
        return {
            "model": model,
            "camera": self.camera_ or self.camera,
            "image_size": self.size_ or self.image_size,
            "num_frames": self.num_frames,
            "pooling": self.pooling,
            "mean": self.mean_std_[0] if hasattr(self, "mean_std_") else self.mean,
            "std": self.mean_std_[1] if hasattr(self, "mean_std_") else self.std,
            "precision": getattr(self, "precision_", None) or self.precision,
        }

    # -- the encoder protocol --------------------------------------------------------------
    def fit(self, reader: DatasetReader, spans: dict[int, Sequence[SegmentSpan]]) -> ImageEncoder:
        self.camera_ = _clips.resolve_camera(reader, self.camera)
        self._setup()
        return self

    def load_clips(
        self, reader: DatasetReader, episode_index: int, spans: Sequence[SegmentSpan]
    ) -> np.ndarray:
        if self.camera_ is None or self.size_ is None:
            raise EncoderError("ImageEncoder is not fitted: call fit(reader, spans) first")
        frames = _clips.load_span_frames(
            reader, episode_index, self.camera_, spans, self.num_frames
        )
        edge = round(self.size_ * 256 / 224)
        return _clips.resize_crop(frames, shortest_edge=edge, crop=self.size_)

    def encode_clips(self, clips: np.ndarray) -> np.ndarray:
        torch = _clips.require_torch("the image encoder")
        model = self._setup()
        size = int(self.size_ or 0)
        n, t = clips.shape[:2]
        x = torch.from_numpy(np.ascontiguousarray(clips)).to(self.device_)
        x = _clips.normalise(x, *self.mean_std_).reshape(n * t, 3, size, size)
        with torch.inference_mode():
            vecs = frame_vectors(model(x.to(self.dtype_))).float().reshape(n, t, -1)
        out = vecs.reshape(n, -1) if self.pooling == "concat" else vecs.mean(dim=1)
        result: np.ndarray = out.cpu().numpy()
        return result

    def encode_episode(
        self, reader: DatasetReader, episode_index: int, spans: Sequence[SegmentSpan]
    ) -> np.ndarray:
        return self.encode_clips(self.load_clips(reader, episode_index, spans))

    # -- model -----------------------------------------------------------------------------
    def _setup(self) -> Any:
        torch = _clips.require_torch("the image encoder")
        if getattr(self, "device_", None) is None:
            self.device_ = _clips.resolve_device(self.device)
            self.precision_ = _clips.resolve_precision(self.precision, self.device_)
            self.dtype_ = _clips.torch_dtype(self.precision_)
        pre: dict[str, Any] = {}
        if self._model is None or (self.model_path is not None and self._checkpoint is None):
            self._checkpoint = _clips.resolve_checkpoint(
                self.model_path,
                str(self.model_path),
                allow_download=self.allow_download,
                what="image model",
            )
            pre = _clips.read_preprocessor_config(self._checkpoint)
        if self._model is None:
            self._model = self._load_transformers(pre)
        if self.size_ is None:
            self.size_ = self.image_size or _size_from(self._model, pre) or 224
        if not hasattr(self, "mean_std_"):
            m, s = _clips.mean_std(pre)
            self.mean_std_ = (self.mean or m, self.std or s)
        if getattr(self, "_placed", None) != (self.device_, self.precision_):
            to = getattr(self._model, "to", None)
            if callable(to):
                self._model = to(device=self.device_, dtype=self.dtype_)
            if isinstance(self._model, torch.nn.Module):
                self._model.eval()
            self._placed = (self.device_, self.precision_)
        if self.frame_dim_ is None:
            probe = torch.zeros(
                1, 3, self.size_, self.size_, device=self.device_, dtype=self.dtype_
            )
            with torch.inference_mode():
                self.frame_dim_ = int(frame_vectors(self._model(probe)).shape[1])
            self.dim = self.frame_dim_ * (self.num_frames if self.pooling == "concat" else 1)
        return self._model

    def _load_transformers(self, pre: dict[str, Any]) -> Any:
        transformers = require("transformers", extra="video", purpose="the image encoder")
        auto = transformers.AutoModel
        try:
            with _clips.quiet_transformers(transformers):
                hf = auto.from_pretrained(self._checkpoint, local_files_only=True)
        except Exception as exc:
            raise EncoderError(
                f"could not load an image model from {self._checkpoint}: {exc}"
            ) from exc
        model_type = str(getattr(hf.config, "model_type", "") or "")
        if (
            model_type.startswith("vjepa")
            or "pixel_values" not in inspect.signature(hf.forward).parameters
        ):
            hint = (
                "; it is a V-JEPA 2 video model: use --encoder vjepa2"
                if model_type.startswith("vjepa")
                else ""
            )
            raise EncoderError(
                f"{self._checkpoint} holds a {type(hf).__name__}, which does not take single"
                f" images (pixel_values){hint}. --encoder image needs an image backbone such"
                " as a ViT, DINOv2 or SigLIP vision checkpoint"
            )
        logger.info("loaded image model %s from %s", type(hf).__name__, self._checkpoint)
        self._hf_config = hf.config
        return _PixelValues(hf)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        if self._checkpoint is not None:
            state["_model"] = None
        state["_placed"] = None
        state["device_"] = None
        return state


class _PixelValues:
    """Call a transformers vision model with ``pixel_values=``."""

    def __init__(self, model: Any) -> None:
        self.model = model
        self.config = model.config

    def __call__(self, x: Any) -> Any:
        return self.model(pixel_values=x)

    def to(self, **kwargs: Any) -> _PixelValues:
        self.model = self.model.to(**kwargs).eval()
        return self


def _size_from(model: Any, pre: dict[str, Any]) -> int | None:
    crop = pre.get("crop_size")
    if isinstance(crop, dict) and "height" in crop:
        return int(crop["height"])
    if isinstance(crop, int):
        return crop
    size = getattr(getattr(model, "config", None), "image_size", None)
    if isinstance(size, int):
        return size
    if isinstance(size, (list, tuple)) and size:
        return int(size[0])
    return None


register_encoder("image", ImageEncoder)

"""``--encoder vjepa2``: V-JEPA 2 clip features through Hugging Face transformers.

Per segment (docs/method.md, section 2): 8 frames at ``round(linspace(start, end - 1, 8))`` (the
segment's first and last frames included; ``end`` is exclusive), resized so the shortest
edge is ``crop * 256 / 224`` (292 for the 256 px checkpoints), centre-cropped to the model's
``crop_size``, normalised with ImageNet mean/std (or the checkpoint's preprocessor values),
and fed as ``pixel_values_videos`` (B, T, C, H, W) with ``skip_predictor=True``. The encoder's
patch tokens (B, T/tubelet * G * G, D), G = crop / patch, are reshaped to (T/tubelet, G, G, D),
averaged over space, and the first, middle (index ``T'/2``) and last temporal positions
are concatenated: a ``3 * D`` vector (3,072 for ViT-L).

The checkpoint comes from ``--encoder-path`` (a directory or a hub id) or the local Hugging
Face cache (default ``facebook/vjepa2-vitl-fpc64-256``); nothing is downloaded unless
``allow_download=True``. Reference: Assran et al., "V-JEPA 2" (2025), and the transformers
``VJEPA2Model`` documentation.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sieve._deps import require
from sieve.encoders import _clips
from sieve.encoders.base import SegmentSpan, register_encoder
from sieve.errors import ConfigError, EncoderError

if TYPE_CHECKING:
    from sieve.io.protocol import DatasetReader

__all__ = ["DEFAULT_MODEL_ID", "VJEPA2Encoder", "pool_patch_tokens"]

logger = logging.getLogger(__name__)

DEFAULT_MODEL_ID = "facebook/vjepa2-vitl-fpc64-256"


def pool_patch_tokens(tokens: Any, *, frames: int, tubelet: int, grid: int) -> Any:
    """(B, T/tubelet * G * G, D) patch tokens -> (B, 3 * D): first/middle/last time means.

    Token ``n`` sits at time ``n // G^2``, row ``(n // G) % G``, column ``n % G``.
    """
    b, n, d = tokens.shape
    t = frames // tubelet
    if n != t * grid * grid:
        raise EncoderError(
            f"V-JEPA 2 returned {n} tokens per clip; expected {t}*{grid}*{grid} = {t * grid * grid}"
            f" for {frames} frames, tubelet {tubelet}, patch grid {grid}"
        )
    per_time = tokens.float().reshape(b, t, grid, grid, d).mean(dim=(2, 3))  # (B, T', D)
    picks = [0, t // 2, t - 1]
    return per_time[:, picks, :].reshape(b, 3 * d)


class VJEPA2Encoder:
    """V-JEPA 2 segment encoder (a :class:`~sieve.encoders.embed.ClipEncoder`).

    Options: ``model_path`` (checkpoint dir or hub id), ``model_id`` (cache look-up when no
    path), ``camera`` (default: the dataset's first), ``device`` auto|cpu|cuda,
    ``precision`` auto|fp32|bf16 (auto: bf16 on CUDA), ``batch_size`` clips per forward,
    ``num_frames`` (8), ``allow_download``, or ``model`` (an already-built ``VJEPA2Model``).
    """

    name = "vjepa2"

    def __init__(
        self,
        *,
        model_path: str | Path | None = None,
        model_id: str = DEFAULT_MODEL_ID,
        camera: str | None = None,
        device: str = "auto",
        precision: str = "auto",
        batch_size: int = 32,
        num_frames: int = 8,
        allow_download: bool = False,
        model: Any = None,
    ) -> None:
        if batch_size < 1:
            raise ConfigError(f"batch_size must be >= 1, got {batch_size!r}")
        if num_frames < 2 or num_frames % 2:
            raise ConfigError(f"num_frames must be an even number >= 2, got {num_frames!r}")
        if device not in _clips.DEVICES:
            raise ConfigError(f"device must be one of {_clips.DEVICES}, got {device!r}")
        if precision not in _clips.PRECISIONS:
            raise ConfigError(f"precision must be one of {_clips.PRECISIONS}, got {precision!r}")
        _require_transformers()  # fail now, with the extra to install, not mid-run
        self.model_path = model_path
        self.model_id = model_id
        self.camera = camera
        self.device = device
        self.precision = precision
        self.batch_size = batch_size
        self.num_frames = num_frames
        self.allow_download = allow_download
        self._model = model
        self._checkpoint: Path | None = None
        self._pre: dict[str, Any] = {}  # the checkpoint's preprocessor JSON, if any
        self._config: Any = model.config if model is not None else None
        self.camera_: str | None = None
        self.dim = 3 * int(self._config.hidden_size) if self._config is not None else 0

    # -- configuration -----------------------------------------------------------------
    def _ensure_config(self) -> Any:
        if self._config is None:
            transformers = _require_transformers()
            self._checkpoint = _clips.resolve_checkpoint(
                self.model_path, self.model_id, allow_download=self.allow_download, what="V-JEPA 2"
            )
            try:
                self._config = transformers.VJEPA2Config.from_pretrained(self._checkpoint)
            except Exception as exc:
                raise EncoderError(
                    f"{self._checkpoint} does not hold a V-JEPA 2 config: {exc}"
                ) from exc
            self._pre = _clips.read_preprocessor_config(self._checkpoint)
            self.dim = 3 * int(self._config.hidden_size)
        return self._config

    @property
    def crop(self) -> int:
        return int(self._ensure_config().crop_size)

    @property
    def shortest_edge(self) -> int:
        self._ensure_config()
        size = self._pre.get("size") or {}
        if isinstance(size, dict) and "shortest_edge" in size:
            return int(size["shortest_edge"])
        return int(self.crop * 256 / 224)

    @property
    def settings(self) -> dict[str, Any]:
        cfg = self._ensure_config()
        return {
            "model": self._model_identity(),
            "camera": self.camera_ or self.camera,
            "num_frames": self.num_frames,
            "crop": int(cfg.crop_size),
            "shortest_edge": self.shortest_edge,
            "precision": getattr(self, "precision_", None) or self.precision,
            "pooling": "space-mean/time-first-middle-last",
        }

    def _model_identity(self) -> str:
        cfg = self._ensure_config()
        if self._checkpoint is not None:
            return str(self.model_path or self.model_id)
        # An in-memory model (tests, benchmarks): identify it by its config.
        return "config-" + hashlib.sha256(cfg.to_json_string().encode()).hexdigest()[:12]

    # -- the encoder protocol --------------------------------------------------------------
    def fit(self, reader: DatasetReader, spans: dict[int, Sequence[SegmentSpan]]) -> VJEPA2Encoder:
        # Resolve camera, checkpoint/config and device now (errors surface before any work);
        # the weights load on the first batch, so a run that only reuses the store, or a
        # Ray driver whose actors hold the model, never loads them.
        self.camera_ = _clips.resolve_camera(reader, self.camera)
        self._ensure_config()
        self._resolve_device()
        return self

    def load_clips(
        self, reader: DatasetReader, episode_index: int, spans: Sequence[SegmentSpan]
    ) -> np.ndarray:
        if self.camera_ is None:
            raise EncoderError("VJEPA2Encoder is not fitted: call fit(reader, spans) first")
        frames = _clips.load_span_frames(
            reader, episode_index, self.camera_, spans, self.num_frames
        )
        return _clips.resize_crop(frames, shortest_edge=self.shortest_edge, crop=self.crop)

    def encode_clips(self, clips: np.ndarray) -> np.ndarray:
        torch = _clips.require_torch("the V-JEPA 2 encoder")
        model = self._ensure_model()
        cfg = self._config
        mean, std = _clips.mean_std(self._pre)
        x = torch.from_numpy(np.ascontiguousarray(clips)).to(self.device_, non_blocking=True)
        x = _clips.normalise(x, mean, std).to(self.dtype_)  # (B, T, C, H, W)
        with torch.inference_mode():
            out = model(pixel_values_videos=x, skip_predictor=True).last_hidden_state
            feats = pool_patch_tokens(
                out,
                frames=x.shape[1],
                tubelet=int(cfg.tubelet_size),
                grid=int(cfg.crop_size) // int(cfg.patch_size),
            )
        result: np.ndarray = feats.float().cpu().numpy()
        return result

    def encode_episode(
        self, reader: DatasetReader, episode_index: int, spans: Sequence[SegmentSpan]
    ) -> np.ndarray:
        return self.encode_clips(self.load_clips(reader, episode_index, spans))

    # -- model -----------------------------------------------------------------------------
    def _resolve_device(self) -> None:
        if getattr(self, "device_", None) is None:
            self.device_ = _clips.resolve_device(self.device)
            self.precision_ = _clips.resolve_precision(self.precision, self.device_)
            self.dtype_ = _clips.torch_dtype(self.precision_)

    def _ensure_model(self) -> Any:
        self._resolve_device()
        if self._model is None:
            transformers = _require_transformers()
            self._ensure_config()
            if self._checkpoint is not None and not self._checkpoint.is_dir():
                # A worker on another machine: find the checkpoint in its own cache / path.
                self._checkpoint = _clips.resolve_checkpoint(
                    self.model_path,
                    self.model_id,
                    allow_download=self.allow_download,
                    what="V-JEPA 2",
                )
            try:
                with _clips.quiet_transformers(transformers):
                    self._model = transformers.VJEPA2Model.from_pretrained(
                        self._checkpoint, local_files_only=True, dtype=self.dtype_
                    )
            except Exception as exc:
                raise EncoderError(
                    f"could not load V-JEPA 2 weights from {self._checkpoint}: {exc}"
                ) from exc
            logger.info(
                "loaded V-JEPA 2 from %s (%s, %s)", self._checkpoint, self.device_, self.precision_
            )
        if getattr(self, "_placed", None) != (self.device_, self.precision_):
            self._model = self._model.to(device=self.device_, dtype=self.dtype_).eval()
            self._placed = (self.device_, self.precision_)
        return self._model

    def __getstate__(self) -> dict[str, Any]:
        # Ship a checkpoint-backed encoder to workers without its weights: they reload them
        # from the same path. An in-memory model travels as it is.
        state = self.__dict__.copy()
        if self._checkpoint is not None:
            state["_model"] = None
        state["_placed"] = None
        state["device_"] = None  # each worker resolves "auto" on its own hardware
        return state


def _require_transformers() -> Any:
    _clips.require_torch("the V-JEPA 2 encoder")
    transformers = require("transformers", extra="video", purpose="the V-JEPA 2 encoder")
    if not hasattr(transformers, "VJEPA2Model"):
        raise EncoderError(
            f"transformers {transformers.__version__} has no VJEPA2Model;"
            " pip install -U 'transformers>=4.53'"
        )
    return transformers


register_encoder("vjepa2", VJEPA2Encoder)

"""The segment-encoder contract and the name registry behind ``--encoder NAME``.

An encoder turns each segment of an episode (a frame range ``[start, end)``) into one
fixed-length float vector. Every encoder, weight-free or a video model, meets the same
contract so the rest of the pipeline never asks which one it got.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from sieve.errors import ConfigError

if TYPE_CHECKING:
    from sieve.io.protocol import DatasetReader

__all__ = [
    "SegmentEncoder",
    "SegmentSpan",
    "available_encoders",
    "make_encoder",
    "register_encoder",
]

# (start_frame, end_frame_exclusive) of one segment, episode-relative.
SegmentSpan = tuple[int, int]


@runtime_checkable
class SegmentEncoder(Protocol):
    """What every segment encoder provides.

    ``fit`` sees the whole dataset once (e.g. to compute standardisation statistics;
    a pretrained model may do nothing) and returns ``self``. ``encode_episode`` returns
    an array of shape ``(len(spans), dim)``, float32, finite. ``settings`` is a JSON-able
    dict that identifies the encoder's output (used as part of the embedding cache key).
    """

    name: str
    dim: int

    @property
    def settings(self) -> dict[str, Any]: ...

    def fit(
        self, reader: DatasetReader, spans: dict[int, Sequence[SegmentSpan]]
    ) -> SegmentEncoder: ...

    def encode_episode(
        self, reader: DatasetReader, episode_index: int, spans: Sequence[SegmentSpan]
    ) -> np.ndarray: ...


EncoderFactory = Callable[..., SegmentEncoder]
_REGISTRY: dict[str, EncoderFactory] = {}


def register_encoder(name: str, factory: EncoderFactory) -> None:
    """Make ``factory(**options)`` available as ``--encoder name``."""
    _REGISTRY[name] = factory


def available_encoders() -> list[str]:
    _load_builtin()
    return sorted(_REGISTRY)


def make_encoder(name: str, **options: Any) -> SegmentEncoder:
    """Build the encoder registered as ``name`` with keyword ``options``."""
    _load_builtin()
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise ConfigError(
            f"unknown encoder {name!r}; available: {', '.join(sorted(_REGISTRY))}"
        ) from None
    return factory(**options)


def _load_builtin() -> None:
    # Built-in encoders register themselves on import; heavy ones import their
    # dependencies lazily inside the factory, so importing the module is cheap.
    import importlib

    for module in ("sieve.encoders.proprio", "sieve.encoders.vjepa2", "sieve.encoders.image"):
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise

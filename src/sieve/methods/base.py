"""The selection-method contract and the registry behind ``sieve select --method NAME``.

A method receives a :class:`SelectionInput` (what the data offers: a dataset reader, the
segment table, segment features, any subset of them) and an episode budget, and returns
a :class:`MethodResult`. Writing the shared output files (``selection.json``,
``episodes.parquet``, ``segments.parquet``) is done once, by :mod:`sieve.io.selection_files`, for
every method alike.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from sieve.errors import ConfigError

if TYPE_CHECKING:
    import pyarrow as pa

    from sieve.io.protocol import DatasetReader

__all__ = [
    "MethodResult",
    "SelectionInput",
    "SelectionMethod",
    "available_methods",
    "make_method",
    "register_method",
]


@dataclass
class SelectionInput:
    """Everything a method may draw on. Fields a method needs but finds ``None`` → ConfigError."""

    episode_indices: np.ndarray
    """Sorted int64 episode indices of the pool (one per episode)."""
    reader: DatasetReader | None = None
    """The dataset, when selecting from a dataset path (per-frame state/action/video)."""
    segments: pa.Table | None = None
    """One row per segment: episode_index, segment_index, start_frame, end_frame, gripper_state."""
    features: Any = None
    """Segment features (``sieve.features.SegmentFeatures``) when an encoder ran or were given."""


@dataclass
class MethodResult:
    """A method's answer. ``episodes`` has one row per pool episode, sorted by episode_index,
    with at least ``episode_index`` (int64) and ``selected`` (bool); methods that score
    episodes add a ``score`` column (higher = kept first)."""

    selected: np.ndarray
    episodes: pa.Table
    info: dict[str, Any] = field(default_factory=dict)
    """JSON-able extras merged into selection.json (e.g. k, k_curve, pattern distributions)."""
    segments: pa.Table | None = None
    """Per-segment output (e.g. primitive ids), written as segments.parquet when present."""
    extra_tables: dict[str, pa.Table] = field(default_factory=dict)
    """Further tables written as ``<name>.parquet`` (e.g. SCIZOR's frame masks)."""


class SelectionMethod(Protocol):
    name: str

    def select(self, data: SelectionInput, budget: int, *, seed: int) -> MethodResult: ...


MethodFactory = Callable[..., SelectionMethod]
_REGISTRY: dict[str, MethodFactory] = {}


def register_method(name: str, factory: MethodFactory) -> None:
    _REGISTRY[name] = factory


def available_methods() -> list[str]:
    _load_builtin()
    return sorted(_REGISTRY)


def make_method(name: str, **options: Any) -> SelectionMethod:
    _load_builtin()
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise ConfigError(
            f"unknown method {name!r}; available: {', '.join(sorted(_REGISTRY))}"
        ) from None
    return factory(**options)


#: The built-in baselines (the SIEVE variants are :data:`sieve.pipeline.variants.VARIANTS`).
BASELINE_NAMES = ("random", "deminf", "scizor")


def _load_builtin() -> None:
    import importlib

    for module in (
        "sieve.methods.sieve_method",
        "sieve.methods.random_method",
        "sieve.methods.deminf",
        "sieve.methods.scizor",
    ):
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as exc:
            if exc.name != module:
                raise

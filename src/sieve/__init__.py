"""SIEVE: structure-aware selection of robot-demonstration episodes.

The public API is what ``__all__`` lists. Everything but the errors and the version is
imported on first use, so ``import sieve`` stays fast and needs only the core packages::

    import sieve

    run = sieve.select_from_dataset("path/to/lerobot_dataset", 0.5)
    run.write("runs/sel")
    sieve.export_subset("path/to/lerobot_dataset", run.selected, "path/to/subset")
"""

from __future__ import annotations

import importlib
from typing import Any

from sieve._version import __version__
from sieve.errors import (
    ConfigError,
    DatasetError,
    DatasetFormatError,
    EncoderError,
    EpisodeDataError,
    FeaturesError,
    MissingDependencyError,
    SieveError,
    VideoError,
)

# public name -> module that defines it
_LAZY = {
    "open_dataset": "sieve.readers",
    "LeRobotReader": "sieve.lerobot",
    "LeRobotV3Writer": "sieve.lerobot",
    "export_subset": "sieve.lerobot",
    "SegmentationConfig": "sieve.segmentation",
    "segment_dataset": "sieve.segmentation",
    "SegmentFeatures": "sieve.features",
    "StreamedFeatures": "sieve.feature_stream",
    "make_encoder": "sieve.encoders",
    "available_encoders": "sieve.encoders",
    "PrimitiveConfig": "sieve.primitives",
    "SelectConfig": "sieve.selection",
    "SelectionRun": "sieve.selection",
    "select_from_arrays": "sieve.selection",
    "select_from_dataset": "sieve.selection",
    "select_from_features": "sieve.selection",
    "make_method": "sieve.methods",
    "available_methods": "sieve.methods",
    "write_report": "sieve.report",
    "default_dataset_path": "sieve.datasets",
}

__all__ = [
    "ConfigError",
    "DatasetError",
    "DatasetFormatError",
    "EncoderError",
    "EpisodeDataError",
    "FeaturesError",
    "MissingDependencyError",
    "SieveError",
    "VideoError",
    "__version__",
    *sorted(_LAZY),
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'sieve' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))

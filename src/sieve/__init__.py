"""SIEVE: structure-aware selection of robot-demonstration episodes.

The public API is what ``__all__`` lists. Everything but the errors and the version is
imported on first use, so ``import sieve`` stays fast and needs only the core packages::

    import sieve

    sel = sieve.select("path/to/lerobot_dataset", 0.5, method="sieve-plus")
    sel.write("runs/sel")
    sieve.export_subset("path/to/lerobot_dataset", sel.selected, "path/to/subset")
"""

from __future__ import annotations

import importlib
from typing import Any

from sieve import _old_paths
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

_old_paths.install()  # 0.2's module paths, until 0.4

# public name -> module that defines it
_LAZY = {
    "open_dataset": "sieve.io.dispatch",
    "DatasetReader": "sieve.io.protocol",
    "LeRobotReader": "sieve.io.lerobot",
    "LeRobotV3Writer": "sieve.io.lerobot",
    "export_subset": "sieve.io.lerobot",
    "SegmentConfig": "sieve.stages.configs",
    "EncodeConfig": "sieve.stages.configs",
    "PrimitiveConfig": "sieve.stages.configs",
    "ScopeConfig": "sieve.stages.configs",
    "QualityConfig": "sieve.stages.configs",
    "AllocationConfig": "sieve.stages.configs",
    "WithinConfig": "sieve.stages.configs",
    "SegmentationConfig": "sieve.stages.segmentation",
    "segment_dataset": "sieve.stages.segmentation",
    "SegmentFeatures": "sieve.features.table",
    "StreamedFeatures": "sieve.features.stream",
    "make_encoder": "sieve.encoders",
    "available_encoders": "sieve.encoders",
    "SelectConfig": "sieve.pipeline.config",
    "select": "sieve.methods.select",
    "make_method": "sieve.methods",
    "available_methods": "sieve.methods",
    "write_report": "sieve.report",
    "default_dataset_path": "sieve.io.embedded",
}

# Resolved as before but not part of the API: ``sieve.select`` is the one entry (these are
# what it calls; sieve.pipeline.run keeps them for the library's own use).
_INTERNAL = {
    "SelectionRun": "sieve.pipeline.run",
    "select_from_arrays": "sieve.pipeline.run",
    "select_from_dataset": "sieve.pipeline.run",
    "select_from_features": "sieve.pipeline.run",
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
    module = _LAZY.get(name) or _INTERNAL.get(name)
    if module is None:
        raise AttributeError(f"module 'sieve' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))

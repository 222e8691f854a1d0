"""SIEVE: structure-aware selection of robot-demonstration episodes.

The public API is what ``__all__`` lists; submodules import lazily so that
``import sieve`` stays fast and needs only the core dependencies.
"""

from __future__ import annotations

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
]

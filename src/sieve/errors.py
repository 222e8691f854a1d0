"""Exceptions raised by SIEVE.

Every error SIEVE raises on purpose derives from :class:`SieveError`, so callers can
catch one type. Messages name the file, episode or field at fault and say what to do.

::

    SieveError
    ├── ConfigError            an option or budget out of range, conflicting flags
    ├── DatasetError           a LeRobot dataset that cannot be read as asked
    │   ├── DatasetFormatError     missing/corrupt metadata, unknown version, bad layout
    │   ├── EpisodeDataError       a column or index that does not exist, NaN/inf, empty episode
    │   └── VideoError             an mp4 that is missing, corrupt, or disagrees with the parquet
    ├── FeaturesError          a segment-feature table with NaN/inf, ragged rows, bad indices
    ├── EncoderError           an encoder that cannot be built or run (checkpoint not cached, ...)
    └── MissingDependencyError an optional extra is not installed (names the pip command)
"""

from __future__ import annotations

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
]


class SieveError(Exception):
    """Base class of every error SIEVE raises on purpose."""


class ConfigError(SieveError, ValueError):
    """An option, budget or flag combination that is out of range."""


class DatasetError(SieveError):
    """A LeRobot dataset that cannot be read as asked."""


class DatasetFormatError(DatasetError):
    """Missing or corrupt metadata, an unknown format version, or an unexpected layout."""


class EpisodeDataError(DatasetError):
    """Bad per-episode data: missing column, index out of range, NaN/inf, empty episode."""


class VideoError(DatasetError):
    """A video file that is missing, corrupt, or disagrees with the episode's frame count."""


class FeaturesError(SieveError, ValueError):
    """A segment-feature table that cannot be used (NaN/inf, ragged, bad indices)."""


class EncoderError(SieveError):
    """A segment encoder that cannot be built or run."""


class MissingDependencyError(SieveError, ImportError):
    """An optional dependency is not installed; the message names the extra to install."""

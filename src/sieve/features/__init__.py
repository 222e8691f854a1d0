"""Segment features: the table format (``table``) and reading it block by block (``stream``).

``from sieve.features import SegmentFeatures`` works as before 0.3.
"""

from sieve.features.table import (
    FEATURES_METADATA_KEY,
    SegmentFeatures,
)

__all__ = ["FEATURES_METADATA_KEY", "SegmentFeatures"]

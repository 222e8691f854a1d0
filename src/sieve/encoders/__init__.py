"""Segment encoders: one fixed-length vector per segment."""

from sieve.encoders.base import (
    SegmentEncoder,
    SegmentSpan,
    available_encoders,
    make_encoder,
    register_encoder,
)

__all__ = [
    "SegmentEncoder",
    "SegmentSpan",
    "available_encoders",
    "make_encoder",
    "register_encoder",
]

"""Reading and writing LeRobot datasets (v2.0, v2.1, v3.0) with pyarrow and PyAV.

- :func:`open_lerobot` / :class:`LeRobotReader`: read any of the three versions, episode by
  episode, and decode video frames at episode-relative indices (:func:`sieve.open_dataset`
  opens RLDS datasets too).
- :class:`LeRobotV3Writer`: write a v3.0 dataset (atomically);
  :class:`~sieve.io.lerobot.writer_v2.LeRobotV2Writer` writes v2.1.
- :func:`export_subset`: a new dataset (the source's version, or v2.1 / v3.0) holding only
  selected episodes, copying video instead of re-encoding where possible.
"""

from __future__ import annotations

from sieve.io.lerobot.export import ExportResult, export_subset, load_selection
from sieve.io.lerobot.reader import (
    EpisodeInfo,
    FeatureInfo,
    LeRobotReader,
    VideoRef,
    open_lerobot,
)
from sieve.io.lerobot.writer import LeRobotV3Writer

__all__ = [
    "EpisodeInfo",
    "ExportResult",
    "FeatureInfo",
    "LeRobotReader",
    "LeRobotV3Writer",
    "VideoRef",
    "export_subset",
    "load_selection",
    "open_lerobot",
]

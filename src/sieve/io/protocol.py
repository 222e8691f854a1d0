"""What a stage may ask of a dataset reader: the :class:`EpisodeReader` protocol.

The method stages (segmentation, gripper detection, quality) need only these few members;
they depend on this protocol, never on a concrete reader module (LeRobot, RLDS), so that
a stage imports no I/O code and the readers can import the stages they use without an
import circle. :class:`sieve.io.lerobot.reader.LeRobotReader` and
:class:`sieve.io.rlds.reader.RLDSReader` implement it.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

__all__ = ["EpisodeReader"]


class EpisodeReader(Protocol):
    """A dataset seen as episodes of numeric columns."""

    @property
    def root(self) -> Path: ...

    @property
    def numeric_columns(self) -> Sequence[str]: ...

    @property
    def features(self) -> Mapping[str, Any]: ...

    @property
    def num_episodes(self) -> int: ...

    @property
    def episode_indices(self) -> np.ndarray: ...

    def episode_length(self, ep: int) -> int: ...

    def read_episode(
        self, ep: int, columns: Sequence[str] | None = None
    ) -> dict[str, np.ndarray]: ...

    def iter_episodes(
        self, columns: Sequence[str] | None = None, episodes: Iterable[int] | None = None
    ) -> Iterator[tuple[int, dict[str, np.ndarray]]]: ...

"""What a stage may ask of a dataset reader: the :class:`EpisodeReader` protocol.

The method stages (segmentation, gripper detection, quality) need only these few members;
they depend on this protocol, never on a concrete reader module (LeRobot, RLDS), so that
a stage imports no I/O code and the readers can import the stages they use without an
import circle. :class:`sieve.io.lerobot.reader.LeRobotReader` and
:class:`sieve.io.rlds.reader.RLDSReader` implement it.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

__all__ = [
    "BLOCK_FRAMES",
    "EpisodeBlock",
    "EpisodeReader",
    "blocks_from_episodes",
    "concatenate_episodes",
    "iter_blocks",
]

#: Frames per block of :func:`iter_blocks` (about 16 MB of float64 per 8-dim column). The
#: read threads hold a few blocks each and a stage's arithmetic makes several temporaries
#: of a block's size, so this sets most of a pass's working memory: at 1M episodes, 1M-frame
#: blocks took the segmentation to a 1.85 GB peak and 250K-frame ones to 1.52 GB, with the
#: encoder faster rather than slower (docs/scale.md, "Where the memory goes").
BLOCK_FRAMES = 250_000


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
    def num_frames(self) -> int: ...

    @property
    def episode_indices(self) -> np.ndarray: ...

    def episode_length(self, ep: int) -> int: ...

    def read_episode(
        self, ep: int, columns: Sequence[str] | None = None
    ) -> dict[str, np.ndarray]: ...

    def iter_episodes(
        self, columns: Sequence[str] | None = None, episodes: Iterable[int] | None = None
    ) -> Iterator[tuple[int, dict[str, np.ndarray]]]: ...


@dataclass(frozen=True)
class EpisodeBlock:
    """Consecutive episodes' columns, concatenated: episode ``episodes[i]`` is rows
    ``offsets[i]:offsets[i + 1]`` of every array in ``columns``."""

    episodes: np.ndarray  # (B,) int64
    offsets: np.ndarray  # (B + 1,) int64, offsets[0] == 0
    columns: dict[str, np.ndarray]  # name -> (rows, ...) array

    @property
    def lengths(self) -> np.ndarray:
        return np.diff(self.offsets)

    def episode(self, i: int) -> dict[str, np.ndarray]:
        """The columns of the block's ``i``-th episode (views)."""
        lo, hi = int(self.offsets[i]), int(self.offsets[i + 1])
        return {name: values[lo:hi] for name, values in self.columns.items()}


def iter_blocks(
    reader: EpisodeReader,
    columns: Sequence[str],
    *,
    episodes: Iterable[int] | None = None,
    max_frames: int = BLOCK_FRAMES,
) -> Iterator[EpisodeBlock]:
    """The episodes of ``reader`` (all, sorted, unless ``episodes`` says), in blocks of about
    ``max_frames`` rows, for stages that work on many episodes at once.

    A reader with its own ``iter_blocks`` (the LeRobot reader: each data file's row groups
    decoded once for the whole block) provides them; any other reader's episodes are read one
    by one and concatenated. The same arrays either way, and every error an episode's own
    read raises.
    """
    own = getattr(reader, "iter_blocks", None)
    if own is not None:
        yield from own(columns, episodes=episodes, max_frames=max_frames)
    else:
        yield from blocks_from_episodes(reader, columns, episodes=episodes, max_frames=max_frames)


def blocks_from_episodes(
    reader: EpisodeReader,
    columns: Sequence[str],
    *,
    episodes: Iterable[int] | None = None,
    max_frames: int = BLOCK_FRAMES,
) -> Iterator[EpisodeBlock]:
    """Blocks made by reading the episodes one by one and concatenating them."""
    pending: list[tuple[int, dict[str, np.ndarray]]] = []
    frames = 0
    for ep, data in reader.iter_episodes(columns=list(columns), episodes=episodes):
        pending.append((int(ep), data))
        frames += len(next(iter(data.values()))) if data else 0
        if frames >= max_frames:
            yield concatenate_episodes(pending, columns)
            pending, frames = [], 0
    if pending:
        yield concatenate_episodes(pending, columns)


def concatenate_episodes(
    episodes: Sequence[tuple[int, Mapping[str, np.ndarray]]], columns: Sequence[str]
) -> EpisodeBlock:
    """One block from per-episode column dicts (in the given order)."""
    lengths = [len(next(iter(data.values()))) if data else 0 for _, data in episodes]
    offsets = np.zeros(len(episodes) + 1, dtype=np.int64)
    np.cumsum(lengths, out=offsets[1:])
    return EpisodeBlock(
        episodes=np.array([ep for ep, _ in episodes], dtype=np.int64),
        offsets=offsets,
        columns={c: np.concatenate([data[c] for _, data in episodes]) for c in columns},
    )

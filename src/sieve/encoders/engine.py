"""What the embedding engines share: the clip-encoder protocol, the sink, output checks.

:mod:`sieve.encoders.embed` (the local engine and :func:`~sieve.encoders.embed.run_embedding`)
and :mod:`sieve.encoders.ray_engine` both build on this module, which imports neither of
them. The names stay importable from :mod:`sieve.encoders.embed` as well.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from sieve.encoders.base import SegmentEncoder, SegmentSpan
from sieve.errors import DatasetError, EncoderError, VideoError

if TYPE_CHECKING:
    from sieve.encoders.store import EmbeddingStore
    from sieve.io.protocol import DatasetReader

__all__ = [
    "ClipEncoder",
    "ProgressFactory",
    "Sink",
    "bad_episode_error",
    "check_block",
    "check_output",
]

# A tqdm-like factory: ``progress(desc=..., total=..., unit=...)`` returns an object with
# ``update(n)`` and ``close()``. ``tqdm.tqdm`` itself fits.
ProgressFactory = Callable[..., Any]


@runtime_checkable
class ClipEncoder(Protocol):
    """An encoder whose work splits into frame decoding and batched model inference."""

    name: str
    dim: int
    batch_size: int

    def load_clips(
        self, reader: DatasetReader, episode_index: int, spans: Sequence[SegmentSpan]
    ) -> np.ndarray:
        """Decode and preprocess the frames of each span: uint8 ``(n_spans, ...)``."""
        ...

    def encode_clips(self, clips: np.ndarray) -> np.ndarray:
        """Encode a batch of clips from ``load_clips`` (any episodes): ``(n, dim)`` float32."""
        ...


class Sink:
    """Collects finished episodes; flushes them to the store every ``shard_episodes``.

    Skipped (unreadable) episodes are only remembered for this run's report. Without a
    store, or with ``keep``, the finished episodes are also held in memory (``memory``
    and ``blocks``), so the run's features need not be read back from the store.
    """

    def __init__(
        self, store: EmbeddingStore | None, shard_episodes: int, *, keep: bool = False
    ) -> None:
        self.store = store
        self.shard_episodes = shard_episodes
        self.keep = keep or store is None
        self.pending: dict[int, np.ndarray] = {}
        self.memory: dict[int, np.ndarray] = {}
        # held in memory: whole blocks of episodes as the encoder made them (add_block)
        self.blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        # with a store: parts of blocks waiting for the next shard (add_block)
        self.pending_blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.skipped: dict[int, str] = {}
        self.episodes_added = 0
        self.segments_added = 0

    def add(self, episode: int, values: np.ndarray) -> None:
        self.pending[episode] = values
        self.episodes_added += 1
        self.segments_added += len(values)
        if len(self.pending) >= self.shard_episodes:
            self.flush()

    def add_block(self, episodes: np.ndarray, counts: np.ndarray, values: np.ndarray) -> None:
        """Several finished episodes at once: ``values`` holds their rows one after the
        other (``counts[i]`` rows for ``episodes[i]``). With a store they are cut into
        shards of ``shard_episodes`` episodes, as :meth:`add` cuts them."""
        self.episodes_added += len(episodes)
        self.segments_added += len(values)
        if self.keep:
            if self.store is None:
                self.flush()  # the episodes added one by one before, to keep the order
            self.blocks.append((episodes, counts, values))
        if self.store is None:
            return
        bounds = np.concatenate(([0], np.cumsum(counts)))
        lo = 0
        while lo < len(episodes):
            room = self.shard_episodes - len(self.pending) - self._pending_block_episodes()
            hi = min(len(episodes), lo + max(room, 1))
            part = (episodes[lo:hi], counts[lo:hi], values[bounds[lo] : bounds[hi]])
            self.pending_blocks.append(part)
            lo = hi
            if len(self.pending) + self._pending_block_episodes() >= self.shard_episodes:
                self.flush()

    def _pending_block_episodes(self) -> int:
        return sum(len(eps) for eps, _, _ in self.pending_blocks)

    def skip(self, episode: int, reason: str) -> None:
        self.skipped[episode] = reason

    def flush(self) -> None:
        if self.pending_blocks:
            assert self.store is not None  # only a store leaves blocks pending
            parts, self.pending_blocks = self.pending_blocks, []
            episodes = np.concatenate([eps for eps, _, _ in parts])
            counts = np.concatenate([n for _, n, _ in parts])
            values = np.concatenate([v for _, _, v in parts], axis=0)
            if (np.diff(episodes) > 0).all():
                self.store.write_block(episodes, counts, values)
            else:  # not in increasing order: the mapping path sorts them
                bounds = np.concatenate(([0], np.cumsum(counts))).tolist()
                for ep, lo, hi in zip(episodes.tolist(), bounds[:-1], bounds[1:], strict=True):
                    self.pending[ep] = values[lo:hi]
        if not self.pending:
            return
        if self.store is not None:
            self.store.write_shard(self.pending)
        if self.keep:
            self.memory.update(self.pending)
        self.pending = {}


def check_output(
    values: Any, episode: int, n_spans: int, encoder: SegmentEncoder | ClipEncoder
) -> np.ndarray:
    """The encoder contract: ``(n_spans, dim)`` float32, finite."""
    arr = np.asarray(values, dtype=np.float32)
    if arr.shape != (n_spans, encoder.dim):
        raise EncoderError(
            f"encoder {encoder.name!r} returned shape {arr.shape} for episode {episode};"
            f" expected ({n_spans}, {encoder.dim})"
        )
    if not np.isfinite(arr).all():
        raise EncoderError(
            f"encoder {encoder.name!r} produced NaN/inf features for episode {episode}"
        )
    return arr


def check_block(
    episodes: np.ndarray,
    counts: np.ndarray,
    values: Any,
    expected: np.ndarray,
    encoder: SegmentEncoder | ClipEncoder,
) -> np.ndarray:
    """:func:`check_output` of a block of episodes (``counts[i]`` rows of ``values`` for
    ``episodes[i]``, which should have ``expected[i]`` segments) at once; the error of the
    first episode that breaks the contract, as :func:`check_output` words it."""
    arr = np.asarray(values, dtype=np.float32)
    if (
        np.array_equal(counts, expected)
        and arr.shape == (int(np.sum(expected)), encoder.dim)
        and np.isfinite(arr).all()
    ):
        return arr
    lo = 0
    for ep, n, want in zip(episodes.tolist(), counts.tolist(), expected.tolist(), strict=True):
        check_output(arr[lo : lo + n] if arr.ndim == 2 else arr, ep, want, encoder)
        lo += n
    raise EncoderError(  # every episode passed but the rows do not add up
        f"encoder {encoder.name!r} returned {arr.shape} for episodes"
        f" {episodes[0]}..{episodes[-1]}; expected ({int(np.sum(expected))}, {encoder.dim})"
    )


def bad_episode_error(exc: BaseException, episode: int) -> DatasetError | None:
    """Map a data-reading failure to a :class:`DatasetError` naming the episode.

    Returns ``None`` for exceptions that are not about unreadable data (bugs, interrupts),
    which must propagate unchanged.
    """
    if isinstance(exc, DatasetError):
        if f"episode {episode}" in str(exc):
            return exc
        wrapped = type(exc)(f"episode {episode}: {exc}")
        wrapped.__cause__ = exc
        return wrapped
    try:
        import av

        av_errors: tuple[type[BaseException], ...] = (av.FFmpegError,)
    except (ImportError, AttributeError):  # pragma: no cover - av is a core dependency
        av_errors = ()
    if isinstance(exc, (*av_errors, EOFError)):
        wrapped = VideoError(
            f"episode {episode}: video could not be decoded ({type(exc).__name__}: {exc});"
            " the mp4 may be corrupt or truncated. Re-encode or remove the episode, or pass"
            " --skip-bad to record it and go on"
        )
        wrapped.__cause__ = exc
        return wrapped
    return None

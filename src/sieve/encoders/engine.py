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

__all__ = ["ClipEncoder", "ProgressFactory", "Sink", "bad_episode_error", "check_output"]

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

    Skipped (unreadable) episodes are only remembered for this run's report.
    """

    def __init__(self, store: EmbeddingStore | None, shard_episodes: int) -> None:
        self.store = store
        self.shard_episodes = shard_episodes
        self.pending: dict[int, np.ndarray] = {}
        self.memory: dict[int, np.ndarray] = {}
        self.skipped: dict[int, str] = {}
        self.episodes_added = 0
        self.segments_added = 0

    def add(self, episode: int, values: np.ndarray) -> None:
        self.pending[episode] = values
        self.episodes_added += 1
        self.segments_added += len(values)
        if len(self.pending) >= self.shard_episodes:
            self.flush()

    def skip(self, episode: int, reason: str) -> None:
        self.skipped[episode] = reason

    def flush(self) -> None:
        if not self.pending:
            return
        if self.store is not None:
            self.store.write_shard(self.pending)
        else:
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

"""Run a segment encoder over a dataset: one feature vector per segment.

:func:`embed_segments` is what the selection pipeline calls; :func:`run_embedding` does the
same and also reports what was reused, computed and skipped (the CLI prints it).

Two kinds of encoder are driven differently:

* a plain :class:`~sieve.encoders.base.SegmentEncoder` (e.g. ``proprio``) is called episode
  by episode through ``encode_episode``;
* a :class:`ClipEncoder` (``vjepa2``, ``image``) splits the work into decoding
  (``load_clips``: frames of every segment as a uint8 array, CPU-bound) and encoding
  (``encode_clips``: the model, batched across episodes). The local engine decodes the next
  group of episodes in a background thread while the current one is encoded; the Ray
  engine (:mod:`sieve.encoders.ray_engine`) runs the two stages on separate workers.

With a :class:`~sieve.encoders.store.EmbeddingStore`, finished episodes are written to
parquet shards as they complete, so an interrupted run resumes where it stopped and a rerun
reuses everything.
"""

from __future__ import annotations

import itertools
import logging
import os
import threading
import time
from collections import deque
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import pyarrow as pa

from sieve.encoders.base import SegmentEncoder, SegmentSpan
from sieve.encoders.engine import (
    ClipEncoder,
    ProgressFactory,
    Sink,
    bad_episode_error,
    check_block,
    check_output,
)
from sieve.encoders.spans import span_arrays, spans_by_episode
from sieve.encoders.store import EmbeddingStore
from sieve.errors import ConfigError, DatasetError, EncoderError, EpisodeDataError
from sieve.pipeline.memory import release_free_memory

if TYPE_CHECKING:
    from sieve.features.stream import StreamedFeatures
    from sieve.features.table import SegmentFeatures
    from sieve.io.protocol import DatasetReader

__all__ = [
    "ClipEncoder",
    "EmbedResult",
    "ProgressFactory",
    "bad_episode_error",
    "check_output",
    "embed_segments",
    "run_embedding",
    "spans_by_episode",
]

logger = logging.getLogger(__name__)


@dataclass
class EmbedResult:
    """What :func:`run_embedding` did."""

    features: SegmentFeatures | StreamedFeatures
    store: EmbeddingStore | None = None
    skipped: dict[int, str] = field(default_factory=dict)  # episode -> reason
    reused_episodes: int = 0  # found complete in the store
    computed_episodes: int = 0  # embedded in this run
    computed_segments: int = 0
    seconds: float = 0.0  # wall time of the encoding loop (fit excluded)

    @property
    def clips_per_second(self) -> float:
        return self.computed_segments / self.seconds if self.seconds > 0 else 0.0


def embed_segments(
    reader: DatasetReader,
    segments: pa.Table,
    encoder: SegmentEncoder,
    *,
    progress: ProgressFactory | None = None,
    store: EmbeddingStore | str | os.PathLike[str] | None = None,
    skip_bad: bool = False,
) -> SegmentFeatures:
    """Encode every segment of ``segments`` with ``encoder``: fit it, then encode.

    Returns :class:`~sieve.features.table.SegmentFeatures` in (episode, segment) order.
    ``store``: an :class:`~sieve.encoders.store.EmbeddingStore`, or a run directory in which
    to open (or reuse) the store for this dataset/encoder/segmentation. With ``skip_bad``,
    episodes whose data cannot be read are left out (and logged) instead of stopping the
    run; use :func:`run_embedding` to get the list.
    """
    features = run_embedding(
        reader, segments, encoder, progress=progress, store=store, skip_bad=skip_bad
    ).features
    return cast("SegmentFeatures", features)  # stream=False: always in memory


def run_embedding(
    reader: DatasetReader,
    segments: pa.Table,
    encoder: SegmentEncoder,
    *,
    progress: ProgressFactory | None = None,
    store: EmbeddingStore | str | os.PathLike[str] | None = None,
    skip_bad: bool = False,
    engine: Any = None,
    shard_episodes: int = 64,
    force: bool = False,
    decode_workers: int = 1,
    stream: bool = False,
    keep_bytes: int = 0,
) -> EmbedResult:
    """Like :func:`embed_segments`, returning an :class:`EmbedResult`.

    ``engine``: ``None`` or ``"local"`` for the in-process loop, ``"ray"`` for a default
    :class:`~sieve.encoders.ray_engine.RayEngine`, or an object with a
    ``run(reader, spans, todo, encoder, sink, progress=..., skip_bad=...)`` method such as
    :class:`sieve.encoders.ray_engine.RayEngine`. ``shard_episodes``: how many finished
    episodes make one store shard (the unit of work an interruption can lose). ``force``:
    with ``store`` given as a run directory, discard what it holds and recompute.
    ``decode_workers``: threads decoding video for a clip encoder in the local engine (each
    with its own open files); more than one pays off when a GPU waits for frames.

    ``stream``: with a store, the features are streamed from its shards (else loaded).
    ``keep_bytes``: see :func:`_keeps`.
    """
    engine = _resolve_engine(engine, shard_episodes=shard_episodes, decode_workers=decode_workers)
    spans = spans_by_episode(segments)
    _check_known_episodes(reader, spans)

    encoder.fit(reader, spans)  # type: ignore[arg-type]  # list spans are Sequences
    release_free_memory()  # the fit's blocks, before encoding allocates its own
    # Opened after fit: the key includes settings that fit resolves (camera, precision).
    store = _open_store(store, reader, encoder, spans, force=force)
    done: set[int] = store.done_episodes() if store is not None else set()
    todo = [ep for ep in spans if ep not in done]
    reused = len(spans) - len(todo)
    if reused:
        logger.info("reusing %d of %d episodes from the embedding store", reused, len(spans))

    keep = _keeps(store, reused, _segments_of(spans, todo) * max(1, encoder.dim) * 4, keep_bytes)
    sink = Sink(store, shard_episodes, keep=keep)
    t0 = time.perf_counter()
    try:
        if todo:
            _run_engine(
                engine,
                reader,
                spans,
                todo,
                encoder,
                sink,
                progress=progress,
                skip_bad=skip_bad,
                decode_workers=decode_workers,
            )
    finally:
        # Whatever finished is kept, also when the run is interrupted.
        sink.flush()
    seconds = time.perf_counter() - t0
    release_free_memory()  # the encoder's freed blocks, before the features are assembled

    skipped = dict(sink.skipped)
    features = _collect_features(None if keep else store, spans, sink, skipped, stream=stream)
    return EmbedResult(
        features=features,
        store=store,
        skipped=skipped,
        reused_episodes=reused,
        computed_episodes=sink.episodes_added,
        computed_segments=sink.segments_added,
        seconds=seconds,
    )


def _keeps(store: EmbeddingStore | None, reused: int, nbytes: int, keep_bytes: int) -> bool:
    """Whether a run with a store holds its features (``nbytes`` of float32) in memory as
    well as writing them: when it computes every episode (``reused`` 0) and they take at
    most ``keep_bytes``. They then come back from memory, the shards written once and
    never read back: the same floats as streaming them, and (a store filled in episode
    order) the same blocks, so the same PCA (:mod:`sieve.features.stream`). A run that
    reuses episodes reads them all from the store, as without ``keep_bytes``."""
    return store is not None and not reused and nbytes <= keep_bytes


def _resolve_engine(engine: Any, *, shard_episodes: int, decode_workers: int) -> Any:
    """The engine to run (``"ray"`` becomes a default RayEngine), once the settings are
    checked."""
    if shard_episodes < 1:
        raise ConfigError(f"shard_episodes must be >= 1, got {shard_episodes!r}")
    if engine == "ray":
        from sieve.encoders.ray_engine import RayEngine

        engine = RayEngine()
    elif isinstance(engine, str) and engine != "local":
        raise ConfigError(f"engine must be 'local', 'ray' or an engine object, got {engine!r}")
    if decode_workers < 1:
        raise ConfigError(f"decode_workers must be >= 1, got {decode_workers!r}")
    return engine


def _check_known_episodes(reader: DatasetReader, spans: dict[int, list[SegmentSpan]]) -> None:
    """Refuse segments of episodes that the dataset does not have."""
    known = set(np.asarray(reader.episode_indices).tolist())
    unknown = sorted(set(spans) - known)
    if unknown:
        raise EpisodeDataError(
            f"segments table names episode(s) {unknown[:10]} that the dataset at"
            f" {reader.root} does not have; re-run segmentation on this dataset"
        )


def _open_store(
    store: EmbeddingStore | str | os.PathLike[str] | None,
    reader: DatasetReader,
    encoder: SegmentEncoder,
    spans: dict[int, list[SegmentSpan]],
    *,
    force: bool,
) -> EmbeddingStore | None:
    """``store`` itself if it is an :class:`EmbeddingStore` (or None), else the store for
    this dataset, encoder and segmentation opened in the run directory ``store``."""
    if store is not None and not isinstance(store, EmbeddingStore):
        store = EmbeddingStore.open(
            store,
            dataset_fingerprint=reader.fingerprint(),
            encoder_name=encoder.name,
            encoder_settings=encoder.settings,
            spans=spans,
            force=force,
        )
    return store


def _run_engine(
    engine: Any,
    reader: DatasetReader,
    spans: dict[int, list[SegmentSpan]],
    todo: list[int],
    encoder: SegmentEncoder,
    sink: Sink,
    *,
    progress: ProgressFactory | None,
    skip_bad: bool,
    decode_workers: int,
) -> None:
    """Embed the ``todo`` episodes into ``sink`` with the local loop or ``engine``."""
    if engine is None or engine == "local":
        _run_local(
            reader,
            spans,
            todo,
            encoder,
            sink,
            progress=progress,
            skip_bad=skip_bad,
            decode_workers=decode_workers,
        )
    else:
        engine.run(reader, spans, todo, encoder, sink, progress=progress, skip_bad=skip_bad)


def _collect_features(
    store: EmbeddingStore | None,
    spans: dict[int, list[SegmentSpan]],
    sink: Sink,
    skipped: dict[int, str],
    *,
    stream: bool,
) -> SegmentFeatures | StreamedFeatures:
    """The features of every episode not skipped: streamed from or loaded out of the
    store, or assembled from the sink's memory without one. Logs the skipped episodes."""
    if store is not None and stream:
        features: SegmentFeatures | StreamedFeatures = store.stream_features(spans, skipped=skipped)
    elif store is not None:
        features = store.to_features(spans, skipped=skipped)
    else:
        features = _assemble(spans, sink.memory, skipped, blocks=sink.blocks)
    if skipped:
        logger.warning(
            "%d episode(s) skipped because their data could not be read: %s",
            len(skipped),
            ", ".join(str(e) for e in sorted(skipped)[:20]),
        )
    return features


def _run_local(
    reader: DatasetReader,
    spans: dict[int, list[SegmentSpan]],
    todo: list[int],
    encoder: SegmentEncoder,
    sink: Sink,
    *,
    progress: ProgressFactory | None,
    skip_bad: bool,
    decode_workers: int = 1,
) -> None:
    total = _segments_of(spans, todo)
    if isinstance(encoder, ClipEncoder):
        _run_local_clips(
            reader, spans, todo, encoder, sink, progress, skip_bad, total, decode_workers
        )
        return
    bar = _bar(progress, "encode", total)
    try:
        left = _encode_in_blocks(reader, spans, todo, encoder, sink, bar)
        for ep in left:
            try:
                values = encoder.encode_episode(reader, ep, spans[ep])
            except Exception as exc:
                err = bad_episode_error(exc, ep)
                if err is None:
                    raise
                if not skip_bad:
                    raise err from exc
                logger.warning("skipping: %s", err)
                sink.skip(ep, str(err))
                bar.update(len(spans[ep]))
                continue
            sink.add(ep, check_output(values, ep, len(spans[ep]), encoder))
            bar.update(len(spans[ep]))
    finally:
        bar.close()


def _encode_in_blocks(
    reader: DatasetReader,
    spans: dict[int, list[SegmentSpan]],
    todo: list[int],
    encoder: SegmentEncoder,
    sink: Sink,
    bar: Any,
) -> list[int]:
    """Encode ``todo`` with the encoder's block path (``encode_episodes``) where it has one;
    returns the episodes left for the per-episode loop: all of them without a block path,
    and from the first episode the block path could not encode on (the loop then raises
    that episode's error, or skips it with ``--skip-bad``)."""
    if getattr(encoder, "encode_blocks", None) is not None:
        return _encode_whole_blocks(reader, spans, todo, encoder, sink, bar)
    encode_episodes = getattr(encoder, "encode_episodes", None)
    if encode_episodes is None:
        return todo
    done = 0
    try:
        for ep, values in encode_episodes(reader, spans, todo):
            sink.add(ep, check_output(values, ep, len(spans[ep]), encoder))
            bar.update(len(spans[ep]))
            done += 1
    except (DatasetError, EncoderError, OSError, ValueError) as exc:
        logger.debug("block encoding stopped at episode %d (%s)", todo[done], exc)
    return todo[done:]


def _encode_whole_blocks(
    reader: DatasetReader,
    spans: dict[int, list[SegmentSpan]],
    todo: list[int],
    encoder: Any,
    sink: Sink,
    bar: Any,
) -> list[int]:
    """:func:`_encode_in_blocks` with an encoder that hands over whole blocks
    (``encode_blocks``): each block checked and kept at once."""
    arrays = span_arrays(spans)
    done = 0
    try:
        for episodes, counts, values in encoder.encode_blocks(reader, spans, todo):
            found = arrays.rows_of(episodes)
            expected = (
                found[1]
                if found is not None
                else np.fromiter((len(spans[e]) for e in episodes.tolist()), np.int64)
            )
            sink.add_block(
                episodes, counts, check_block(episodes, counts, values, expected, encoder)
            )
            bar.update(int(expected.sum()))
            done += len(episodes)
    except (DatasetError, EncoderError, OSError, ValueError) as exc:
        logger.debug("block encoding stopped at episode %d (%s)", todo[done], exc)
    return todo[done:]


def _segments_of(spans: Mapping[int, Sequence[SegmentSpan]], todo: Sequence[int]) -> int:
    """The number of segments of the ``todo`` episodes (all of ``spans``: from its arrays)."""
    if len(todo) == len(spans):  # todo is a part of spans: then all of it
        return int(span_arrays(spans).counts.sum())
    return sum(len(spans[ep]) for ep in todo)


def episode_groups(
    todo: Sequence[int], spans: dict[int, list[SegmentSpan]], batch_size: int
) -> Iterator[list[int]]:
    """Consecutive groups of episodes holding at least ``batch_size`` segments (last: fewer)."""
    group: list[int] = []
    n = 0
    for ep in todo:
        group.append(ep)
        n += len(spans[ep])
        if n >= batch_size:
            yield group
            group, n = [], 0
    if group:
        yield group


def _run_local_clips(
    reader: DatasetReader,
    spans: dict[int, list[SegmentSpan]],
    todo: list[int],
    encoder: ClipEncoder,
    sink: Sink,
    progress: ProgressFactory | None,
    skip_bad: bool,
    total: int,
    decode_workers: int,
) -> None:
    decode_bar = _bar(progress, "decode", total)
    encode_bar = _bar(progress, "encode", total)
    # Video containers are not shared between threads: each decode thread opens its own
    # reader on the same dataset (one thread reuses the caller's).
    local = threading.local()

    def thread_reader() -> DatasetReader:
        if decode_workers == 1:
            return reader
        if not hasattr(local, "reader"):  # this thread's first group
            local.reader = reader.reopen()
        return local.reader  # type: ignore[no-any-return]

    def decode(group: list[int]) -> tuple[dict[int, np.ndarray], dict[int, DatasetError]]:
        rd = thread_reader()
        clips: dict[int, np.ndarray] = {}
        bad: dict[int, DatasetError] = {}
        for ep in group:
            try:
                clips[ep] = encoder.load_clips(rd, ep, spans[ep])
            except Exception as exc:
                err = bad_episode_error(exc, ep)
                if err is None:
                    raise
                bad[ep] = err
            decode_bar.update(len(spans[ep]))
        return clips, bad

    groups = iter(episode_groups(todo, spans, encoder.batch_size))
    ahead: deque[tuple[list[int], Future[Any]]] = deque()
    pool = ThreadPoolExecutor(max_workers=decode_workers, thread_name_prefix="sieve-decode")
    try:
        # Keep every decode thread busy, plus one group ready for the encoder.
        for group in itertools.islice(groups, decode_workers + 1):
            ahead.append((group, pool.submit(decode, group)))
        while ahead:
            group, future = ahead.popleft()
            clips, bad = future.result()
            nxt = next(groups, None)
            if nxt is not None:
                ahead.append((nxt, pool.submit(decode, nxt)))
            for ep in group:
                if ep in bad:
                    if not skip_bad:
                        raise bad[ep]
                    logger.warning("skipping: %s", bad[ep])
                    sink.skip(ep, str(bad[ep]))
                    encode_bar.update(len(spans[ep]))
            for ep, values in encode_clip_batches(encoder, clips).items():
                sink.add(ep, check_output(values, ep, len(spans[ep]), encoder))
                encode_bar.update(len(spans[ep]))
    finally:
        for _, future in ahead:
            future.cancel()
        pool.shutdown(wait=True)
        decode_bar.close()
        encode_bar.close()


def encode_clip_batches(
    encoder: ClipEncoder, clips: dict[int, np.ndarray]
) -> dict[int, np.ndarray]:
    """Encode the clips of several episodes in batches of ``encoder.batch_size``."""
    if not clips:
        return {}
    episodes = list(clips)
    counts = [len(clips[ep]) for ep in episodes]
    stacked = np.concatenate([clips[ep] for ep in episodes], axis=0)
    parts = [
        np.asarray(encoder.encode_clips(stacked[i : i + encoder.batch_size]), dtype=np.float32)
        for i in range(0, len(stacked), encoder.batch_size)
    ]
    values = np.concatenate(parts, axis=0)
    out: dict[int, np.ndarray] = {}
    offset = 0
    for ep, n in zip(episodes, counts, strict=True):
        out[ep] = values[offset : offset + n]
        offset += n
    return out


def _assemble(
    spans: dict[int, list[SegmentSpan]],
    values: dict[int, np.ndarray],
    skipped: dict[int, str],
    *,
    blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None,
) -> SegmentFeatures:
    """The features of every episode of ``spans`` not skipped, in episode order, moved out
    of ``values`` (one array per episode) and ``blocks`` (several episodes' rows each, as
    :meth:`Sink.add_block` keeps them): each is let go of once copied, so the features are
    not held twice."""
    from sieve.features.table import SegmentFeatures

    arrays = span_arrays(spans)  # sorted episodes, as arrays
    kept = ~np.isin(arrays.episodes, np.fromiter(skipped, np.int64, len(skipped)))
    episodes = arrays.episodes[kept]
    if not episodes.size:
        raise EncoderError("no episode could be embedded (all were skipped as unreadable)")
    counts = arrays.counts[kept]
    ep_idx = np.repeat(episodes, counts)
    seg_idx = np.arange(int(counts.sum()), dtype=np.int64) - np.repeat(
        np.cumsum(counts) - counts, counts
    )
    blocks = blocks if blocks is not None else []
    if not values and _blocks_in_order(blocks, ep_idx):
        mat = _stack_blocks(blocks, int(counts.sum()))
        return SegmentFeatures(episode_index=ep_idx, segment_index=seg_idx, values=mat)
    while blocks:  # not in episode order: hand the blocks' rows over episode by episode
        eps, n, rows = blocks.pop(0)
        values.update(zip(eps.tolist(), _split(rows, n), strict=True))
    missing = [ep for ep in episodes.tolist() if ep not in values]
    if missing:  # pragma: no cover - internal invariant
        raise EncoderError(f"internal error: episodes {missing[:10]} were never encoded")
    dim = next(iter(values.values())).shape[1] if values else 0
    mat = np.empty((int(counts.sum()), dim), np.float32)
    row = 0
    for ep, n in zip(episodes.tolist(), counts.tolist(), strict=True):
        mat[row : row + n] = values.pop(ep)
        row += n
    return SegmentFeatures(episode_index=ep_idx, segment_index=seg_idx, values=mat)


def _blocks_in_order(
    blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray]], ep_idx: np.ndarray
) -> bool:
    """Whether the blocks' rows, one block after the other, are the rows of ``ep_idx``."""
    if not blocks or sum(len(v) for _, _, v in blocks) != len(ep_idx):
        return False
    held = np.concatenate([np.repeat(eps, n) for eps, n, _ in blocks])
    return bool(np.array_equal(held, ep_idx))


def _stack_blocks(blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray]], rows: int) -> np.ndarray:
    """The blocks' rows in one matrix, each block let go of once copied."""
    dim = blocks[0][2].shape[1]
    mat = np.empty((rows, dim), np.float32)
    row = 0
    while blocks:
        part = blocks.pop(0)[2]
        mat[row : row + len(part)] = part
        row += len(part)
        del part
    return mat


def _split(rows: np.ndarray, counts: np.ndarray) -> list[np.ndarray]:
    bounds = np.cumsum(counts)[:-1].tolist()
    return np.split(rows, bounds) if len(counts) else []


class _NullBar:
    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def _bar(progress: ProgressFactory | None, desc: str, total: int) -> Any:
    if progress is None:
        return _NullBar()
    return progress(desc=desc, total=total, unit="clip")


_Sink = Sink  # the name before the engine pieces moved to sieve.encoders.engine

"""An embedding store in the run directory: parquet shards, resumable, reusable.

Layout under ``RUN_DIR/embeddings/<key>/``::

    key.json                  what the key hashes: dataset fingerprint, encoder name and
                              settings, segmentation hash (for people and for checks)
    shard-000000-<id>.parquet one batch of finished episodes

A shard has one row per segment: ``episode_index`` int64, ``segment_index`` int64,
``feature`` list<float32>, and holds whole episodes. Shards are written to a temporary name
and renamed, so a shard is either whole or absent, and every episode lives in exactly one
shard: an interrupted run loses at most the episodes not yet flushed and never stores one
twice. Episodes skipped as unreadable (``--skip-bad``) are not stored: a rerun tries them
again (they fail fast), so a repaired video is picked up without ``--force``.

Each page of a shard carries a CRC-32. When a run resumes, every shard is read once with
those checks on (:meth:`EmbeddingStore.done_episodes`); a shard damaged since it was
written (a flipped bit, a truncated copy, an empty file) is deleted with a warning that
names it, and its episodes are computed again with the others still missing.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import shutil
import uuid
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sieve.encoders.base import SegmentSpan
from sieve.encoders.spans import span_arrays
from sieve.errors import EncoderError, FeaturesError
from sieve.features.table import FEATURES_WRITE_OPTIONS
from sieve.io.atomic import atomic_path, parse_temp_name, process_alive, write_text_atomic

if TYPE_CHECKING:
    from sieve.features.stream import StreamedFeatures
    from sieve.features.table import SegmentFeatures

__all__ = ["EmbeddingStore", "segmentation_hash", "store_key"]

logger = logging.getLogger(__name__)

STORE_DIRNAME = "embeddings"
KEY_FILENAME = "key.json"
SHARD_PREFIX = "shard-"
SHARD_SUFFIX = ".parquet"
TMP_SUFFIX = ".tmp"

_SCHEMA = pa.schema(
    [
        ("episode_index", pa.int64()),
        ("segment_index", pa.int64()),
        ("feature", pa.list_(pa.float32())),
    ]
)


def segmentation_hash(spans: Mapping[int, Sequence[SegmentSpan]]) -> str:
    """A stable hash of ``{episode: [(start, end), ...]}`` (changes when segments change).

    The sha256 of, episode after episode in increasing order, the int64 values episode,
    number of segments, then each segment's start and end: built as one int64 array from
    the spans' flat arrays (:func:`sieve.encoders.spans.span_arrays`), not a loop over
    episodes."""
    arrays = span_arrays(spans)
    counts = arrays.counts
    record = 2 + 2 * counts  # int64 values per episode
    heads = np.cumsum(record) - record
    flat = np.empty(int(record.sum()), np.int64)
    flat[heads] = arrays.episodes
    flat[heads + 1] = counts
    where = np.repeat(heads + 2 - 2 * arrays.offsets[:-1], counts) + 2 * np.arange(
        len(arrays.starts)
    )
    flat[where] = arrays.starts
    flat[where + 1] = arrays.ends
    return hashlib.sha256(flat.tobytes()).hexdigest()[:16]


def _segments_of(spans: Mapping[int, Sequence[SegmentSpan]], wanted: set[int]) -> int:
    """The number of segments of the ``wanted`` episodes, a part of ``spans`` (all of it:
    counted from the spans' arrays)."""
    if len(wanted) == len(spans):
        return int(span_arrays(spans).counts.sum())
    return sum(len(spans[e]) for e in wanted)


def store_key(
    *,
    dataset_fingerprint: str,
    encoder_name: str,
    encoder_settings: Mapping[str, Any],
    segmentation: str,
) -> tuple[str, dict[str, Any]]:
    """The directory name of a store and the JSON record it hashes."""
    record = {
        "dataset_fingerprint": dataset_fingerprint,
        "encoder": encoder_name,
        "settings": dict(encoder_settings),
        "segmentation": segmentation,
    }
    try:
        blob = json.dumps(record, sort_keys=True, default=str)
    except (TypeError, ValueError) as exc:  # pragma: no cover - default=str catches most
        raise EncoderError(f"encoder {encoder_name!r} settings are not JSON-able: {exc}") from exc
    return f"{encoder_name}-{hashlib.sha256(blob.encode()).hexdigest()[:16]}", record


class EmbeddingStore:
    """Finished episodes of one (dataset, encoder, settings, segmentation) combination.

    Use :meth:`open` to get the store for a run directory. ``done_episodes`` says what is
    already there, ``write_shard`` adds a batch atomically, ``iter_chunks`` streams the
    features for reductions that do not hold everything in memory.
    """

    def __init__(self, path: Path, record: Mapping[str, Any]) -> None:
        self.path = Path(path)
        self.record = dict(record)
        self._done: set[int] | None = None

    @classmethod
    def open(
        cls,
        run_dir: str | os.PathLike[str],
        *,
        dataset_fingerprint: str,
        encoder_name: str,
        encoder_settings: Mapping[str, Any],
        spans: Mapping[int, Sequence[SegmentSpan]],
        force: bool = False,
    ) -> EmbeddingStore:
        """The store for these inputs under ``run_dir/embeddings``; ``force`` empties it."""
        key, record = store_key(
            dataset_fingerprint=dataset_fingerprint,
            encoder_name=encoder_name,
            encoder_settings=encoder_settings,
            segmentation=segmentation_hash(spans),
        )
        path = Path(run_dir) / STORE_DIRNAME / key
        if force and path.exists():
            logger.info("--force: removing the embedding store %s", path)
            shutil.rmtree(path)
        path.mkdir(parents=True, exist_ok=True)
        key_file = path / KEY_FILENAME
        if key_file.exists():
            stored = json.loads(key_file.read_text())
            if stored != json.loads(json.dumps(record, default=str)):
                raise EncoderError(
                    f"embedding store {path} was written for different inputs"
                    f" ({stored} vs {record}); pass --force to recompute"
                )
        else:
            _atomic_write_text(key_file, json.dumps(record, indent=2, sort_keys=True, default=str))
        for leftover in path.iterdir():  # a shard whose write was interrupted
            info = parse_temp_name(leftover.name)
            if leftover.name.endswith(TMP_SUFFIX) or (info and not process_alive(info[2])):
                leftover.unlink()
        return cls(path, record)

    # -- what is there ---------------------------------------------------------------
    def shard_paths(self) -> list[Path]:
        return sorted(self.path.glob(f"{SHARD_PREFIX}*{SHARD_SUFFIX}"))

    def done_episodes(self) -> set[int]:
        """Episodes already embedded, in shards that pass their checks (the first call
        reads every shard in full; a damaged one is deleted, so its episodes are not done)."""
        if self._done is None:
            done: set[int] = set()
            for p in self.shard_paths():
                eps = _checked_episodes(p)
                if eps is None:
                    continue
                done.update(eps)
            self._done = done
        return set(self._done)

    def _done_set(self) -> set[int]:
        """:meth:`done_episodes` itself, not a copy (updated as shards are written)."""
        self.done_episodes()
        assert self._done is not None
        return self._done

    # -- writing ---------------------------------------------------------------------
    def write_shard(self, values: Mapping[int, np.ndarray]) -> Path | None:
        """Write finished episodes ``{episode: (n_segments, dim)}`` as one shard."""
        if not values:
            return None
        eps = sorted(values)
        arrays = [np.asarray(values[ep], dtype=np.float32) for ep in eps]
        dims = {a.shape[1] for a in arrays}
        if len(dims) != 1:
            raise EncoderError(f"internal error: episodes of one shard have dims {sorted(dims)}")
        counts = np.fromiter((len(a) for a in arrays), np.int64, len(arrays))
        return self._write_rows(np.array(eps, np.int64), counts, np.concatenate(arrays, axis=0))

    def write_block(
        self, episodes: np.ndarray, counts: np.ndarray, values: np.ndarray
    ) -> Path | None:
        """Write finished episodes as one shard given as one block: ``values`` holds
        ``counts[i]`` rows for ``episodes[i]``, one episode after the other, the episodes
        in increasing order (what :meth:`write_shard` makes of a mapping)."""
        episodes = np.asarray(episodes, np.int64)
        if not len(episodes):
            return None
        if (np.diff(episodes) <= 0).any():
            raise EncoderError("internal error: a shard's episodes must be increasing")
        return self._write_rows(episodes, np.asarray(counts, np.int64), values)

    def _write_rows(self, eps: np.ndarray, counts: np.ndarray, values: np.ndarray) -> Path:
        done = self._done_set()
        listed = eps.tolist()
        if not done.isdisjoint(listed):
            again = [e for e in listed if e in done]
            raise EncoderError(
                f"internal error: episodes {again[:10]} are already in the store {self.path}"
            )
        mat = np.ascontiguousarray(values, dtype=np.float32)
        if mat.ndim != 2 or len(mat) != int(counts.sum()):
            raise EncoderError(
                f"internal error: a shard of {int(counts.sum())} segments got rows {mat.shape}"
            )
        feature = pa.FixedSizeListArray.from_arrays(pa.array(mat.reshape(-1)), mat.shape[1])
        firsts = np.cumsum(counts) - counts
        table = pa.table(
            {
                "episode_index": np.repeat(eps, counts),
                "segment_index": np.arange(len(mat), dtype=np.int64) - np.repeat(firsts, counts),
                "feature": feature.cast(pa.list_(pa.float32())),
            },
            schema=_SCHEMA,
        )
        seq = len(self.shard_paths())
        final = self.path / f"{SHARD_PREFIX}{seq:06d}-{uuid.uuid4().hex[:8]}{SHARD_SUFFIX}"
        with atomic_path(final) as tmp:
            pq.write_table(table, tmp, **FEATURES_WRITE_OPTIONS)
        done.update(listed)
        logger.debug("wrote %s (%d episodes)", final.name, len(eps))
        return final

    # -- reading ---------------------------------------------------------------------
    def iter_chunks(
        self, *, episodes: set[int] | None = None
    ) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Yield ``(episode_index, segment_index, values)`` one shard at a time.

        ``episodes`` restricts to those episodes. Each chunk is one shard, so memory stays
        bounded by the shard size (e.g. to feed ``IncrementalPCA.partial_fit`` or to fill a
        memory-mapped array for ``reduce_dimensions(incremental=True)``).
        """
        wanted = None if episodes is None else np.fromiter(episodes, dtype=np.int64)
        for p in self.shard_paths():
            with _shard(p):
                t = pq.read_table(p)
            ep = np.asarray(t.column("episode_index").to_numpy(), dtype=np.int64)
            seg = np.asarray(t.column("segment_index").to_numpy(), dtype=np.int64)
            idx = np.arange(len(ep)) if wanted is None else np.flatnonzero(np.isin(ep, wanted))
            if not len(idx):
                continue
            feat = t.column("feature").take(pa.array(idx)).combine_chunks()
            dim = len(feat[0])
            flat = np.asarray(feat.flatten().to_numpy(zero_copy_only=False), dtype=np.float32)
            if dim == 0 or flat.size != len(idx) * dim:
                raise FeaturesError(f"store shard {p} holds ragged feature rows; pass --force")
            yield ep[idx], seg[idx], flat.reshape(len(idx), dim)

    def stream_features(
        self, spans: Mapping[int, Sequence[SegmentSpan]], *, skipped: Iterable[int] = ()
    ) -> StreamedFeatures:
        """Like :meth:`to_features`, without loading the vectors: the shards are read block
        by block when the PCA asks (see :mod:`sieve.features.stream`). Shards are read in
        the order of their first episode, so a store filled in episode order streams in
        sorted order."""
        from sieve.features.stream import StreamedFeatures

        wanted = set(spans) - set(skipped)
        if not wanted:
            raise EncoderError("no episode could be embedded (all were skipped as unreadable)")
        firsts = []
        for p in self.shard_paths():
            with _shard(p):
                eps = pq.read_table(p, columns=["episode_index"]).column(0).to_numpy()
            firsts.append((int(eps.min()) if eps.size else -1, p))
        paths = [p for _, p in sorted(firsts)]
        if not paths:
            raise EncoderError(f"embedding store {self.path} holds no shard; rerun to embed")
        every = len(wanted) == len(spans)  # then the spans' episodes, as an array
        features = StreamedFeatures.from_files(
            paths,
            source=f"embedding store {self.path}",
            episodes=span_arrays(spans).episodes if every else wanted,
        )
        expected = _segments_of(spans, wanted)
        if features.num_segments != expected:
            missing = sorted(wanted - set(features.episodes.tolist()))
            raise EncoderError(
                f"embedding store {self.path} holds {features.num_segments} segments, expected"
                f" {expected} (missing episodes {missing[:10]}); rerun to finish or pass --force"
            )
        return features

    def to_features(
        self, spans: Mapping[int, Sequence[SegmentSpan]], *, skipped: Iterable[int] = ()
    ) -> SegmentFeatures:
        """The stored features of every episode of ``spans`` except ``skipped``, sorted."""
        from sieve.features.table import SegmentFeatures

        left_out = set(skipped)
        wanted = set(spans) - left_out
        chunks = list(self.iter_chunks(episodes=wanted))
        if not chunks:
            raise EncoderError("no episode could be embedded (all were skipped as unreadable)")
        ep = np.concatenate([c[0] for c in chunks])
        seg = np.concatenate([c[1] for c in chunks])
        values = np.concatenate([c[2] for c in chunks], axis=0)
        order = np.lexsort((seg, ep))
        ep, seg, values = ep[order], seg[order], values[order]
        expected = sum(len(spans[e]) for e in wanted)
        if len(ep) != expected:
            missing = sorted(wanted - set(np.unique(ep).tolist()))
            raise EncoderError(
                f"embedding store {self.path} holds {len(ep)} segments, expected {expected}"
                f" (missing episodes {missing[:10]}); rerun to finish or pass --force"
            )
        return SegmentFeatures(episode_index=ep, segment_index=seg, values=values)


@contextlib.contextmanager
def _shard(path: Path) -> Iterator[None]:
    """Reading one store shard: an unreadable one is an error that names the way out."""
    try:
        yield
    except (pa.ArrowException, OSError) as exc:
        if isinstance(exc, OSError) and exc.errno is not None:
            raise  # permissions, a vanished disk: not the shard's fault
        size = path.stat().st_size if path.exists() else 0
        what = (
            "is empty (0 bytes)"
            if size == 0
            else f"is corrupt ({' '.join(str(exc).split())[:120]})"
        )
        raise FeaturesError(
            f"embedding store shard {path} {what}; the store was damaged outside SIEVE (a"
            " copy or a full disk). Delete that shard to recompute only its episodes, or"
            " recompute everything (sieve embed --force; sieve select --no-cache)"
        ) from exc


def _checked_episodes(path: Path) -> list[int] | None:
    """The episodes of shard ``path`` once all its pages pass their CRC-32 and its columns
    are the store's; None after deleting a shard that does not (with a warning)."""
    try:
        with _shard(path):
            episodes = _read_whole_shard(path)
        return episodes
    except FeaturesError as exc:
        reason = _damage(exc.__cause__, path)
    what = _episodes_named(path)
    with contextlib.suppress(FileNotFoundError):
        path.unlink()
    logger.warning(
        "embedding shard %s is damaged (%s); recomputing its %s", path.name, reason, what
    )
    return None


def _read_whole_shard(path: Path) -> list[int]:
    """Read every row group of a shard with the page checksums checked (the values are
    dropped); its sorted episodes. Raises what pyarrow raises for damage."""
    pf = pq.ParquetFile(path, page_checksum_verification=True)
    if not set(_SCHEMA.names) <= set(pf.schema_arrow.names):
        raise pa.ArrowInvalid(f"columns {pf.schema_arrow.names}, expected {_SCHEMA.names}")
    episodes: set[int] = set()
    for group in range(pf.num_row_groups):
        table = pf.read_row_group(group, columns=_SCHEMA.names)
        episodes.update(np.unique(table.column("episode_index").to_numpy()).tolist())
    return sorted(episodes)


def _damage(exc: BaseException | None, path: Path) -> str:
    """What is wrong with a shard, in a few words."""
    text = " ".join(str(exc).split())
    if path.exists() and path.stat().st_size == 0:
        return "empty (0 bytes)"
    if "crc" in text.lower() or "checksum" in text.lower():
        return "CRC mismatch"
    return f"unreadable: {text[:120]}"


def _episodes_named(path: Path) -> str:
    """ "N episodes (a, b, ...)" of a damaged shard, as far as its episode column reads."""
    try:
        eps = np.unique(pq.read_table(path, columns=["episode_index"]).column(0).to_numpy())
    except (pa.ArrowException, OSError, ValueError):
        return "episodes (their list is unreadable too)"
    listed = ", ".join(str(int(e)) for e in eps[:10]) + (", ..." if eps.size > 10 else "")
    return f"{eps.size} episode{'s' if eps.size != 1 else ''} ({listed})"


def _atomic_write_text(path: Path, text: str) -> None:
    write_text_atomic(path, text)

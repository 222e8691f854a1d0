"""``--engine ray``: the embedding pipeline on Ray Data, for many CPUs/GPUs or machines.

Pipeline: episode ids -> ``map_batches`` CPU tasks that read and preprocess each
segment's frames (``load_clips``) -> ``map_batches`` on an actor pool of encoder replicas
(``encode_clips``; each actor holds one model, on a GPU when ``num_gpus`` is set) -> the
driver, which collects the features per episode and writes store shards as episodes
complete, exactly as the local engine does (so resume, reuse and ``--force`` behave the
same). A plain (non-clip) encoder such as ``proprio`` runs as one CPU-task stage.

The driver connects to ``address`` (``--ray-address``, e.g. ``ray://head:10001`` or
``auto``) or starts a local Ray with ``num_cpus`` CPUs. Actors ask for fractional CPUs
(``actor_num_cpus``, default 0.5) so that they cannot starve the read tasks on a small
machine (ray-project/ray#44687). Workers re-open the dataset from its path, so on a
cluster the dataset must be on storage every node sees.
"""

from __future__ import annotations

import copy
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sieve._deps import require
from sieve.encoders.base import SegmentEncoder, SegmentSpan
from sieve.encoders.engine import ClipEncoder, bad_episode_error, check_output
from sieve.errors import ConfigError, DatasetError

if TYPE_CHECKING:
    from sieve.encoders.engine import ProgressFactory, Sink
    from sieve.io.protocol import DatasetReader

__all__ = ["RayEngine"]

logger = logging.getLogger(__name__)

# Per worker process: datasets re-opened from their path and encoders fetched once.
_READERS: dict[str, DatasetReader] = {}
_ENCODERS: dict[str, Any] = {}


class RayEngine:
    """Run :func:`sieve.encoders.embed.run_embedding` on Ray Data.

    ``address``: an existing cluster (None: start a local Ray with ``num_cpus``).
    ``num_actors``: encoder replicas; ``actor_num_cpus`` / ``actor_num_gpus``: resources
    of each; ``episodes_per_task``: episodes one decode task handles.
    """

    def __init__(
        self,
        *,
        address: str | None = None,
        num_cpus: int = 2,
        num_actors: int = 1,
        actor_num_cpus: float = 0.5,
        actor_num_gpus: float = 0.0,
        episodes_per_task: int = 8,
    ) -> None:
        if num_cpus < 1:
            raise ConfigError(f"num_cpus must be >= 1, got {num_cpus!r}")
        if num_actors < 1:
            raise ConfigError(f"num_actors must be >= 1, got {num_actors!r}")
        if actor_num_cpus <= 0:
            raise ConfigError(f"actor_num_cpus must be > 0, got {actor_num_cpus!r}")
        if actor_num_gpus < 0:
            raise ConfigError(f"actor_num_gpus must be >= 0, got {actor_num_gpus!r}")
        if episodes_per_task < 1:
            raise ConfigError(f"episodes_per_task must be >= 1, got {episodes_per_task!r}")
        self.address = address
        self.num_cpus = num_cpus
        self.num_actors = num_actors
        self.actor_num_cpus = actor_num_cpus
        self.actor_num_gpus = actor_num_gpus
        self.episodes_per_task = episodes_per_task

    def _init(self) -> tuple[Any, bool]:
        ray = require("ray", extra="ray", purpose="--engine ray")
        require("ray.data", extra="ray", purpose="--engine ray")
        if ray.is_initialized():
            return ray, False
        if self.address:
            logger.info("connecting to Ray at %s", self.address)
            ray.init(address=self.address, log_to_driver=False, logging_level=logging.WARNING)
        else:
            logger.info("starting a local Ray with %d CPUs", self.num_cpus)
            ray.init(
                num_cpus=self.num_cpus,
                include_dashboard=False,
                log_to_driver=False,
                logging_level=logging.WARNING,
            )
        return ray, True

    def run(
        self,
        reader: DatasetReader,
        spans: dict[int, list[SegmentSpan]],
        todo: list[int],
        encoder: SegmentEncoder,
        sink: Sink,
        *,
        progress: ProgressFactory | None = None,
        skip_bad: bool = False,
    ) -> None:
        ray, started = self._init()
        try:
            self._run(ray, reader, spans, todo, encoder, sink, progress, skip_bad)
        finally:
            if started:
                ray.shutdown()

    def _run(
        self,
        ray: Any,
        reader: DatasetReader,
        spans: dict[int, list[SegmentSpan]],
        todo: list[int],
        encoder: SegmentEncoder,
        sink: Sink,
        progress: ProgressFactory | None,
        skip_bad: bool,
    ) -> None:
        from ray.data import ActorPoolStrategy, DataContext

        ctx = DataContext.get_current()
        ctx.enable_progress_bars = False  # SIEVE's own bar (the CLI's) counts clips
        logging.getLogger("ray.data").setLevel(max(logging.WARNING, logger.getEffectiveLevel()))
        root = str(Path(reader.root).resolve())  # workers may run in another directory
        two_stage = isinstance(encoder, ClipEncoder)
        light = _without_model(encoder) if two_stage else encoder
        decode_ref = ray.put(light)
        items = [{"episode_index": ep, "spans": np.asarray(spans[ep], np.int64)} for ep in todo]
        n_blocks = max(1, -(-len(items) // self.episodes_per_task))
        ds = ray.data.from_items(items, override_num_blocks=n_blocks)
        stage = _decode_batch if two_stage else _encode_episodes_batch
        ds = ds.map_batches(
            stage,
            batch_size=self.episodes_per_task,
            batch_format="numpy",
            fn_kwargs={"root": root, "encoder_ref": decode_ref},
            num_cpus=1,
        )
        if two_stage:
            ds = ds.map_batches(
                _EncodeActor,
                batch_size=int(encoder.batch_size),  # type: ignore[attr-defined]
                batch_format="numpy",
                fn_constructor_kwargs={"encoder": encoder},
                compute=ActorPoolStrategy(size=self.num_actors),
                num_cpus=self.actor_num_cpus,
                num_gpus=self.actor_num_gpus or None,
            )
        bar = (
            progress(desc="embed (ray)", total=sum(len(spans[e]) for e in todo), unit="clip")
            if progress is not None
            else None
        )
        partial: dict[int, dict[int, np.ndarray]] = {}
        try:
            for batch in ds.iter_batches(batch_size=None, batch_format="numpy"):
                for i, ep in enumerate(np.asarray(batch["episode_index"]).tolist()):
                    seg = int(batch["segment_index"][i])
                    if seg < 0:
                        reason = str(batch["error"][i])
                        if not skip_bad:
                            raise _error_from_worker(reason)
                        logger.warning("skipping: %s", reason)
                        sink.skip(ep, reason)
                        if bar is not None:
                            bar.update(len(spans[ep]))
                        continue
                    got = partial.setdefault(ep, {})
                    got[seg] = np.asarray(batch["feature"][i], dtype=np.float32)
                    if len(got) == len(spans[ep]):
                        values = np.stack([got[s] for s in range(len(spans[ep]))])
                        sink.add(ep, check_output(values, ep, len(spans[ep]), encoder))
                        del partial[ep]
                        if bar is not None:
                            bar.update(len(spans[ep]))
        finally:
            if bar is not None:
                bar.close()


def _without_model(encoder: Any) -> Any:
    """A copy for the decode tasks that does not carry the model weights."""
    light = copy.copy(encoder)
    if hasattr(light, "_model"):
        light._model = None  # load_clips needs only the fitted sizes / model config
    return light


def _reader(root: str) -> DatasetReader:
    if root not in _READERS:
        from sieve.io.dispatch import open_dataset

        _READERS[root] = open_dataset(root)
    return _READERS[root]


def _encoder(ref: Any) -> Any:
    import ray

    key = ref.hex()
    if key not in _ENCODERS:
        _ENCODERS[key] = ray.get(ref)
    return _ENCODERS[key]


def _error_rows(ep: int, exc: BaseException) -> tuple[int, str]:
    err = bad_episode_error(exc, ep)
    if err is None:
        raise exc
    return ep, f"{type(err).__name__}: {err}"


def _error_from_worker(reason: str) -> DatasetError:
    from sieve import errors

    name, _, message = reason.partition(": ")
    cls = getattr(errors, name, None)
    if isinstance(cls, type) and issubclass(cls, DatasetError):
        return cls(message)
    return DatasetError(reason)


def _decode_batch(batch: dict[str, np.ndarray], *, root: str, encoder_ref: Any) -> dict[str, Any]:
    """CPU stage: one output row per segment with its preprocessed clip."""
    reader = _reader(root)
    encoder = _encoder(encoder_ref)
    eps: list[int] = []
    segs: list[int] = []
    clips: list[np.ndarray] = []
    errors: list[str] = []
    bad: list[tuple[int, str]] = []
    for ep, sp in zip(batch["episode_index"].tolist(), batch["spans"], strict=True):
        spans = [(int(a), int(b)) for a, b in np.asarray(sp).reshape(-1, 2)]
        try:
            c = encoder.load_clips(reader, ep, spans)
        except Exception as exc:
            bad.append(_error_rows(ep, exc))
            continue
        eps.extend([ep] * len(c))
        segs.extend(range(len(c)))
        clips.extend(list(c))
        errors.extend([""] * len(c))
    if bad:
        # A bad episode travels as one row with segment_index -1 and a blank clip.
        shape = clips[0].shape if clips else _blank_shape(encoder)
        for ep, reason in bad:
            eps.append(ep)
            segs.append(-1)
            clips.append(np.zeros(shape, dtype=np.uint8))
            errors.append(reason)
    return {
        "episode_index": np.asarray(eps, dtype=np.int64),
        "segment_index": np.asarray(segs, dtype=np.int64),
        "clip": np.stack(clips) if clips else np.zeros((0, *_blank_shape(encoder)), np.uint8),
        "error": np.asarray(errors, dtype=object),
    }


def _blank_shape(encoder: Any) -> tuple[int, ...]:
    n = int(getattr(encoder, "num_frames", 1))
    size = int(getattr(encoder, "crop", None) or getattr(encoder, "size_", None) or 1)
    return (n, size, size, 3)


class _EncodeActor:
    """One encoder replica: loads the model once, encodes batches of clips."""

    def __init__(self, encoder: ClipEncoder) -> None:
        self.encoder = encoder

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, Any]:
        segs = np.asarray(batch["segment_index"])
        good = np.flatnonzero(segs >= 0)
        dim = int(self.encoder.dim)
        feats = np.zeros((len(segs), dim), dtype=np.float32)
        if len(good):
            feats[good] = self.encoder.encode_clips(np.asarray(batch["clip"])[good])
        return {
            "episode_index": batch["episode_index"],
            "segment_index": segs,
            "feature": feats,
            "error": batch["error"],
        }


def _encode_episodes_batch(
    batch: dict[str, np.ndarray], *, root: str, encoder_ref: Any
) -> dict[str, Any]:
    """Single-stage path for plain encoders: ``encode_episode`` in CPU tasks."""
    reader = _reader(root)
    encoder = _encoder(encoder_ref)
    eps: list[int] = []
    segs: list[int] = []
    feats: list[np.ndarray] = []
    errors: list[str] = []
    for ep, sp in zip(batch["episode_index"].tolist(), batch["spans"], strict=True):
        spans: Sequence[SegmentSpan] = [(int(a), int(b)) for a, b in np.asarray(sp).reshape(-1, 2)]
        try:
            v = np.asarray(encoder.encode_episode(reader, ep, spans), dtype=np.float32)
        except Exception as exc:
            ep_, reason = _error_rows(ep, exc)
            eps.append(ep_)
            segs.append(-1)
            feats.append(np.zeros(int(encoder.dim), dtype=np.float32))
            errors.append(reason)
            continue
        eps.extend([ep] * len(v))
        segs.extend(range(len(v)))
        feats.extend(list(v))
        errors.extend([""] * len(v))
    return {
        "episode_index": np.asarray(eps, dtype=np.int64),
        "segment_index": np.asarray(segs, dtype=np.int64),
        "feature": np.stack(feats) if feats else np.zeros((0, int(encoder.dim)), np.float32),
        "error": np.asarray(errors, dtype=object),
    }

"""`sieve embed DATASET --out DIR`: one feature vector per segment, cached and resumable.

Writes into ``DIR``:

- ``features.parquet``  episode_index, segment_index, feature (list<float>): the format
  ``sieve select --features`` reads;
- ``segments.parquet``  the segmentation the features belong to (computed here with the
  ``--gripper``/``--min-hold`` options, or read from ``--segments``);
- ``embeddings/<encoder>-<key>/``  the embedding store: a rerun reuses it, an interrupted
  run resumes from it, ``--force`` recomputes;
- ``skipped.json``  episodes left out with ``--skip-bad`` and why;
- ``embed.json``  what was run: encoder, settings, dataset fingerprint, counts, timings.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sieve.cli._columns import add_column_args, column_options
from sieve.cli._common import (
    add_dataset_arg,
    add_encoder_args,
    add_episode_args,
    add_segmentation_args,
    check_encoder_args,
    dataset_path,
    encoder_options,
    open_restricted,
    segmentation_config,
)
from sieve.errors import ConfigError

if TYPE_CHECKING:
    import pyarrow as pa

    from sieve.encoders.base import SegmentEncoder
    from sieve.encoders.embed import EmbedResult
    from sieve.io.protocol import DatasetReader

__all__ = ["register", "run"]

FEATURES_FILE = "features.parquet"
SEGMENTS_FILE = "segments.parquet"
SKIPPED_FILE = "skipped.json"
SUMMARY_FILE = "embed.json"


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "embed",
        help="encode every segment (proprio, vjepa2, image); write features.parquet",
        description=(
            "Segment a LeRobot dataset and encode every segment with a segment encoder. "
            "Results are cached in DIR/embeddings: rerunning reuses them and an interrupted "
            "run resumes where it stopped."
        ),
    )
    add_dataset_arg(p)
    p.add_argument("--out", required=True, type=Path, help="output (run) directory")
    add_encoder_args(p, batch_size_alias=True)
    add_column_args(p)
    p.add_argument(
        "--decode-workers",
        type=int,
        default=1,
        metavar="N",
        help="local engine: threads decoding video for the model (default 1; 4-8 on a GPU box)",
    )
    p.add_argument("--engine", default="local", choices=["local", "ray"], help="(default local)")
    p.add_argument(
        "--ray-address",
        default=None,
        metavar="A",
        help="existing Ray cluster (e.g. auto, ray://head:10001); default: start a local Ray",
    )
    p.add_argument(
        "--ray-cpus", type=int, default=2, metavar="N", help="CPUs of a local Ray (default 2)"
    )
    p.add_argument(
        "--ray-actors", type=int, default=1, metavar="N", help="encoder replicas (default 1)"
    )
    p.add_argument(
        "--ray-gpus-per-actor",
        type=float,
        default=0.0,
        metavar="X",
        help="GPUs each encoder replica reserves (e.g. 1 on a GPU cluster; default 0)",
    )
    p.add_argument(
        "--shard-episodes",
        type=int,
        default=64,
        metavar="N",
        help="episodes per store shard: the most an interruption can lose (default 64)",
    )
    p.add_argument("--force", action="store_true", help="recompute, ignoring the store")
    p.add_argument(
        "--skip-bad",
        action="store_true",
        help="record episodes with unreadable video/data in skipped.json and go on",
    )
    p.add_argument(
        "--segments",
        type=Path,
        default=None,
        metavar="PATH",
        help="use this segments.parquet (from `sieve segment`) instead of segmenting",
    )
    add_segmentation_args(p)
    add_episode_args(p, skip_bad=False)  # embed has its own --skip-bad
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def _progress(args: argparse.Namespace) -> Any:
    if args.no_progress:
        return None
    from sieve.cli._term import progress_bar

    positions = {"decode": 0, "encode": 1}

    def factory(*, desc: str, total: int, unit: str = "it") -> Any:
        return progress_bar(
            desc=f"{desc:>6}",
            total=total,
            unit=unit,
            position=positions.get(desc, 0),
            leave=True,
            dynamic_ncols=True,
            smoothing=0.1,
        )

    return factory


def _atomic_json(path: Path, data: Any) -> None:
    from sieve.io.atomic import write_text_atomic

    write_text_atomic(path, json.dumps(data, indent=2, sort_keys=True, default=str) + "\n")


def run(args: argparse.Namespace) -> int:
    from sieve.encoders import make_encoder
    from sieve.encoders.embed import run_embedding

    check_encoder_args(args)
    if args.ray_address and args.engine != "ray":
        raise ConfigError("--ray-address needs --engine ray")
    from sieve.io.output_guard import check_run_output, finish_run_dir, prepare_run_dir

    source = dataset_path(args.dataset, allow_download=args.allow_download)
    writes = [FEATURES_FILE, SEGMENTS_FILE, SKIPPED_FILE, SUMMARY_FILE, "embeddings"]
    check_run_output(
        args.out,
        command="embed",
        inputs=[source],
        input_files=[args.segments],
        writes=writes,
    )
    t_start = time.perf_counter()
    reader = open_restricted(source, args)
    progress = _progress(args)
    options = {**encoder_options(args), **column_options(args)}
    encoder = make_encoder(args.encoder, **options)  # bad options fail first
    run_dir = prepare_run_dir(args.out, "embed", writes)
    out = run_dir.path

    t0 = time.perf_counter()
    segments = _write_run_segments(args, reader, out, progress)
    t_segment = time.perf_counter() - t0

    result = run_embedding(
        reader,
        segments,
        encoder,
        progress=progress,
        store=out,
        skip_bad=args.skip_bad,
        engine=_engine(args),
        shard_episodes=args.shard_episodes,
        force=args.force,
        decode_workers=args.decode_workers,
        stream=True,  # the vectors go from the store to features.parquet block by block
    )
    features_path = _write_features(result, reader, encoder, out)
    skipped = [
        {"episode_index": ep, "reason": reason} for ep, reason in sorted(result.skipped.items())
    ]
    _atomic_json(out / SKIPPED_FILE, {"skipped": skipped})
    summary = _summary(
        args, reader, encoder, result, skipped=len(skipped), t_segment=t_segment, t_start=t_start
    )
    _atomic_json(out / SUMMARY_FILE, summary)
    finish_run_dir(run_dir)
    n_seg, dim = result.features.num_segments, result.features.dim
    line = (
        f"embedded {n_seg} segments of {summary['episodes']} episodes with {encoder.name}"
        f" (dim {dim}): computed {result.computed_segments} in {result.seconds:.1f} s"
        f" ({result.clips_per_second:.1f} clips/s), reused {result.reused_episodes} episodes"
        f" from the store"
    )
    if skipped:
        line += f", skipped {len(skipped)} unreadable (see {out / SKIPPED_FILE})"
    print(line)
    print(f"wrote {features_path}")
    return 0


def _write_run_segments(
    args: argparse.Namespace, reader: DatasetReader, out: Path, progress: Any
) -> pa.Table:
    """The segments to embed (read from ``--segments``, else computed with the
    segmentation options), written to ``out/segments.parquet``."""
    from sieve.stages.segmentation import (
        read_segments,
        segment_dataset,
        write_segments,
    )

    if args.segments is not None:
        segments = read_segments(args.segments, reader=reader)
    else:
        config = segmentation_config(args)
        segments = segment_dataset(reader, config, progress=progress)
    write_segments(segments, out / SEGMENTS_FILE)
    return segments


def _engine(args: argparse.Namespace) -> Any:
    """``"local"``, or a :class:`~sieve.encoders.ray_engine.RayEngine` for ``--engine ray``."""
    if args.engine != "ray":
        return "local"
    from sieve.encoders.ray_engine import RayEngine

    return RayEngine(
        address=args.ray_address,
        num_cpus=args.ray_cpus,
        num_actors=args.ray_actors,
        actor_num_gpus=args.ray_gpus_per_actor,
    )


def _write_features(
    result: EmbedResult, reader: DatasetReader, encoder: SegmentEncoder, out: Path
) -> Path:
    """Write ``out/features.parquet`` with its provenance; return its path."""
    from sieve.features.stream import write_features_parquet

    return write_features_parquet(
        result.features,
        out / FEATURES_FILE,
        provenance={
            "dataset": os.path.realpath(reader.root),
            "dataset_fingerprint": reader.fingerprint(),
            "encoder": encoder.name,
            "settings": encoder.settings,
        },
    )


def _summary(
    args: argparse.Namespace,
    reader: DatasetReader,
    encoder: SegmentEncoder,
    result: EmbedResult,
    *,
    skipped: int,
    t_segment: float,
    t_start: float,
) -> dict[str, Any]:
    """The content of ``embed.json``: what was run, the counts and the timings (the total
    runs from ``t_start`` to now)."""
    return {
        "dataset": str(reader.root),
        "dataset_fingerprint": reader.fingerprint(),
        "encoder": encoder.name,
        "settings": encoder.settings,
        "dim": result.features.dim,
        "engine": args.engine,
        "segments": result.features.num_segments,
        "episodes": int(result.features.num_episodes),
        "computed_episodes": result.computed_episodes,
        "computed_segments": result.computed_segments,
        "reused_episodes": result.reused_episodes,
        "skipped_episodes": skipped,
        "store": str(result.store.path) if result.store is not None else None,
        "timings": {
            "segment_s": round(t_segment, 3),
            "embed_s": round(result.seconds, 3),
            "total_s": round(time.perf_counter() - t_start, 3),
        },
        "clips_per_s": round(result.clips_per_second, 2),
    }

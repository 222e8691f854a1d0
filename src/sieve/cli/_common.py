"""Arguments and helpers shared by several subcommands."""

from __future__ import annotations

import argparse
import inspect
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sieve.cli._declared import DECLARED_FLAGS, DECLARED_RANGES, add_declared
from sieve.errors import ConfigError
from sieve.pipeline.limits import check_range
from sieve.stages.configs import SegmentConfig
from sieve.stages.params import Interval, build, declared

if TYPE_CHECKING:
    from sieve.io.protocol import DatasetReader
    from sieve.stages.segmentation import SegmentationConfig

__all__ = [
    "add_allow_download_arg",
    "add_dataset_arg",
    "add_encoder_args",
    "add_episode_args",
    "add_segmentation_args",
    "check_encoder_args",
    "dataset_path",
    "encoder_options",
    "open_restricted",
    "segmentation_config",
    "write_skipped",
]


def add_dataset_arg(
    parser: argparse.ArgumentParser, *, note: str = "", several: bool = False
) -> None:
    """The optional DATASET positional and ``--allow-download``; see :func:`dataset_path`.

    ``several``: DATASET may be given more than once (a list, empty when omitted).
    """
    parser.add_argument(
        "dataset",
        nargs="*" if several else "?",
        default=None,
        help="a LeRobot dataset directory (v2.0/v2.1/v3.0, the one holding meta/), an RLDS /"
        " TFDS builder directory (<name>/<version>/ with dataset_info.json), or a Hugging Face"
        " dataset repo id owner/name[@revision] in the local hub cache; default: the embedded"
        f" demo dataset{note}"
        + ("; several DATASETs: one selection each, budget split over them" if several else ""),
    )
    parser.add_argument(
        "--split",
        default=None,
        metavar="NAME",
        help="RLDS / TFDS datasets: the split whose examples are the episodes (default train)",
    )
    parser.add_argument(
        "--fps",
        type=float,
        default=None,
        metavar="HZ",
        help="RLDS / TFDS datasets: their control rate (RLDS stores none; default: the known"
        " rate of Open X-Embodiment datasets, else 10)",
    )
    add_allow_download_arg(parser)


def add_allow_download_arg(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--allow-download`` (once per parser: DATASET and the video encoders share it)."""
    if "--allow-download" in parser._option_string_actions:
        return
    parser.add_argument(
        "--allow-download",
        action="store_true",
        help="allow network downloads: a DATASET repo id that is not in the local Hugging Face"
        " cache, and a video encoder's checkpoint (default: offline)",
    )


#: resolved DATASET path -> where it came from (a repo id), for the outputs' provenance
_SOURCES: dict[Path, Any] = {}


def dataset_path(arg: str | Path | None, *, allow_download: bool = False) -> Path:
    """The local directory of the DATASET argument (the embedded demo dataset when omitted).

    A path that exists is used as it is; ``owner/name[@revision]`` resolves through the
    local Hugging Face hub cache (:mod:`sieve.io.hub`), downloading only with
    ``allow_download``.
    """
    if arg is not None:
        from sieve.io.hub import resolve

        source = resolve(arg, allow_download=allow_download)
        if source.repo_id is not None:
            logging.getLogger("sieve").info("dataset %s -> %s", source.label, source.path)
            _SOURCES[source.path] = source
        return source.path
    try:
        from sieve.io.embedded import default_dataset_path
    except ImportError as exc:
        raise ConfigError(
            "no DATASET given and the embedded demo dataset is not available; "
            "pass a LeRobot dataset directory"
        ) from exc
    return Path(default_dataset_path())


def add_segmentation_args(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--gripper``, ``--gripper-threshold``, ``--gripper-invert`` and ``--min-hold``, as
    :class:`~sieve.stages.configs.SegmentConfig` declares them."""
    for d in declared(SegmentConfig):
        add_declared(parser, d)


def segmentation_config(args: argparse.Namespace) -> SegmentationConfig:
    """The :class:`SegmentConfig` that :func:`add_segmentation_args` describes."""
    return build(SegmentConfig, {d.key: getattr(args, d.key) for d in declared(SegmentConfig)})


#: The command-line flag of each ``make_encoder`` option (for the error messages).
ENCODER_FLAGS = {
    "model_path": "--encoder-path",
    "camera": "--camera",
    "batch_size": "--encoder-batch-size",
    "allow_download": "--allow-download",
    "features": "--proprio-features",
}


class _DeprecatedAlias(argparse.Action):
    """An old name of a flag, kept for one release: it sets the same value as the new name
    and :func:`check_encoder_args` logs a deprecation warning (``--help`` does not list it).
    """

    def __init__(
        self, option_strings: Sequence[str], dest: str, *, new_flag: str, **kwargs: Any
    ) -> None:
        super().__init__(option_strings, dest, **kwargs)
        self.new_flag = new_flag

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        setattr(namespace, self.dest, values)
        used = [*getattr(namespace, "_deprecated_flags", []), (option_string, self.new_flag)]
        namespace._deprecated_flags = used


def add_encoder_args(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    *,
    batch_size_alias: bool = False,
) -> None:
    """The segment-encoder flags shared by ``sieve embed`` and ``sieve select``.

    ``--encoder``, ``--encoder-path``, ``--allow-download``, ``--camera``, ``--device``,
    ``--precision``, ``--proprio-features`` and ``--encoder-batch-size``;
    :func:`encoder_options` turns them into ``make_encoder`` options. ``batch_size_alias``
    also accepts ``--batch-size``, the name ``sieve embed`` used in 0.1 (deprecated: it
    warns, and goes in the next release).
    """
    parser.add_argument(
        "--encoder",
        default="proprio",
        metavar="NAME",
        help="segment encoder: proprio (default, no weights), vjepa2, image",
    )
    parser.add_argument(
        "--encoder-path",
        default=None,
        metavar="P",
        help="checkpoint directory or hub id already in the local Hugging Face cache "
        "(vjepa2 default: facebook/vjepa2-vitl-fpc64-256; required for image)",
    )
    add_allow_download_arg(parser)
    parser.add_argument(
        "--camera",
        default=None,
        metavar="C",
        help="camera key for a video encoder (default: the first one)",
    )
    parser.add_argument(
        "--device", default="auto", choices=["auto", "cpu", "cuda"], help="(default auto)"
    )
    parser.add_argument(
        "--precision",
        default="auto",
        choices=["auto", "fp32", "bf16"],
        help="video model precision (auto: bf16 on CUDA, fp32 on CPU)",
    )
    parser.add_argument(
        "--proprio-features",
        default=None,
        choices=["auto", "pose", "motion"],
        help="proprio encoder: pose (values at start, middle and end of a segment), motion"
        " (the same relative to the segment's start: an idle joint resting elsewhere in"
        " another recording session changes nothing) or auto (default: pose; sieve select"
        " switches to motion where the pose primitives follow recording sessions)",
    )
    parser.add_argument(
        "--encoder-batch-size",
        type=int,
        default=None,
        metavar="N",
        help="clips per model forward (video encoders)"
        + ("; --batch-size, its old name, is deprecated" if batch_size_alias else ""),
    )
    if batch_size_alias:
        parser.add_argument(
            "--batch-size",
            dest="encoder_batch_size",
            type=int,
            default=None,
            action=_DeprecatedAlias,
            new_flag="--encoder-batch-size",
            help=argparse.SUPPRESS,
        )


def check_encoder_args(args: argparse.Namespace) -> None:
    """Warn about deprecated flag names (once) and check ``--encoder-batch-size``."""
    log = logging.getLogger("sieve")
    for old, new in getattr(args, "_deprecated_flags", []):
        log.warning("%s is deprecated and goes in the next release; use %s", old, new)
    args._deprecated_flags = []
    if args.encoder_batch_size is not None and args.encoder_batch_size < 1:
        raise ConfigError(f"--encoder-batch-size must be >= 1, got {args.encoder_batch_size}")


def encoder_options(args: argparse.Namespace) -> dict[str, Any]:
    """Options for ``make_encoder(args.encoder, ...)`` from :func:`add_encoder_args`' flags.

    Options the chosen encoder does not take are an error when given explicitly
    (``--camera`` for proprio) and dropped when they are only defaults.
    """
    from sieve.encoders.base import _REGISTRY, available_encoders

    check_encoder_args(args)
    if args.encoder not in available_encoders():
        raise ConfigError(
            f"unknown encoder {args.encoder!r}; available: {', '.join(available_encoders())}"
        )
    explicit = {
        "model_path": args.encoder_path,
        "camera": args.camera,
        "batch_size": args.encoder_batch_size,
        "allow_download": args.allow_download or None,
        "features": getattr(args, "proprio_features", None),
    }
    defaults = {"device": args.device, "precision": args.precision}
    if args.encoder == "proprio" and args.gripper is not None:
        explicit["gripper"] = args.gripper
    accepted = set(inspect.signature(_REGISTRY[args.encoder]).parameters)
    opts: dict[str, Any] = {}
    for key, value in explicit.items():
        if value is None:
            continue
        if key not in accepted:
            if key == "gripper":
                continue
            raise ConfigError(f"--encoder {args.encoder} does not take {ENCODER_FLAGS[key]}")
        opts[key] = value
    for key, value in defaults.items():
        if key in accepted:
            opts[key] = value
    return opts


def add_episode_args(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup, *, skip_bad: bool = True
) -> None:
    """``--episodes``, ``--exclude-episodes`` (and ``--skip-bad``): run on part of a dataset."""
    if skip_bad:
        parser.add_argument(
            "--skip-bad",
            action="store_true",
            help="check every episode first and leave out those that are empty, unreadable or"
            " hold NaN/inf (listed in DIR/skipped.json)",
        )
    parser.add_argument(
        "--episodes",
        default=None,
        metavar="LIST",
        help="work on these episodes only: e.g. 0-99,250 or @file (one index per line)",
    )
    parser.add_argument(
        "--exclude-episodes",
        default=None,
        metavar="LIST",
        help="leave these episodes out (e.g. an empty or corrupt one): 17,40-42 or @file",
    )
    parser.add_argument(
        "--read-workers",
        type=_read_workers,
        default=None,
        metavar="N",
        help="threads reading LeRobot data files while the stages compute (default: the"
        " cores, at most 4; 1: one thread reading ahead; 0: read in the main thread). More"
        " threads read several files at once, which helps most with LeRobot v2.x's file per"
        " episode. The result is the same for any N",
    )


def _read_workers(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--read-workers takes a whole number, got {text!r}"
        ) from None
    if not 0 <= value <= 64:
        raise argparse.ArgumentTypeError(f"--read-workers must be between 0 and 64, got {value}")
    return value


def open_restricted(
    path: Path, args: argparse.Namespace, *, progress: object = None
) -> DatasetReader:
    """Open the dataset and apply ``--episodes`` / ``--exclude-episodes`` / ``--skip-bad``.

    Episodes left out by ``--skip-bad`` are in ``reader.skipped_bad`` ({episode: reason}).
    """
    from sieve.io.dispatch import open_dataset
    from sieve.io.input_checks import restrict_reader, scan_bad_episodes

    path = Path(path)
    opened = open_dataset(path, split=getattr(args, "split", None), fps=getattr(args, "fps", None))
    workers = getattr(args, "read_workers", None)
    if workers is not None:  # the LeRobot reader's read threads (RLDS reads in this one)
        opened.read_workers = workers
    reader = restrict_reader(
        opened,
        episodes=getattr(args, "episodes", None),
        exclude=getattr(args, "exclude_episodes", None),
    )
    skipped: dict[int, str] = {}
    if getattr(args, "skip_bad", False):
        skipped = scan_bad_episodes(reader, progress=progress)
        if skipped:
            keep = sorted(set(reader.episode_indices.tolist()) - set(skipped))
            if not keep:
                raise ConfigError(f"--skip-bad: every episode of {path} is unusable")
            reader = reader.restrict(keep)
    reader.skipped_bad = skipped
    _note_missing_videos(reader)
    source = _SOURCES.get(path)
    if source is not None:
        reader.source_id = source.label
    return reader


def _note_missing_videos(reader: DatasetReader) -> None:
    """Say once (one warning line) when episodes' video files are missing."""
    from sieve.io.lerobot.video_check import missing_videos, missing_videos_line

    problems = missing_videos(reader)
    if problems:
        logging.getLogger("sieve.cli").warning("%s", missing_videos_line(reader, problems))


SKIPPED_FILE = "skipped.json"


def write_skipped(out: Path, reader: DatasetReader) -> Path | None:
    """``OUT/skipped.json``: the episodes ``--skip-bad`` left out, and why."""
    if not reader.skipped_bad:
        return None
    import json

    from sieve.io.atomic import write_text_atomic

    rows = [{"episode_index": ep, "reason": why} for ep, why in sorted(reader.skipped_bad.items())]
    path = Path(out) / SKIPPED_FILE
    write_text_atomic(path, json.dumps({"skipped": rows}, indent=2) + "\n")
    return path


#: Allowed ranges of the numeric options, by destination: an Interval or (low, low
#: inclusive, high). Every float option must also be finite; an option not listed here only
#: needs that. The options of a selection take the ranges their fields declare
#: (sieve.stages.configs, read by sieve.cli._declared).
NUMERIC_RANGES: dict[str, Interval | tuple[float, bool, float]] = {
    "fps": (0.0, False, 10_000.0),
    "encoder_batch_size": (1, True, 1_000_000),
    "batch_size": (1, True, 1_000_000),
    "decode_workers": (0, True, 1_024),
    "ray_cpus": (1, True, 100_000),
    "ray_actors": (1, True, 100_000),
    "ray_gpus_per_actor": (0.0, True, 64.0),
    "shard_episodes": (1, True, 100_000_000),
    "examples": (0, True, 1_000),
    "thumb_width": (8, True, 4_096),
    "image_size": (8, True, 2_048),
    "crf": (0, True, 63),
    "workers": (1, True, 1_024),
    "noise_sigma": (0.0, True, 1e6),
    "max_steps": (1, True, 10_000_000),
    **DECLARED_RANGES,
}


def check_numeric_options(args: argparse.Namespace) -> None:
    """Refuse a numeric option that is nan, inf or out of its range (see NUMERIC_RANGES)."""
    import math

    for dest, value in vars(args).items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            continue
        flag = DECLARED_FLAGS.get(dest, "--" + dest.replace("_", "-"))
        limits = NUMERIC_RANGES.get(dest)
        if limits is not None:
            check_range(flag, value, limits)
        elif isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{flag} must be a finite number, got {value}")

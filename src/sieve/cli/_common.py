"""Arguments and helpers shared by several subcommands."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from sieve.errors import ConfigError

if TYPE_CHECKING:
    from sieve.lerobot.reader import LeRobotReader
    from sieve.segmentation import SegmentationConfig

__all__ = [
    "add_dataset_arg",
    "add_episode_args",
    "add_segmentation_args",
    "dataset_path",
    "open_restricted",
    "segmentation_config",
    "write_skipped",
]


def add_dataset_arg(parser: argparse.ArgumentParser, *, note: str = "") -> None:
    """The optional DATASET positional; :func:`dataset_path` resolves its default."""
    parser.add_argument(
        "dataset",
        nargs="?",
        type=Path,
        default=None,
        help="LeRobot dataset directory (v2.0/v2.1/v3.0, the one holding meta/); default: the"
        f" embedded demo dataset{note}",
    )


def dataset_path(arg: Path | None) -> Path:
    """The DATASET argument, or the embedded demo dataset when it is omitted."""
    if arg is not None:
        return arg
    try:
        from sieve.datasets import default_dataset_path
    except ImportError as exc:
        raise ConfigError(
            "no DATASET given and the embedded demo dataset is not available; "
            "pass a LeRobot dataset directory"
        ) from exc
    return Path(default_dataset_path())


def add_segmentation_args(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--gripper``, ``--gripper-threshold``, ``--gripper-invert`` and ``--min-hold``."""
    parser.add_argument(
        "--gripper",
        default=None,
        metavar="SPEC",
        help="end-effector signal, e.g. 'action[-1]', 'observation.state[7]', "
        "'observation.state[7:13,29:35]' (dims averaged); default: detected from feature names",
    )
    parser.add_argument(
        "--gripper-threshold",
        type=float,
        default=None,
        metavar="X",
        help="values above X are closed; default: midpoint of the signal's range over the dataset",
    )
    parser.add_argument(
        "--gripper-invert",
        action="store_true",
        help="values below the threshold are closed (signals where larger means open)",
    )
    parser.add_argument(
        "--min-hold",
        type=int,
        default=5,
        metavar="N",
        help="a flip counts only if the new state holds for N consecutive frames (default 5)",
    )


def segmentation_config(args: argparse.Namespace) -> SegmentationConfig:
    """The :class:`SegmentationConfig` that :func:`add_segmentation_args` describes."""
    from sieve.segmentation import SegmentationConfig

    return SegmentationConfig(
        gripper=args.gripper,
        threshold=args.gripper_threshold,
        invert=args.gripper_invert,
        min_hold=args.min_hold,
    )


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


def open_restricted(
    path: Path, args: argparse.Namespace, *, progress: object = None
) -> LeRobotReader:
    """Open the dataset and apply ``--episodes`` / ``--exclude-episodes`` / ``--skip-bad``.

    Episodes left out by ``--skip-bad`` are in ``reader.skipped_bad`` ({episode: reason}).
    """
    from sieve.inputs import restrict_reader, scan_bad_episodes
    from sieve.lerobot.reader import open_dataset

    reader = restrict_reader(
        open_dataset(path),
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
    return reader


SKIPPED_FILE = "skipped.json"


def write_skipped(out: Path, reader: LeRobotReader) -> Path | None:
    """``OUT/skipped.json``: the episodes ``--skip-bad`` left out, and why."""
    if not getattr(reader, "skipped_bad", None):
        return None
    import json
    import os

    from sieve.outputs import temp_prefix

    rows = [{"episode_index": ep, "reason": why} for ep, why in sorted(reader.skipped_bad.items())]
    path = Path(out) / SKIPPED_FILE
    tmp = path.with_name(temp_prefix(path.name).rstrip("-"))
    tmp.write_text(json.dumps({"skipped": rows}, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path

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


def add_episode_args(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--episodes`` and ``--exclude-episodes``: run on part of a dataset."""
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


def open_restricted(path: Path, args: argparse.Namespace) -> LeRobotReader:
    """Open the dataset and apply ``--episodes`` / ``--exclude-episodes``."""
    from sieve.inputs import restrict_reader
    from sieve.lerobot.reader import open_dataset

    reader = open_dataset(path)
    return restrict_reader(
        reader,
        episodes=getattr(args, "episodes", None),
        exclude=getattr(args, "exclude_episodes", None),
    )

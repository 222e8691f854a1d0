"""`sieve segment DATASET --out DIR`: cut every episode at grasp/release flips.

Writes ``DIR/segments.parquet`` (episode_index, segment_index, start_frame, end_frame
exclusive, gripper_state) atomically and prints a short summary: the gripper signal and
threshold used, and how many segments the episodes got.
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path
from typing import Any

import numpy as np

from sieve.cli._common import (
    add_dataset_arg,
    add_episode_args,
    add_segmentation_args,
    dataset_path,
    open_restricted,
    segmentation_config,
    write_skipped,
)

__all__ = ["register", "run"]

SEGMENTS_FILE = "segments.parquet"


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "segment",
        help="split episodes at gripper open/close flips; write segments.parquet",
        description=(
            "Split every episode of a LeRobot dataset at end-effector (gripper) state flips. "
            "A flip is a boundary only if the new state holds for --min-hold frames."
        ),
    )
    add_dataset_arg(p)
    p.add_argument("--out", required=True, type=Path, help="output directory")
    add_segmentation_args(p)
    add_episode_args(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _histogram(counts: np.ndarray, width: int = 40) -> list[str]:
    values, freq = np.unique(counts, return_counts=True)
    if len(values) > 12:
        edges = np.unique(np.linspace(counts.min(), counts.max() + 1, 11).astype(np.int64))
        freq, _ = np.histogram(counts, bins=edges)
        labels = [
            f"{lo}" if hi - lo == 1 else f"{lo}-{hi - 1}" for lo, hi in itertools.pairwise(edges)
        ]
    else:
        labels = [str(v) for v in values]
    top = max(int(freq.max()), 1)
    pad = max(len(s) for s in labels)
    return [
        f"  {label:>{pad}} | {int(f):>6} {'#' * max(1 if f else 0, round(width * f / top))}"
        for label, f in zip(labels, freq, strict=True)
    ]


def _threshold_lines(info: dict[str, Any]) -> list[str]:
    """One line per end-effector signal: its threshold, and which side of it is closed."""
    from sieve.stages.segmentation import closed_side_text

    signals = info["signals"]
    lines = []
    for i, item in enumerate(signals):
        if info.get("threshold_source") == "midpoint":
            lo, hi = item["signal_range"]
            how = f"midpoint of the signal range [{lo:.6g}, {hi:.6g}]"
        else:
            how = "given"
        name = f"{item['spec']}: " if len(signals) > 1 else ""
        side = closed_side_text(item["threshold"], item["closed"] == "below", item["polarity"])
        lines.append(
            f"{'threshold:' if i == 0 else '':<10} {name}{item['threshold']:.6g} ({how}); {side}"
        )
    return lines


def run(args: argparse.Namespace) -> int:
    from sieve.cli._common import SKIPPED_FILE
    from sieve.io.output_guard import check_run_output, finish_run_dir, prepare_run_dir
    from sieve.stages.segmentation import (
        segment_dataset,
        segmentation_info,
        write_segments,
    )

    config = segmentation_config(args)
    source = dataset_path(args.dataset, allow_download=args.allow_download)
    writes = [SEGMENTS_FILE, SKIPPED_FILE]
    check_run_output(args.out, command="segment", inputs=[source], writes=writes)
    progress: Any = None
    if not args.no_progress:
        from functools import partial

        from sieve.cli._term import progress_bar

        progress = partial(progress_bar, leave=False, dynamic_ncols=True)
    reader = open_restricted(source, args, progress=progress)
    table = segment_dataset(reader, config, progress=progress)
    run_dir = prepare_run_dir(args.out, "segment", writes)
    out = write_segments(table, run_dir.path / SEGMENTS_FILE)
    skipped_file = write_skipped(Path(args.out), reader)
    finish_run_dir(run_dir)

    info = segmentation_info(table)
    ep = table.column("episode_index").to_numpy()
    _, counts = np.unique(ep, return_counts=True)
    lines = [
        f"dataset:   {reader.root} ({reader.version}, {reader.num_episodes} episodes, "
        f"{reader.num_frames} frames, {reader.fps:g} fps)",
        f"gripper:   {info['reason']}",
        *_threshold_lines(info),
        f"min hold:  {config.min_hold} frames",
        f"segments:  {table.num_rows} over {len(counts)} episodes "
        f"({table.num_rows / max(len(counts), 1):.2f} per episode, "
        f"min {int(counts.min())}, max {int(counts.max())})",
        "segments per episode | episodes:",
        *_histogram(counts),
    ]
    if int(counts.max()) == 1:
        lines.append(
            "warning:   no episode was split; check --gripper / --gripper-threshold "
            "(`sieve inspect` lists the columns)"
        )
    if skipped_file is not None:
        lines.append(
            f"skipped:   {len(reader.skipped_bad)} unusable episode(s), listed in {skipped_file}"
        )
    lines.append(f"wrote {out}")
    print("\n".join(lines))
    return 0

"""`sieve inspect [DATASET] [--json]`: what a LeRobot dataset holds.

Prints the format version, fps, robot type, episode and frame counts, episode lengths,
tasks, cameras and every feature with its dtype and shape. ``--json`` prints the same as
one JSON object (the reader's ``summary()``).
"""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING, Any

from sieve._text import printable
from sieve.cli._common import add_dataset_arg, dataset_path

if TYPE_CHECKING:
    from sieve.io.protocol import DatasetReader

__all__ = ["format_summary", "register", "run"]


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "inspect",
        help="summarise a LeRobot dataset (version, fps, episodes, tasks, cameras, features)",
        description="Summarise a LeRobot dataset (v2.0, v2.1 or v3.0) without loading its data.",
    )
    add_dataset_arg(p)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(func=run)


def _shape(shape: list[int]) -> str:
    return "(" + ", ".join(str(d) for d in shape) + ("," if len(shape) == 1 else "") + ")"


def _one(value: object) -> str:
    """A value from the dataset as one printable line (no newline, no control codes)."""
    return printable(value, newlines=False)


def format_summary(summary: dict[str, Any]) -> str:
    """The human-readable table `sieve inspect` prints; every string taken from the dataset
    has its control characters (and newlines) escaped, so each row stays one line."""
    lengths = summary["episode_length"]
    lines = [
        f"dataset      {_one(summary['root'])}",
        f"version      {_one(summary['version'])}",
        f"fps          {summary['fps']:g}",
        f"robot_type   {_one(summary['robot_type'] or '-')}",
        f"episodes     {summary['episodes']}",
        f"frames       {summary['frames']}"
        f"  (episode length min {lengths['min']} / mean {lengths['mean']:.1f}"
        f" / max {lengths['max']})",
        f"cameras      {_one(', '.join(summary['cameras']) or '-')}",
        f"tasks        {len(summary['tasks'])}",
    ]
    for i, task in enumerate(summary["tasks"][:20]):
        lines.append(f"  [{i}] {_one(task)}")
    if len(summary["tasks"]) > 20:
        lines.append(f"  ... {len(summary['tasks']) - 20} more")
    feats = [(_one(name), f) for name, f in summary["features"].items()]
    width = max(len(k) for k, _ in feats) if feats else 10
    lines.append("features")
    lines.append(f"  {'name'.ljust(width)}  {'dtype':8}  {'shape':14}  names")
    for name, f in feats:
        names = f.get("names")
        if isinstance(names, dict):
            names = next(iter(names.values()), None)
        if isinstance(names, list):
            text = ", ".join(_one(n) for n in names[:8]) + (", ..." if len(names) > 8 else "")
        else:
            text = "-"
        dtype = _one(f["dtype"])
        lines.append(f"  {name.ljust(width)}  {dtype:8}  {_shape(f['shape']):14}  {text}")
    videos = summary.get("video_problems")
    if videos is not None:
        lines.append(f"videos       {_one(_videos_line(videos))}")
    lines.append(f"fingerprint  {summary['fingerprint']}")
    return "\n".join(lines)


#: video headers `sieve inspect` reads at most (the other files are only checked to exist)
INSPECT_VIDEO_HEADERS = 256


def _videos_line(videos: dict[str, Any]) -> str:
    """The ``videos`` row: ok, or the count of problems and the first few."""
    if not videos["count"]:
        if videos["files"] <= INSPECT_VIDEO_HEADERS:
            return f"ok ({videos['files']} files, every header read)"
        return (
            f"ok ({videos['files']} files exist; the headers of the first"
            f" {INSPECT_VIDEO_HEADERS} read)"
        )
    first = "; ".join(
        f"episode {p['episode']} {p['camera']}: {p['detail']}" for p in videos["first"]
    )
    more = f"; and {videos['count'] - len(videos['first'])} more" if videos["count"] > 3 else ""
    return (
        f"{videos['episodes']} episode(s) with video problems ({videos['count']} videos):"
        f" {first}{more}; sieve export takes --skip-missing-video or --no-video"
    )


def _video_problems(reader: DatasetReader) -> dict[str, Any] | None:
    """The video problems of every episode (missing files; headers of the first files)."""
    from sieve.io.lerobot.video_check import probe_videos

    if reader.frames_are_images or not reader.cameras:
        return None
    problems = probe_videos(
        reader, reader.episode_indices.tolist(), max_files=INSPECT_VIDEO_HEADERS
    )
    files = {reader.episode(e).videos[c].path for e in reader.episode_indices.tolist()
             for c in reader.cameras if c in reader.episode(e).videos}  # fmt: skip
    return {
        "count": len(problems),
        "episodes": len({p.episode for p in problems}),
        "files": len(files),
        "first": [
            {"episode": p.episode, "camera": p.camera, "kind": p.kind, "detail": p.detail}
            for p in problems[:3]
        ],
        "missing_episodes": sorted({p.episode for p in problems if p.kind == "missing"}),
    }


def run(args: argparse.Namespace) -> int:
    from sieve.io.dispatch import open_dataset

    source = dataset_path(args.dataset, allow_download=args.allow_download)
    with open_dataset(source, split=args.split, fps=args.fps) as reader:
        summary = reader.summary()
        videos = _video_problems(reader)
        if videos is not None:
            summary["video_problems"] = videos
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(format_summary(summary))
    return 0

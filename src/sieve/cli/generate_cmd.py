"""`sieve generate metaworld --out DIR`: roll out Meta-World's scripted experts with a
controlled quality mix and write a LeRobot v3.0 dataset.

The hidden quality labels land in ``DIR/meta/sieve_labels.parquet`` (read only by the
benchmark, never by a selector). Needs ``pip install 'sieve-vla[sim]'``.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from pathlib import Path
from typing import Any

from sieve.errors import ConfigError

__all__ = ["register", "run"]


def _parse_counts(text: str, tasks: list[str]) -> int | dict[str, int]:
    """``"12"`` or ``"pick-place-v3=30,assembly-v3=5"`` (tasks not named get the default)."""
    if "=" not in text:
        try:
            return int(text)
        except ValueError:
            raise ConfigError(f"--episodes-per-task {text!r} is not an integer") from None
    out: dict[str, int] = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        name, _, value = part.partition("=")
        try:
            out[name.strip()] = int(value)
        except ValueError:
            raise ConfigError(f"--episodes-per-task entry {part!r}: not an integer") from None
    unknown = sorted(set(out) - set(tasks))
    if unknown:
        raise ConfigError(f"--episodes-per-task names task(s) {unknown} not in --tasks {tasks}")
    missing = [t for t in tasks if t not in out]
    if missing:
        raise ConfigError(f"--episodes-per-task gives no count for {missing}")
    return out


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "generate",
        help="make a demonstration dataset in a simulator (Meta-World) with a quality mix",
        description=(
            "Roll out scripted experts with a controlled mix of demonstration quality and "
            "write a LeRobot v3.0 dataset; the hidden labels go to meta/sieve_labels.parquet."
        ),
    )
    gsub = p.add_subparsers(dest="simulator", metavar="SIMULATOR", required=True)
    m = gsub.add_parser("metaworld", help="Meta-World (MuJoCo) grasp/release tasks")
    m.add_argument("--out", type=Path, default=None, help="dataset directory to create")
    m.add_argument(
        "--tasks",
        nargs="+",
        default=None,
        metavar="TASK",
        help="Meta-World v3 task names (default: pick-place-v3, assembly-v3, bin-picking-v3,"
        " peg-insert-side-v3, stick-pull-v3); --list-tasks shows all",
    )
    m.add_argument(
        "--episodes-per-task",
        default="10",
        metavar="N|TASK=N,...",
        help="episodes per task: one count, or per task for an imbalanced pool (default 10)",
    )
    m.add_argument(
        "--mix",
        default="clean=1",
        metavar="LABEL=FRAC,...",
        help="quality mix, e.g. clean=0.5,noisy=0.2,slow=0.1,hesitant=0.1,near-duplicate=0.1; "
        "labels: clean noisy slow hesitant near-duplicate failed gripper-flip wrong-order",
    )
    m.add_argument(
        "--noise-sigma", type=float, default=0.3, help="std of the noisy label's xyz noise"
    )
    m.add_argument("--seed", type=int, default=0, help="seed of layouts and corruptions")
    m.add_argument("--image-size", type=int, default=64, help="camera resolution in pixels")
    m.add_argument("--camera", default="corner", help="Meta-World camera (default corner)")
    m.add_argument(
        "--max-steps", type=int, default=400, help="episode length cap in steps (80 steps/s)"
    )
    m.add_argument("--crf", type=int, default=23, help="H.264 quality (lower = larger files)")
    m.add_argument(
        "--any-layout",
        action="store_true",
        help="keep layouts the clean expert cannot solve (default: redraw up to 8 times, so "
        "only the corruptions make episodes fail)",
    )
    m.add_argument(
        "--workers", type=int, default=1, help="roll out in N processes (same output for any N)"
    )
    m.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    m.add_argument("--list-tasks", action="store_true", help="list the available tasks and exit")
    m.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sieve.cli._term import progress_bar
    from sieve.sim.generate import generate_metaworld_dataset, labels_path
    from sieve.sim.metaworld_env import TASKS, available_tasks
    from sieve.sim.quality import QualityMix, parse_mix

    if args.list_tasks:
        print("\n".join(available_tasks()))
        return 0
    if args.out is None:
        raise ConfigError("--out DIR is required (the dataset directory to create)")
    from sieve.io.output_guard import check_dataset_output

    args.out = check_dataset_output(args.out, overwrite=args.overwrite)  # a link: its target
    tasks = list(args.tasks) if args.tasks else list(TASKS)
    counts = _parse_counts(args.episodes_per_task, tasks)
    mix = QualityMix(fractions=parse_mix(args.mix), noise_sigma=args.noise_sigma)
    total = counts * len(tasks) if isinstance(counts, int) else sum(counts.values())
    stats: Counter[str] = Counter()
    frames = 0

    with progress_bar(total=total, unit="ep", desc="generate") as bar:

        def progress(info: dict[str, Any]) -> None:
            nonlocal frames
            frames += int(info["length"])
            stats[str(info["quality"])] += 1
            stats["success"] += int(bool(info["success"]))
            bar.set_postfix(task=info["task"], frames=frames)
            bar.update(1)

        t0 = time.perf_counter()
        root = generate_metaworld_dataset(
            args.out,
            tasks=tasks,
            episodes_per_task=counts,
            mix=mix,
            seed=args.seed,
            image_size=args.image_size,
            camera=args.camera,
            max_steps=args.max_steps,
            crf=args.crf,
            solvable_layouts=not args.any_layout,
            workers=args.workers,
            overwrite=args.overwrite,
            progress=progress,
        )
        wall = time.perf_counter() - t0
    labels = ", ".join(f"{k}={v}" for k, v in sorted(stats.items()) if k != "success")
    print(f"wrote {root}: {total} episodes, {frames} frames over {len(tasks)} task(s)")
    print(f"quality: {labels}; successful: {stats['success']}/{total}")
    print(f"hidden labels: {labels_path(root)} (evaluation only; selectors never read it)")
    print(f"time: {wall:.1f} s ({frames / max(wall, 1e-9):.0f} frames/s incl. render + encode)")
    return 0

"""`sieve bench metaworld`: the downstream selection benchmark on Meta-World."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sieve.bench.config import BUILTIN_CONFIGS, load_bench_config


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = sub.add_parser(
        "bench",
        help="downstream benchmarks (train policies on each selection, measure success)",
        description="Run a downstream selection benchmark; results, composition and plots "
        "are written to --out, and every stage is cached there so reruns are cheap.",
    )
    bench_sub = parser.add_subparsers(dest="suite", metavar="SUITE", required=True)
    mw = bench_sub.add_parser("metaworld", help="Meta-World behaviour-cloning benchmark")
    mw.add_argument(
        "--config",
        default="quick",
        help=f"a TOML config path or a built-in name ({', '.join(BUILTIN_CONFIGS)}); default quick",
    )
    mw.add_argument("--out", required=True, type=Path, help="output directory (cached stages)")
    mw.add_argument(
        "--schedule",
        choices=["proportional", "fixed"],
        default=None,
        help="override the config's training schedule: proportional (steps x budget, the"
        " paper's protocol) or fixed (every subset trains the same steps)",
    )
    mw.add_argument(
        "--ablations",
        action="store_true",
        help="also run the config's ablations (the first sieve-plus, each part of sieve-plus"
        " alone); the scenario suite's time budget does not include them",
    )
    mw.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from sieve.bench.runner import run_benchmark
    from sieve.io.output_guard import check_run_output, finish_run_dir, prepare_run_dir

    config = load_bench_config(args.config)
    if args.ablations:
        config = replace(config, selection=config.selection.with_ablations())
    if args.schedule is not None and args.schedule != config.training.schedule:
        config = replace(
            config,
            name=f"{config.name} ({args.schedule} steps)",
            training=replace(config.training, schedule=args.schedule),
        )
    writes = [
        "results.json",
        "results.md",
        "composition.md",
        "config.json",
        "success_by_method.png",
        "success_by_task.png",
        "pool",
        "selections",
        "policies",
        "evals",
    ]
    check_run_output(args.out, command="bench", input_files=[args.config], writes=writes)
    run_dir = prepare_run_dir(args.out, "bench", writes)

    def say(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    result = run_benchmark(config, args.out, progress=say)
    finish_run_dir(run_dir)
    print(result.table_markdown)
    print(f"\nwall time {result.wall_seconds:.0f} s; tables and plots in {args.out}")
    return 0

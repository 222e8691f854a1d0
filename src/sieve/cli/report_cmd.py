"""`sieve report DIR`: write DIR/report.html for a `sieve select --out DIR` run."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "report",
        help="write an HTML report (figures, primitive gallery, episode table) of a selection run",
        description=(
            "Write RUN_DIR/report.html: one self-contained page (no network) with the run "
            "summary, the K-search curve, the composition-pattern distribution before and "
            "after selection, primitive/transition coverage, a gallery of frames per "
            "primitive and a searchable per-episode table."
        ),
    )
    p.add_argument(
        "run_dir",
        type=Path,
        metavar="RUN_DIR",
        help="the --out DIR of `sieve select` (of one dataset, or of a mixture: its"
        " per-dataset table and coverage across datasets)",
    )
    p.add_argument(
        "--dataset",
        default=None,
        help="dataset for the gallery frames: a directory or a repo id in the local Hugging Face"
        " cache (default: the one named in selection.json)",
    )
    p.add_argument(
        "--out", type=Path, default=None, help="HTML file to write (default RUN_DIR/report.html)"
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing --out file (only a report SIEVE wrote)",
    )
    p.add_argument("--camera", default=None, help="camera key for the gallery (default: the first)")
    p.add_argument(
        "--examples", type=int, default=3, help="member segments shown per primitive (default 3)"
    )
    p.add_argument(
        "--thumb-width",
        type=int,
        default=160,
        help="width of each gallery frame in px (default 160)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--check",
        action="store_true",
        help="open the written report in headless Chromium and fail on console errors",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sieve.cli._term import progress_bar
    from sieve.io.output_guard import (
        check_file_output,
        is_sieve_output,
        lock_run_dir,
        unlock_run_dir,
    )
    from sieve.io.selection_files import (
        EPISODES_FILE,
        SEGMENTS_FILE,
        SELECTION_FILE,
        read_selection,
    )
    from sieve.report import REPORT_SIGNATURE, ReportConfig, write_report

    if not Path(args.run_dir).is_dir():
        from sieve.errors import ConfigError

        raise ConfigError(
            f"run directory {args.run_dir} does not exist; pass the --out DIR of `sieve select`"
        )
    from sieve.io.mixture_files import MIXTURE_FILE

    run_dir = Path(args.run_dir)
    if (run_dir / MIXTURE_FILE).is_file() and not (run_dir / SELECTION_FILE).is_file():
        return _mixture_report(args, run_dir)
    from sieve.cli._common import dataset_path

    given = dataset_path(args.dataset) if args.dataset is not None else None
    dataset = given
    if dataset is None:
        recorded = read_selection(args.run_dir).get("dataset")
        if isinstance(recorded, dict) and recorded.get("path"):
            dataset = Path(recorded["path"])
    target = check_file_output(
        args.out if args.out is not None else run_dir / "report.html",
        inputs=[dataset],
        input_files=[run_dir / SELECTION_FILE, run_dir / EPISODES_FILE, run_dir / SEGMENTS_FILE],
        overwrite=args.overwrite,
        signature=REPORT_SIGNATURE,
    )
    if args.out is not None:
        args.out = target  # a symlink is followed: its target is replaced, the link stays
    elif is_sieve_output(run_dir):  # its own report: not while a rerun replaces the run
        lock_run_dir(run_dir, "report", flag="RUN_DIR")
    config = ReportConfig(
        camera=args.camera, examples_per_primitive=args.examples, thumb_width=args.thumb_width
    )
    bar: Any = None

    def progress(done: int, total: int) -> None:
        nonlocal bar
        if args.no_progress:
            return
        if bar is None:
            bar = progress_bar(total=total, desc="gallery frames", unit="episode", leave=False)
        bar.update(done - bar.n)

    try:
        path = write_report(
            args.run_dir, dataset=given, out=args.out, config=config, progress=progress
        )
    finally:
        if bar is not None:
            bar.close()
        if args.out is None:
            unlock_run_dir(run_dir)
    size = path.stat().st_size / 1e6
    print(f"wrote {path} ({size:.1f} MB)")
    if args.check:
        return _check(path)
    return 0


def _mixture_report(args: argparse.Namespace, run_dir: Path) -> int:
    """The report of a mixture folder (``sieve select A B ...``): its per-dataset table
    and cross-dataset coverage (:mod:`sieve.report.mixture`); each dataset's own report
    is ``sieve report RUN_DIR/NAME``."""
    from sieve.errors import ConfigError
    from sieve.io.mixture_files import MIXTURE_FILE
    from sieve.io.output_guard import check_file_output, lock_run_dir, unlock_run_dir
    from sieve.report import REPORT_SIGNATURE
    from sieve.report.mixture import REPORT_FILE, write_mixture_report

    if args.dataset is not None or args.camera is not None:
        raise ConfigError(
            f"{run_dir} is a mixture's folder: its report has no gallery, so --dataset and"
            f" --camera do not apply; give a dataset's folder (sieve report {run_dir}/NAME)"
        )
    target = check_file_output(
        args.out if args.out is not None else run_dir / REPORT_FILE,
        inputs=[],
        input_files=[run_dir / MIXTURE_FILE],
        overwrite=args.overwrite,
        signature=REPORT_SIGNATURE,
    )
    if args.out is None:
        lock_run_dir(run_dir, "report", flag="RUN_DIR")
    try:
        path = write_mixture_report(run_dir, out=target if args.out is not None else None)
    finally:
        if args.out is None:
            unlock_run_dir(run_dir)
    print(f"wrote {path} ({path.stat().st_size / 1e3:.1f} kB)")
    return 0


def _check(path: Path) -> int:
    from sieve.report.browser import ChromiumPage

    with ChromiumPage(width=1400, height=1000) as page:
        seconds = page.navigate(path.resolve().as_uri())
        result = page.evaluate("window.sieveReport.ready", timeout=120)
        errors = page.errors()
    print(f"opened in headless Chromium: load event after {seconds:.2f} s")
    print(json.dumps(result, indent=2))
    if errors:
        for msg in errors:
            print(f"console error: {msg.text}", file=sys.stderr)
        return 1
    return 0

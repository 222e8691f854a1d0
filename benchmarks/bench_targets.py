"""The speed targets of `sieve select DATASET` with default flags, beside an older tree.

Runs ``sieve select DATASET --budget 0.5 --method M --out DIR --no-progress`` (nothing
else: default K search, encoder, PCA; ``M`` is ``sieve``, the paper's method and 0.3's
default, or ``sieve-plus``, 0.4's default) in a fresh interpreter per run, on the synthetic
numeric datasets of ``bench_select_dataset.py`` (50 frames an episode, an 8-dim state and
a 7-dim action whose gripper closes over the middle third: 3 segments an episode; task
ids = episodes / 3.3), and, with ``--old-src``, the same command with an older checkout's
``src`` first on the import path, one after the other on the same dataset. Prints one
markdown row per run: wall seconds, CPU seconds (user + system of the run's process: on a
shared machine the wall time grows with the load, the CPU time much less), peak resident
memory, and whether the target holds on either clock. The load average is printed before
every row.

Targets (numeric LeRobot v3.0 in both row-group layouts unless said otherwise):

    encoder  the proprio encoder alone (fit + encode, one-group layout) at 1,000,000
             episodes: >= 3M frames/s of its thread's CPU time (reading threads apart)
    100k   100,000 episodes, paper method                 < 15 s
    1m     1,000,000 episodes, paper method               < 60 s and < 4 GB peak
    plus   sieve-plus at 1,000,000 (303K task ids)        <= 1.3x the paper method's run
    v21    LeRobot v2.1 (a file per episode), 20,000      < 20 s

    python benchmarks/bench_targets.py --old-src OLD_CHECKOUT/src --keep DATA_DIR
    python benchmarks/bench_targets.py --targets 100k v21 --layouts one-group

The runs of "this tree" import ``sieve`` as the interpreter finds it (``PYTHONPATH=src``
for a checkout's own); ``--old-label`` names the older tree in the header (default "0.3
tree"). ``--old-timeout`` stops an old-tree run that takes longer (its row then gives the CPU
seconds it had used); the datasets are written once into ``--keep`` and reused later.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_select_dataset import _RUN, write_dataset

_LENGTH = 50
_TARGETS = ("encoder", "100k", "1m", "plus", "v21")

# The proprio encoder alone (fit, then encoding every episode) on a segmented dataset:
# seconds of the main thread's CPU (the reading threads excluded) and wall seconds. Runs
# on 0.3's tree too (encode_episodes, one episode at a time, where encode_blocks is absent).
_ENCODER = r"""
import json, sys, time
root, out = sys.argv[1:3]
from sieve.io.dispatch import open_dataset
from sieve.stages.segmentation import segment_dataset
from sieve.encoders.proprio import ProprioEncoder
try:
    from sieve.encoders.spans import spans_by_episode
except ImportError:  # 0.3
    from sieve.encoders.embed import spans_by_episode
reader = open_dataset(root)
segments = segment_dataset(reader)
w0, t0 = time.perf_counter(), time.thread_time()
spans = spans_by_episode(segments)
encoder = ProprioEncoder().fit(reader, spans)
rows = 0
if hasattr(encoder, "encode_blocks"):
    for _, _, values in encoder.encode_blocks(reader, spans, list(spans)):
        rows += len(values)
else:
    for _, values in encoder.encode_episodes(reader, spans, list(spans)):
        rows += len(values)
json.dump({"cpu_s": time.thread_time() - t0, "wall_s": time.perf_counter() - w0, "rows": rows,
           "frames": int(segments.column("end_frame").to_numpy().sum()
                         - segments.column("start_frame").to_numpy().sum())}, open(out, "w"))
"""


def run_cli(root: Path, method: str, src: Path | None, threads: int, timeout: float | None) -> dict:
    """One ``sieve select`` run in a fresh interpreter: its result (wall_s, peak_gb,
    selected, timings) with cpu_s added; ``{"stopped": True, "cpu_s": ...}`` (the CPU
    seconds it had used) when it ran past ``timeout``."""
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
        out = Path(f.name)
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = str(threads)
    if src is not None:
        env["PYTHONPATH"] = str(src)
    argv = [sys.executable, "-c", _RUN, str(root), method, str(out), "cli", "", ""]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    try:
        subprocess.run(argv, check=True, env=env, timeout=timeout)
    except subprocess.TimeoutExpired:  # killed and waited for: its CPU time is counted
        out.unlink(missing_ok=True)
        result: dict = {"stopped": True}
    else:
        result = json.loads(out.read_text())
        out.unlink()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    result["cpu_s"] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return result


def run_encoder(root: Path, src: Path | None) -> dict:
    """The proprio encoder alone on ``root`` (one thread), in a fresh interpreter."""
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
        out = Path(f.name)
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    if src is not None:
        env["PYTHONPATH"] = str(src)
    subprocess.run([sys.executable, "-c", _ENCODER, str(root), str(out)], check=True, env=env)
    result = json.loads(out.read_text())
    out.unlink()
    return result


def _encoder_row(base: Path, old_src: Path | None, scale: float) -> None:
    """The encoder target: >= 3M frames/s of one thread at 1M episodes (one-group)."""
    n = max(10, int(1_000_000 * scale))
    root = _dataset(base, n, "one-group")
    new = run_encoder(root, None)
    rate = new["frames"] / new["cpu_s"] / 1e6
    cells = f"{new['wall_s']:.1f} | {new['cpu_s']:.1f} | -"
    old_cells = "- | - | -"
    if old_src is not None:
        old = run_encoder(root, old_src)
        old_rate = old["frames"] / old["cpu_s"] / 1e6
        old_cells = f"{old['wall_s']:.1f} | {old['cpu_s']:.1f} ({old_rate:.2f}M frames/s) | -"
    print(
        f"| encoder | {n:,} eps, one-group | proprio fit + encode | {cells} | {old_cells} |"
        f" >= 3M frames/s of one thread: {rate:.2f}M ({_yes(rate >= 3)}) |",
        flush=True,
    )


def _dataset(base: Path, episodes: int, layout: str) -> Path:
    root = base / f"ds-{episodes}-{layout}"
    if not root.exists():
        t0 = time.perf_counter()
        write_dataset(root, episodes, _LENGTH, layout, max(1, int(episodes / 3.3)))
        print(f"<!-- wrote {root.name} in {time.perf_counter() - t0:.0f} s -->", flush=True)
    return root


def _cell(result: dict | None, timeout: float | None) -> str:
    if result is None:
        return "- | - | -"
    if result.get("stopped"):
        return f"> {timeout:.0f} (stopped) | > {result['cpu_s']:.1f} | -"
    return f"{result['wall_s']:.1f} | {result['cpu_s']:.1f} | {result['peak_gb']:.2f}"


def _plan(targets: list[str], layouts: list[str], scale: float) -> list[tuple[str, int, str, str]]:
    """(target, episodes, layout, method) of every run, the paper method's 1M run before
    the sieve-plus run it is compared with; ``scale`` shrinks the sizes (a smoke run)."""
    n100k, n1m, n20k = (max(10, int(n * scale)) for n in (100_000, 1_000_000, 20_000))
    plan = []
    if "100k" in targets:
        plan += [("100k", n100k, layout, "sieve") for layout in layouts]
    for layout in layouts:
        if "1m" in targets or "plus" in targets:
            plan.append(("1m", n1m, layout, "sieve"))
        if "plus" in targets:
            plan.append(("plus", n1m, layout, "sieve-plus"))
    if "v21" in targets:
        plan.append(("v21", n20k, "v2.1", "sieve"))
    return plan


def _verdict(target: str, result: dict, paper: dict | None) -> str:
    if result.get("stopped"):
        return "-"
    wall, cpu, peak = result["wall_s"], result["cpu_s"], result["peak_gb"]
    limit = {"100k": 15.0, "1m": 60.0, "v21": 20.0}.get(target)
    if limit is not None:  # the CPU time says what an idle machine would show
        text = f"< {limit:.0f} s: wall {_yes(wall < limit)}, CPU {_yes(cpu < limit)}"
        return text + (f"; < 4 GB: {_yes(peak < 4)}" if target == "1m" else "")
    if paper is None:
        return "no paper-method run to compare"
    ratio, cpu_ratio = wall / paper["wall_s"], result["cpu_s"] / paper["cpu_s"]
    return (
        f"<= 1.3x the paper method: {ratio:.2f}x wall ({_yes(ratio <= 1.3)}),"
        f" {cpu_ratio:.2f}x CPU ({_yes(cpu_ratio <= 1.3)})"
    )


def _yes(ok: bool) -> str:
    return "yes" if ok else "no"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--targets", nargs="+", choices=_TARGETS, default=list(_TARGETS))
    p.add_argument("--layouts", nargs="+", default=["one-group", "per-episode"])
    p.add_argument("--old-src", type=Path, default=None, help="an older checkout's src")
    p.add_argument(
        "--old-label", default="0.3 tree", help="what the older checkout is, for the header"
    )
    p.add_argument("--old-timeout", type=float, default=600.0, help="seconds (default 600)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--keep", type=Path, default=None, help="write the datasets here and keep them")
    p.add_argument("--scale", type=float, default=1.0, help="shrink every size (0.01: a smoke run)")
    args = p.parse_args()
    print(
        f"| target | dataset | method | wall s | CPU s | peak GB | {args.old_label} wall s |"
        " CPU s | peak GB | target holds (this tree) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    papers: dict[str, dict | None] = {}
    with tempfile.TemporaryDirectory() as tmp:
        base = args.keep or Path(tmp)
        if "encoder" in args.targets:
            _encoder_row(base, args.old_src, args.scale)
        for target, episodes, layout, method in _plan(args.targets, args.layouts, args.scale):
            root = _dataset(base, episodes, layout)
            load = " ".join(f"{v:.1f}" for v in os.getloadavg())
            print(f"<!-- load average before the next row: {load} -->", flush=True)
            new = run_cli(root, method, None, args.threads, None)
            old = None
            if args.old_src is not None:
                old = run_cli(root, method, args.old_src, args.threads, args.old_timeout)
            if target == "1m":
                papers[layout] = new
            verdict = _verdict(target, new, papers.get(layout))
            old_cells = _cell(old, args.old_timeout) if args.old_src else "- | - | -"
            print(
                f"| {target} | {episodes:,} eps, {layout} | {method} | {_cell(new, None)} |"
                f" {old_cells} | {verdict} |",
                flush=True,
            )
            print(f"<!-- stages (s): {json.dumps(new['timings'])} -->", flush=True)
            if old is not None and not old.get("stopped"):
                same = old["selected"] == new["selected"]
                print(
                    f"<!-- {args.old_label} stages (s): {json.dumps(old['timings'])};"
                    f" same selection: {same} -->",
                    flush=True,
                )


if __name__ == "__main__":
    main()

"""One mixture of many datasets against one dataset of the same size, in the same run.

Issue 40, item 5: 20 datasets totalling N episodes of 50 frames (mixed layouts: LeRobot
v3.0 and v2.1; two robots: an 8-dim state and 7-dim action, and a 14-dim state and
10-dim action, the last action dimension the gripper) selected in one ``sieve select
D1 ... D20`` run, against ``sieve select BIG`` on one v3.0 dataset of N episodes. Both with
``--method sieve-plus --budget 0.3``, each in a fresh process (its own peak memory), on the
same machine, one after the other; the script prints both and their ratio (the target:
mixture within 1.5x the single dataset's time, under 8 GB). Wall and CPU seconds (user +
system of the whole process, every thread, and of its worker processes with ``--jobs``) are
printed, with the load average before and
after each run: on a shared machine the wall time follows the load, the CPU time hardly.
The seconds of every stage are summed over the mixture's datasets (their ``timings.json``)
beside the single dataset's, so the table shows where the mixture spends more.

    python benchmarks/bench_mixture_scale.py --episodes 20000          # a small run
    python benchmarks/bench_mixture_scale.py --episodes 1000000 --datasets 20
    python benchmarks/bench_mixture_scale.py --episodes 10000 --split exposure
    python benchmarks/bench_mixture_scale.py --episodes 100000 --all-v30   # no v2.1 dataset
    python benchmarks/bench_mixture_scale.py --episodes 10000 --method-opt k_search=bounded
    python benchmarks/bench_mixture_scale.py --episodes 100000 --proprio-features pose
    python benchmarks/bench_mixture_scale.py --episodes 1000000 --all-v30 --jobs 2

The datasets are written with pyarrow directly (``bench_select_dataset.write_dataset``)
into a temporary folder (``--keep DIR`` keeps them there, and reuses them on a rerun).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench_select_dataset import write_dataset

#: The two robots of the mixture: (state dims, action dims, robot type).
ROBOTS = ((8, 7, "arm-8"), (14, 10, "bimanual-14"))

_RUN = r"""
import json, os, resource, sys, time
t0 = time.perf_counter()
load0 = os.getloadavg()[0]
from sieve.cli import main
out, *argv = sys.argv[1:]
code = main(argv)
assert code == 0, code
use = resource.getrusage(resource.RUSAGE_SELF)
kids = resource.getrusage(resource.RUSAGE_CHILDREN)  # --jobs: the worker processes
json.dump({"wall_s": time.perf_counter() - t0,
           "cpu_s": use.ru_utime + use.ru_stime + kids.ru_utime + kids.ru_stime,
           "peak_gb": use.ru_maxrss / 2**20, "worker_peak_gb": kids.ru_maxrss / 2**20,
           "load": [load0, os.getloadavg()[0]]},
          open(out, "w"))
"""


def _split(total: int, parts: int) -> list[int]:
    """``total`` episodes over ``parts`` datasets of unequal sizes (1, 2, ..., parts)."""
    weights = list(range(1, parts + 1))
    sizes = [total * w // sum(weights) for w in weights]
    sizes[-1] += total - sum(sizes)
    return sizes


def write_mixture(
    root: Path, total: int, parts: int, length: int, *, v21: bool = True
) -> list[Path]:
    """``parts`` datasets totalling ``total`` episodes: every fourth one v2.1 (none without
    ``v21``), every other one the second robot."""
    paths = []
    for i, n in enumerate(_split(total, parts)):
        state, action, robot = ROBOTS[i % 2]
        layout = "v2.1" if v21 and i % 4 == 3 else "one-group"
        path = root / f"part-{i:02d}-{robot}-{'v21' if layout == 'v2.1' else 'v30'}"
        if not (path / "meta" / "info.json").is_file():
            write_dataset(path, n, length, layout, tasks=4, state_dim=state, action_dim=action,
                          seed=i, robot_type=robot)  # fmt: skip
        paths.append(path)
    return paths


def run(argv: list[str], threads: int) -> dict:
    """``sieve ARGV`` in a fresh interpreter: its wall time and peak resident memory."""
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
        out = Path(f.name)
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = str(threads)
    # the summaries `sieve select` prints go to a log beside the runs, not to this table
    log = Path(argv[argv.index("--out") + 1]).with_suffix(".log")
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as f:
        subprocess.run([sys.executable, "-c", _RUN, str(out), *argv], check=True, env=env,
                       stdout=f, stderr=subprocess.STDOUT)  # fmt: skip
    result = json.loads(out.read_text())
    out.unlink()
    return result


def stage_seconds(folder: Path) -> dict[str, float]:
    """The stage seconds of a run folder (``timings.json``), or summed over the dataset
    folders of a mixture's (top-level stages only)."""
    files = (
        [folder / "timings.json"]
        if (folder / "timings.json").is_file()
        else sorted(folder.glob("*/timings.json"))
    )
    out: dict[str, float] = {}
    for f in files:
        for k, v in json.loads(f.read_text()).items():
            if "." not in k and isinstance(v, int | float):
                out[k] = out.get(k, 0.0) + float(v)
    return out


def _peak_gb(r: dict, jobs: int) -> float:
    """The run's peak, bounded above with ``--jobs`` by the parent's plus ``jobs`` times
    the largest worker's (workers that ran at once each held at most that)."""
    return float(r["peak_gb"] + (jobs * r.get("worker_peak_gb", 0.0) if jobs > 1 else 0.0))


def _row(name: str, r: dict, kept: int, jobs: int = 1) -> str:
    peak = f"{_peak_gb(r, jobs):.2f}" + (" (bound)" if jobs > 1 else "")
    return (f"| {name} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | {peak} |"
            f" {r['load'][0]:.1f} / {r['load'][1]:.1f} | {kept:,} |")  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=20_000, help="episodes in all (default 20000)")
    p.add_argument("--datasets", type=int, default=20, help="datasets of the mixture (default 20)")
    p.add_argument("--length", type=int, default=50, help="frames per episode (default 50)")
    p.add_argument("--threads", type=int, default=1, help="BLAS threads (default 1)")
    p.add_argument("--keep", type=Path, default=None, help="write (and reuse) the data here")
    p.add_argument(
        "--all-v30",
        action="store_true",
        help="every dataset of the mixture in LeRobot v3.0 (no v2.1): the mixture's own cost"
        " apart from reading a file per episode",
    )
    p.add_argument(
        "--method-opt",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a SIEVE option for both runs (e.g. k_search=bounded); repeatable",
    )
    p.add_argument("--split", default=None, help="the mixture's --dataset-split (default: sieve's)")
    p.add_argument(
        "--jobs", type=int, default=None, help="the mixture run's --jobs (default: sieve's, 1)"
    )
    p.add_argument(
        "--proprio-features",
        default=None,
        help="both runs' --proprio-features (default: sieve's, auto)",
    )
    args = p.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="sieve-mixture-scale-"))
    t0 = time.perf_counter()
    parts = write_mixture(
        root / "mixture", args.episodes, args.datasets, args.length, v21=not args.all_v30
    )
    single = root / "single-v30"
    if not (single / "meta" / "info.json").is_file():
        write_dataset(single, args.episodes, args.length, "one-group", tasks=4)
    written = time.perf_counter() - t0
    common = ["--method", "sieve-plus", "--budget", "0.3", "--no-progress", "--no-cache"]
    for opt in args.method_opt:
        common += ["--method-opt", opt]
    if args.proprio_features is not None:
        common += ["--proprio-features", args.proprio_features]
    runs = root / "runs"
    one = run(["select", str(single), "--out", str(runs / "single"), *common], args.threads)
    split = [] if args.split is None else ["--dataset-split", args.split]
    if args.jobs is not None:
        split += ["--jobs", str(args.jobs)]
    mix = run(["select", *map(str, parts), "--out", str(runs / "mixture"), *common, *split],
              args.threads)  # fmt: skip
    doc = json.loads((runs / "mixture" / "mixture.json").read_text())
    kept = sum(r["episodes_after"] for r in doc["datasets"])
    frames = args.episodes * args.length
    print(f"data: {args.datasets} datasets ({sum(1 for x in parts if x.name.endswith('v21'))}"
          f" v2.1, two robots) and one dataset, {args.episodes:,} episodes x {args.length}"
          f" frames each ({frames:,} frames); written in {written:.0f} s under {root}")  # fmt: skip
    print("| run | wall s | CPU s | peak GB | load before / after | kept |")
    print("|---|---|---|---|---|---|")
    print(_row("one dataset", one, int(0.3 * args.episodes + 0.5)))
    jobs = args.jobs or 1
    name = f"{args.datasets} datasets, one run ({doc['dataset_split']}, --jobs {jobs})"
    print(_row(name, mix, kept, jobs))
    a, b = stage_seconds(runs / "single"), stage_seconds(runs / "mixture")
    print("stage seconds (wall; the mixture's summed over its datasets):")
    print("  " + "  ".join(f"{k} {a.get(k, 0):.1f}/{b.get(k, 0):.1f}" for k in sorted({*a, *b})
                           if max(a.get(k, 0), b.get(k, 0)) >= 0.05))  # fmt: skip
    ratio = mix["wall_s"] / one["wall_s"]
    cpu = mix["cpu_s"] / one["cpu_s"]
    # wall time follows the machine's load, which can change between the two runs: one
    # process at a time, the target holds only if both ratios are within it; with --jobs the
    # mixture spends more CPU in all (its workers side by side), and the time is the wall's
    clock = ratio if jobs > 1 else max(ratio, cpu)
    fits = "within" if clock <= 1.5 and _peak_gb(mix, jobs) < 8 else "NOT within"
    print(
        f"mixture / one dataset: {ratio:.2f}x wall, {cpu:.2f}x CPU; {fits} the target (1.5x, 8 GB)"
    )


if __name__ == "__main__":
    main()

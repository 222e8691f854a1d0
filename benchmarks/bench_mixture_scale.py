"""One mixture of many datasets against one dataset of the same size, in the same run.

Issue 40, item 5: 20 datasets totalling N episodes of 50 frames (mixed layouts: LeRobot
v3.0 and v2.1; two robots: an 8-dim state and 7-dim action, and a 14-dim state and
10-dim action, the last action dimension the gripper) selected in one ``sieve select
D1 ... D20`` run, against ``sieve select BIG`` on one v3.0 dataset of N episodes. Both with
``--method sieve-plus --budget 0.3``, each in a fresh process (its own peak memory), on the
same machine, one after the other; the script prints both and their ratio (the target:
mixture within 1.5x the single dataset's time, under 8 GB).

    python benchmarks/bench_mixture_scale.py --episodes 20000          # a small run
    python benchmarks/bench_mixture_scale.py --episodes 1000000 --datasets 20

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
import json, resource, sys, time
t0 = time.perf_counter()
from sieve.cli import main
out, *argv = sys.argv[1:]
code = main(argv)
assert code == 0, code
peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
json.dump({"wall_s": time.perf_counter() - t0, "peak_gb": peak_gb}, open(out, "w"))
"""


def _split(total: int, parts: int) -> list[int]:
    """``total`` episodes over ``parts`` datasets of unequal sizes (1, 2, ..., parts)."""
    weights = list(range(1, parts + 1))
    sizes = [total * w // sum(weights) for w in weights]
    sizes[-1] += total - sum(sizes)
    return sizes


def write_mixture(root: Path, total: int, parts: int, length: int) -> list[Path]:
    """``parts`` datasets totalling ``total`` episodes: odd ones v2.1, every other robot."""
    paths = []
    for i, n in enumerate(_split(total, parts)):
        state, action, robot = ROBOTS[i % 2]
        layout = "v2.1" if i % 4 == 3 else "one-group"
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


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=20_000, help="episodes in all (default 20000)")
    p.add_argument("--datasets", type=int, default=20, help="datasets of the mixture (default 20)")
    p.add_argument("--length", type=int, default=50, help="frames per episode (default 50)")
    p.add_argument("--threads", type=int, default=1, help="BLAS threads (default 1)")
    p.add_argument("--keep", type=Path, default=None, help="write (and reuse) the data here")
    args = p.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="sieve-mixture-scale-"))
    t0 = time.perf_counter()
    parts = write_mixture(root / "mixture", args.episodes, args.datasets, args.length)
    single = root / "single-v30"
    if not (single / "meta" / "info.json").is_file():
        write_dataset(single, args.episodes, args.length, "one-group", tasks=4)
    written = time.perf_counter() - t0
    common = ["--method", "sieve-plus", "--budget", "0.3", "--no-progress", "--no-cache"]
    runs = root / "runs"
    one = run(["select", str(single), "--out", str(runs / "single"), *common], args.threads)
    mix = run(["select", *map(str, parts), "--out", str(runs / "mixture"), *common], args.threads)
    doc = json.loads((runs / "mixture" / "mixture.json").read_text())
    kept = sum(r["episodes_after"] for r in doc["datasets"])
    frames = args.episodes * args.length
    print(f"data: {args.datasets} datasets ({sum(1 for x in parts if x.name.endswith('v21'))}"
          f" v2.1, two robots) and one dataset, {args.episodes:,} episodes x {args.length}"
          f" frames each ({frames:,} frames); written in {written:.0f} s under {root}")  # fmt: skip
    print("| run | wall s | peak GB | kept |")
    print("|---|---|---|---|")
    print(f"| one dataset | {one['wall_s']:.1f} | {one['peak_gb']:.2f} |"
          f" {int(0.3 * args.episodes + 0.5):,} |")  # fmt: skip
    print(f"| {args.datasets} datasets, one run | {mix['wall_s']:.1f} | {mix['peak_gb']:.2f} |"
          f" {kept:,} |")  # fmt: skip
    ratio = mix["wall_s"] / one["wall_s"]
    fits = "within" if ratio <= 1.5 and mix["peak_gb"] < 8 else "NOT within"
    print(f"mixture / one dataset: {ratio:.2f}x time; {fits} the target (1.5x, 8 GB)")


if __name__ == "__main__":
    main()

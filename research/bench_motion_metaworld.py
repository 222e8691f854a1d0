"""One SIEVE variant of a Meta-World scenario with the proprio encoder's motion features.

Runs ``--method`` (default ``sieve-plus``) alone on the scenario's pool, seeds and recipe,
with ``encoder_options = {"features": FEATURES}``, and stores its rows under the name
``METHOD-FEATURES`` so that ``research/pair_results.py`` pairs them with the scenario's
stored rows (same selection and training seeds)::

    OMP_NUM_THREADS=1 python research/bench_motion_metaworld.py --config polluted \\
        --out WORK/motion/polluted --save research/results/metaworld_polluted_motion
    python research/pair_results.py research/results/metaworld_polluted_motion/results.json \\
        research/results/metaworld_polluted/results.json \\
        --method sieve-plus-motion --against sieve-plus random

``--out`` holds the pool, selections and policies (large; keep it out of the repository);
``--save`` gets the run's config.json, results.json (rows renamed) and results.md.
"""

from __future__ import annotations

import argparse
import json
import shutil
from dataclasses import replace
from pathlib import Path

from sieve.bench.config import load_bench_config
from sieve.bench.runner import run_benchmark


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", required=True, help="a built-in scenario name or a TOML path")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--save", type=Path, required=True)
    p.add_argument("--method", default="sieve-plus")
    p.add_argument("--features", default="motion", choices=["motion", "pose"])
    args = p.parse_args()
    config = load_bench_config(args.config)
    options = dict(config.selection.options)
    mine = dict(options.get(args.method, {}))
    encoder_options = {**dict(mine.get("encoder_options", {})), "features": args.features}
    options[args.method] = {**mine, "encoder_options": encoder_options}
    selection = replace(config.selection, methods=(args.method,), ablations=(), options=options)
    result = run_benchmark(replace(config, selection=selection), args.out, progress=print)
    label = f"{args.method}-{args.features}"
    doc = json.loads((args.out / "results.json").read_text())
    for row in doc["rows"]:
        if row["method"] == args.method:
            row["method"] = label
    args.save.mkdir(parents=True, exist_ok=True)
    (args.save / "results.json").write_text(json.dumps(doc, indent=1) + "\n")
    for name in ("config.json", "results.md"):
        shutil.copyfile(args.out / name, args.save / name)
    print(f"{label}: {result.wall_seconds:.0f} s; rows in {args.save / 'results.json'}")


if __name__ == "__main__":
    main()

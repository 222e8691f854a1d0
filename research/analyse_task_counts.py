"""How one task's success depends on how many of its demonstrations a subset keeps.

Reads the recorded Meta-World benchmark results (``results.json`` of ``sieve bench
metaworld``) and prints, for one task, every method@budget's mean number of that task's
episodes per selection beside that task's mean success, their correlation, and each
method's paired difference to random on the average over the *other* tasks. Written to
explain the ``imbalanced`` scenario, where door-open-v3 gets worse the more of its
demonstrations are kept (docs/benchmark.md, "Why imbalanced is a tie"); an analysis after
the fact, not a protocol: the scenario's reported numbers keep every task.

    python research/analyse_task_counts.py --task door-open-v3 \\
        research/results/metaworld_imbalanced research/results/metaworld_imbalanced_0.3
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from pathlib import Path
from statistics import mean, stdev

import numpy as np

# two-sided 95% Student t quantiles by degrees of freedom
_T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306}


def _count_rows(result_dir: Path, task: str) -> list[tuple[str, float, float, float]]:
    doc = json.loads((result_dir / "results.json").read_text())
    seeds: dict[str, set[int]] = defaultdict(set)
    for row in doc["rows"]:
        seeds[f"{row['method']}@{row['budget']:g}"].add(row["selection_seed"])
    out = []
    for label, counts in doc["episodes_per_task"].items():
        method, budget = label.split("@")
        success = [
            r["success"]
            for r in doc["rows"]
            if r["method"] == method and f"{r['budget']:g}" == budget and r["task"] == task
        ]
        if success:
            n_sel = len(seeds[label])
            kept = counts.get(task, 0) / n_sel
            total = sum(counts.values()) / n_sel
            out.append((label, kept, total, mean(success)))
    return out


def _without_task(result_dir: Path, task: str, budget: float) -> dict[str, tuple[float, float]]:
    """Paired difference to random of the mean over every task but ``task``."""
    doc = json.loads((result_dir / "results.json").read_text())
    acc: dict[tuple[str, int, int], list[float]] = defaultdict(list)
    for r in doc["rows"]:
        if r["task"] != task and r["budget"] == budget:
            acc[(r["method"], r["selection_seed"], r["training_seed"])].append(r["success"])
    out = {}
    for method in sorted({k[0] for k in acc} - {"random"}):
        diffs = [
            mean(v) - mean(acc[("random", s, t)])
            for (m, s, t), v in acc.items()
            if m == method and ("random", s, t) in acc
        ]
        if len(diffs) > 1:
            half = _T95.get(len(diffs) - 1, 2.0) * stdev(diffs) / math.sqrt(len(diffs))
            out[method] = (mean(diffs), half)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("results", nargs="+", type=Path, help="benchmark result folders")
    parser.add_argument("--task", required=True)
    parser.add_argument("--budget", type=float, default=0.5)
    args = parser.parse_args()
    points = []
    print(f"| results | method@budget | {args.task} episodes kept | of | its success |")
    print("|---|---|---|---|---|")
    for folder in args.results:
        for label, kept, total, success in _count_rows(folder, args.task):
            points.append((kept, total, success))
            print(f"| {folder.name} | {label} | {kept:.1f} | {total:.0f} | {success:.2f} |")
    kept_ = np.array([p[0] for p in points])
    share = np.array([p[0] / p[1] for p in points])
    success_ = np.array([p[2] for p in points])
    print(
        f"\ncorrelation with its success over {len(points)} rows: episodes kept"
        f" {np.corrcoef(kept_, success_)[0, 1]:+.2f}, share of the subset"
        f" {np.corrcoef(share, success_)[0, 1]:+.2f}"
    )
    for folder in args.results:
        diffs = _without_task(folder, args.task, args.budget)
        text = ", ".join(f"{m} {d:+.3f} ± {h:.3f}" for m, (d, h) in diffs.items())
        print(f"\n{folder.name} @{args.budget:g}, minus random without {args.task}: {text}")


if __name__ == "__main__":
    main()

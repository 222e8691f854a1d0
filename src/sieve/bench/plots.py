"""Plots of the benchmark results (matplotlib, written as PNG)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from sieve._deps import require
from sieve.bench.tables import SummaryRow

__all__ = ["plot_results"]


def plot_results(out_dir: Path, summary: Sequence[SummaryRow], tasks: Sequence[str]) -> list[Path]:
    """Write ``success_by_method.png`` (average) and ``success_by_task.png`` (grouped bars)."""
    matplotlib = require("matplotlib", extra="bench", purpose="benchmark plots")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    avg = sorted((r for r in summary if r.task == "average"), key=lambda r: -r.mean)
    names = [f"{r.method}@{r.budget:g}" for r in avg]
    fig, ax = plt.subplots(figsize=(max(4.0, 0.9 * len(avg) + 1), 3.5))
    ax.bar(names, [r.mean for r in avg], yerr=[r.ci95 for r in avg], capsize=4, color="#4c72b0")
    ax.set_ylabel("held-out success")
    ax.set_ylim(0, 1)
    ax.set_title("Average success by selection (95% interval)")
    ax.tick_params(axis="x", rotation=30)
    fig.tight_layout()
    paths = [out_dir / "success_by_method.png"]
    fig.savefig(paths[0], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(max(5.0, 1.6 * len(tasks) + 1), 3.5))
    width = 0.8 / max(1, len(names))
    by_key = {(r.method, r.budget, r.task): r for r in summary}
    for i, r in enumerate(avg):
        vals = [by_key[(r.method, r.budget, t)] for t in tasks]
        xs = [j + i * width for j in range(len(tasks))]
        ax.bar(
            xs,
            [v.mean for v in vals],
            width,
            yerr=[v.ci95 for v in vals],
            capsize=2,
            label=names[i],
        )
    ax.set_xticks([j + 0.4 - width / 2 for j in range(len(tasks))], list(tasks), rotation=15)
    ax.set_ylim(0, 1)
    ax.set_ylabel("held-out success")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    paths.append(out_dir / "success_by_task.png")
    fig.savefig(paths[1], dpi=110)
    plt.close(fig)
    return paths

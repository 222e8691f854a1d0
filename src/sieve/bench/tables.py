"""Aggregate benchmark rows into result tables: mean and 95% interval over repetitions."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

__all__ = ["SummaryRow", "format_markdown", "mean_ci", "summarise"]


def mean_ci(values: Sequence[float], *, level: float = 0.95) -> tuple[float, float]:
    """Mean and half-width of the Student-t interval (0 for a single value)."""
    arr = np.asarray(values, dtype=np.float64)
    mean = float(arr.mean())
    if len(arr) < 2:
        return mean, 0.0
    sem = float(arr.std(ddof=1) / math.sqrt(len(arr)))
    return mean, float(stats.t.ppf(0.5 + level / 2, len(arr) - 1) * sem)


@dataclass(frozen=True)
class SummaryRow:
    method: str
    budget: float
    task: str  # a task name or "average"
    mean: float
    ci95: float
    n: int


def summarise(rows: Iterable[dict[str, Any]]) -> list[SummaryRow]:
    """Rows carry method, budget, task, repetition and success; one summary row per
    (method, budget, task) plus the per-repetition task average ("average")."""
    per_task: dict[tuple[str, float, str], list[float]] = defaultdict(list)
    per_rep: dict[tuple[str, float, tuple[int, int]], list[float]] = defaultdict(list)
    for r in rows:
        per_task[(r["method"], r["budget"], r["task"])].append(r["success"])
        per_rep[(r["method"], r["budget"], (r["selection_seed"], r["training_seed"]))].append(
            r["success"]
        )
    out = []
    for (m, b, t), vals in sorted(per_task.items()):
        mean, ci = mean_ci(vals)
        out.append(SummaryRow(m, b, t, mean, ci, len(vals)))
    avg: dict[tuple[str, float], list[float]] = defaultdict(list)
    for (m, b, _), vals in per_rep.items():
        avg[(m, b)].append(float(np.mean(vals)))
    for (m, b), vals in sorted(avg.items()):
        mean, ci = mean_ci(vals)
        out.append(SummaryRow(m, b, "average", mean, ci, len(vals)))
    return out


def format_markdown(summary: Sequence[SummaryRow], tasks: Sequence[str]) -> str:
    """One row per (method, budget); a column per task and the average, as mean ± ci."""
    cells: dict[tuple[str, float], dict[str, SummaryRow]] = defaultdict(dict)
    for row in summary:
        cells[(row.method, row.budget)][row.task] = row
    cols = [*tasks, "average"]
    lines = [
        "| method | budget | " + " | ".join(cols) + " |",
        "|---|---|" + "---|" * len(cols),
    ]
    order = sorted(cells, key=lambda key: (-cells[key]["average"].mean, key))
    for key in order:
        by_task = cells[key]
        vals = [
            f"{by_task[c].mean:.2f} ± {by_task[c].ci95:.2f}" if c in by_task else "-" for c in cols
        ]
        lines.append(f"| {key[0]} | {key[1]:g} | " + " | ".join(vals) + " |")
    return "\n".join(lines)

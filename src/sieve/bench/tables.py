"""Aggregate benchmark rows into result tables: mean and 95% interval over repetitions."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from sieve.io.atomic import write_text_atomic

__all__ = [
    "SummaryRow",
    "emit_lines",
    "format_markdown",
    "format_paired",
    "markdown_table",
    "mean_ci",
    "noise_floor",
    "paired_differences",
    "repetition_averages",
    "summarise",
]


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


def repetition_averages(
    rows: Iterable[dict[str, Any]],
) -> dict[tuple[str, float], dict[tuple[int, int], float]]:
    """(method, budget) -> (selection seed, training seed) -> success averaged over tasks:
    one number per repetition, the unit a paired comparison pairs."""
    per_rep: dict[tuple[str, float, int, int], list[float]] = defaultdict(list)
    for r in rows:
        key = (r["method"], float(r["budget"]), int(r["selection_seed"]), int(r["training_seed"]))
        per_rep[key].append(float(r["success"]))
    out: dict[tuple[str, float], dict[tuple[int, int], float]] = defaultdict(dict)
    for (m, b, s, t), vals in per_rep.items():
        out[(m, b)][(s, t)] = float(np.mean(vals))
    return out


def paired_differences(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each (method, budget) against ``random`` at the same budget and against ``full``.

    Against random, repetitions are paired by (selection seed, training seed); against
    full (one subset), by training seed. Each entry: method, budget, and for ``random`` and
    ``full`` the mean difference, its 95% half-width and the number of pairs (None where
    the reference is missing).
    """
    reps = repetition_averages(list(rows))
    full = next((v for (m, _), v in reps.items() if m == "full"), None)
    out = []
    for (method, budget), values in sorted(reps.items()):
        if method == "full":
            continue
        entry: dict[str, Any] = {"method": method, "budget": budget}
        ref = reps.get(("random", budget))
        if ref is not None and method != "random":
            diffs = [values[k] - ref[k] for k in sorted(values) if k in ref]
            mean, ci = mean_ci(diffs) if diffs else (float("nan"), float("nan"))
            entry["random"] = {"mean": mean, "ci95": ci, "n": len(diffs)}
        else:
            entry["random"] = None
        if full is not None:
            by_seed = {t: v for (_, t), v in full.items()}
            diffs = [v - by_seed[t] for (_, t), v in sorted(values.items()) if t in by_seed]
            mean, ci = mean_ci(diffs) if diffs else (float("nan"), float("nan"))
            entry["full"] = {"mean": mean, "ci95": ci, "n": len(diffs)}
        else:
            entry["full"] = None
        out.append(entry)
    return out


def format_paired(paired: Sequence[dict[str, Any]]) -> str:
    """Markdown: one row per (method, budget), the paired differences to random and full."""

    def cell(d: dict[str, Any] | None) -> str:
        if d is None:
            return "-"
        lo, hi = d["mean"] - d["ci95"], d["mean"] + d["ci95"]
        mark = " **>0**" if lo > 0 else (" **<0**" if hi < 0 else "")
        return f"{d['mean']:+.3f} ± {d['ci95']:.3f} (n={d['n']}){mark}"

    lines = [
        "| method | budget | minus random (paired) | minus full (paired by training seed) |",
        "|---|---|---|---|",
    ]
    for e in sorted(paired, key=lambda e: (e["budget"], e["method"])):
        name = f"{e['method']} (reference)" if e["method"] == "oracle" else e["method"]
        lines.append(f"| {name} | {e['budget']:g} | {cell(e['random'])} | {cell(e['full'])} |")
    return "\n".join(lines)


def noise_floor(rows: Iterable[dict[str, Any]]) -> dict[str, Any]:
    """How much the same subset's average success moves between training seeds."""
    reps = repetition_averages(list(rows))
    gaps = []
    for values in reps.values():
        by_subset: dict[int, list[float]] = defaultdict(list)
        for (s, _), v in values.items():
            by_subset[s].append(v)
        for vals in by_subset.values():
            gaps += [abs(a - b) for i, a in enumerate(vals) for b in vals[i + 1 :]]
    return {
        "mean_abs_seed_difference": float(np.mean(gaps)) if gaps else 0.0,
        "max_abs_seed_difference": float(np.max(gaps)) if gaps else 0.0,
        "subsets": int(sum(len({s for s, _ in v}) for v in reps.values())),
    }


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A markdown table: the header, its rule, then one line per row (cells by ``str``)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def emit_lines(lines: Sequence[str], out: Path | None) -> None:
    """Print ``lines`` and, when ``out`` is given, also write them there whole or not at
    all (a temporary file renamed into place), so a killed run never leaves half a table."""
    text = "\n".join(lines) + "\n"
    print(text)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(out, text)

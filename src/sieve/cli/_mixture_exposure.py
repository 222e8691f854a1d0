"""``--dataset-split exposure`` in ``sieve select``: the three passes over the datasets.

1. each dataset is selected on its own terms (``run_one``, a separate ``sieve select``)
   with the count it is guaranteed (:func:`sieve.pipeline.mixture.guaranteed_counts`);
2. the rest of the budget is spent by the exposure greedy over every dataset's buckets,
   continuing from those selections (:func:`sieve.pipeline.mixture_exposure.exposure_counts`),
   with primitives per dataset or shared (:mod:`sieve.pipeline.mixture_primitives`);
3. each dataset whose count grew is selected again with its new count (its cached
   features are reused), so every folder is exactly ``sieve select DATASET --budget COUNT``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["ExposureOutcome", "run_exposure"]


@dataclass
class ExposureOutcome:
    """What the exposure split decided, per dataset, and the coverage across datasets."""

    counts: list[int]
    guaranteed: list[int]
    selected: list[list[int]]
    primitives: str  # "per-dataset" or "shared"
    coverage: dict[str, Any] = field(default_factory=dict)
    primitives_reason: str = ""  # why auto chose it, or "asked"


def _selected(folder: Path) -> list[int]:
    doc = json.loads((folder / "selection.json").read_text(encoding="utf-8"))
    return [int(e) for e in doc["selected_episodes"]]


def _budget_text(count: int, keep_all: bool) -> str:
    return "1.0" if keep_all else str(count)


def run_exposure(
    subs: Sequence[argparse.Namespace],
    *,
    counts: Sequence[int],
    guaranteed: Sequence[int],
    caps: Sequence[int | None],
    keep_all: Sequence[bool],
    total: int,
    asked_primitives: str,
    seed: int,
    run_one: Callable[[argparse.Namespace], int],
    say: Callable[[str], None],
    robots: Sequence[str | None] | None = None,
) -> ExposureOutcome:
    """The three passes (module doc); ``counts`` are the proportional counts, which bound
    the guaranteed ones and hold the ``keep_all`` datasets' sizes; ``robots``: each
    dataset's robot type (one of the conventions ``--primitives auto`` compares)."""
    from sieve.io.atomic import remove_tree
    from sieve.pipeline.mixture_exposure import (
        ExposureSettings,
        exposure_counts,
        read_run_structure,
    )
    from sieve.pipeline.mixture_primitives import choose_space, feature_store, shared_primitives

    runs, selections = [], []
    for i, sub in enumerate(subs):
        first = max(1, int(guaranteed[i]))
        say(f"[{i + 1}/{len(subs)}] {Path(sub.out).name}: guaranteed {guaranteed[i]} episodes")
        sub.budget = _budget_text(first, keep_all[i])
        run_one(sub)
        structure, selection = read_run_structure(sub.out)
        if guaranteed[i] == 0:  # selected only to read its structure
            structure = replace(structure, selected=np.zeros_like(structure.selected))
        runs.append(structure)
        selections.append(selection)
    stores = [feature_store(sub.out, sel) for sub, sel in zip(subs, selections, strict=True)]
    conventions = [
        {"robot_type": None if robots is None else robots[i],
         "gripper_invert": bool(getattr(sub, "gripper_invert", False))}
        for i, sub in enumerate(subs)
    ]  # fmt: skip
    space, reason = choose_space(
        asked_primitives, selections, [None if s is None else s[1] for s in stores], conventions
    )
    shared = None
    if space == "shared":
        folders = [Path(sub.out) for sub in subs]
        shared = shared_primitives(folders, runs, selections, stores, seed=seed)
    settings = ExposureSettings.from_config(selections[0].get("config", {}))
    final = exposure_counts(
        runs,
        total,
        caps=caps,
        settings=settings,
        shared=None if shared is None else shared.labels,
        num_shared=0 if shared is None else shared.k,
    )
    chosen: list[list[int]] = []
    for i, sub in enumerate(subs):
        if final[i] == 0:
            remove_tree(Path(sub.out))
            chosen.append([])
            continue
        if final[i] != max(1, int(guaranteed[i])) and not keep_all[i]:
            say(f"[{i + 1}/{len(subs)}] {Path(sub.out).name}: {final[i]} episodes")
            sub.budget = str(final[i])
            run_one(sub)
        chosen.append(_selected(Path(sub.out)))
    coverage = _coverage(runs, chosen, shared, [Path(sub.out).name for sub in subs])
    return ExposureOutcome(final, list(guaranteed), chosen, space, coverage, reason)


def _coverage(
    runs: Sequence[Any], chosen: Sequence[Sequence[int]], shared: Any, names: Sequence[str]
) -> dict[str, Any]:
    """Which datasets supply each primitive and transition, before and after the selection
    (:func:`sieve.pipeline.mixture_exposure.term_coverage`); only with shared primitives."""
    if shared is None:
        return {}
    from sieve.pipeline.mixture_exposure import term_coverage

    kept = [
        np.isin(r.episodes, np.asarray(c, dtype=np.int64))
        for r, c in zip(runs, chosen, strict=True)
    ]
    return term_coverage(runs, shared.labels, shared.k, kept, names)

"""The one table of SIEVE variants and of the selection options a variant may set.

Everything that names a variant or one of these options reads it from here: the method
registry (:mod:`sieve.methods.sieve_method`), :attr:`SelectConfig.method_name`, the
``sieve select`` flags and its ``--method`` help, and the benchmark's cache keys. Adding
a variant is one entry in :data:`VARIANTS` (plus the stage code of a new option, its
:class:`~sieve.pipeline.config.SelectConfig` field and one :data:`OPTION_FLAGS` entry).

This module holds data only and imports nothing of SIEVE, so that every layer may read it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "DEFAULT_METHOD",
    "METHODS",
    "OPTION_FLAGS",
    "PAPER_VALUES",
    "VARIANTS",
    "OptionFlag",
    "Variant",
    "as_flags",
    "method_help",
]


#: What ``sieve select`` and ``sieve.select`` run when no method is named; ``sieve`` is the
#: paper's method, unchanged.
DEFAULT_METHOD = "sieve-plus"

#: The names ``--method`` offers: SIEVE+ (the default), the paper's SIEVE and the baselines.
METHODS: tuple[str, ...] = ("sieve-plus", "sieve", "random", "deminf", "scizor")


@dataclass(frozen=True)
class OptionFlag:
    """How a :class:`~sieve.pipeline.config.SelectConfig` field is set on the command line.

    ``action``: ``"value"`` (the flag takes a value of ``type``), ``"on"`` (a switch that
    sets True) or ``"off"`` (a switch that sets False). ``limits``: ``(low, low inclusive,
    high)`` for a number, checked by the CLI before anything runs.
    """

    field: str
    flag: str
    help: str
    group: str  # "ablation" (the paper's ablations) or "plus" (beyond the paper)
    action: str = "value"
    type: type | None = None
    choices: tuple[str, ...] | None = None
    metavar: str | None = None
    limits: tuple[float, bool, float] | None = None


#: The selection options a variant may fix, in the order ``sieve select --help`` lists them.
OPTION_FLAGS: tuple[OptionFlag, ...] = (
    OptionFlag("transitions", "--no-transitions", "drop the transition term", "ablation", "off"),
    OptionFlag("primitive_terms", "--no-primitives", "drop the primitive term", "ablation", "off"),
    OptionFlag(
        "within",
        "--within",
        "which episodes a bucket keeps (default medoid: closest to the bucket's medoid;"
        " coverage, beyond the paper: the ones that best represent the whole bucket)",
        "ablation",
        choices=("medoid", "random", "most-dissimilar", "coverage"),
    ),
    OptionFlag(
        "task_scope",
        "--task-scope",
        "build patterns and split the budget per task (the dataset's task annotation)",
        "plus",
        "on",
    ),
    OptionFlag(
        "min_support",
        "--min-support",
        "fill buckets with fewer than max(2, F x the task's episodes) last (default 0: off)",
        "plus",
        type=float,
        metavar="F",
        limits=(0.0, True, 1.0),
    ),
    OptionFlag(
        "dedup",
        "--dedup",
        "inside a bucket, defer episodes closer than R x the median medoid distance to one"
        " already kept (near-duplicates; default 0: off)",
        "plus",
        type=float,
        metavar="R",
        limits=(0.0, True, 1_000.0),
    ),
    OptionFlag(
        "quality",
        "--quality",
        "inside a bucket, take last the episodes whose action roughness or duration is"
        " more than Z robust z-scores above their task's (default 0: off)",
        "plus",
        type=float,
        metavar="Z",
        limits=(0.0, True, 1_000.0),
    ),
    OptionFlag(
        "quality_budget",
        "--quality-budget",
        "with --quality: flagged episodes do not count towards a bucket's size and are"
        " filled last (budget moves to clean ones); adds timeout, stall, end-state and"
        " recorded-outcome (next.success / reward) signals",
        "plus",
        "on",
    ),
    OptionFlag(
        "end_state",
        "--end-state",
        "with --quality-budget: how the end-state signal scales the last state: pool"
        " (default: by each dimension's spread over the pool) or task (by its spread within"
        " the task, which catches attempts that break off)",
        "plus",
        choices=("pool", "task"),
    ),
    OptionFlag(
        "scope_text",
        "--scope-text",
        "with --task-scope: exact (default: one scope per task string) or auto"
        " (normalised text, rare and empty strings placed by structure, scopes from"
        " structure when the strings are near unique)",
        "plus",
        choices=("exact", "auto"),
    ),
    OptionFlag(
        "task_floor",
        "--task-floor",
        "with --task-scope: each scope is guaranteed F x its proportional share of the"
        " budget and the rest goes to one greedy over every scope's buckets (default 1:"
        " the budget split in proportion)",
        "plus",
        type=float,
        metavar="F",
        limits=(0.0, True, 1.0),
    ),
    OptionFlag(
        "task_floor_cap",
        "--task-floor-cap",
        "with --task-scope: none (default) or equal: the share --task-floor guarantees is"
        " capped at the equal share (budget / tasks), so a task no larger than average keeps"
        " its whole proportional share and only larger tasks give budget to the greedy over"
        " every task's buckets",
        "plus",
        choices=("none", "equal"),
    ),
    OptionFlag(
        "task_split",
        "--task-split",
        "with --task-scope: how the budget is split over task scopes: proportional (default:"
        " by episode count) or sqrt (by the square root of the count, at least half the"
        " proportional share: small tasks keep more, large ones less)",
        "plus",
        choices=("proportional", "sqrt"),
    ),
    OptionFlag(
        "cross_exposure",
        "--cross-exposure",
        "with --task-floor below 1 or --task-floor-cap equal: what the greedy over every"
        " scope's buckets counts as"
        " already seen: pool (default: a primitive or transition seen in any task) or task"
        " (seen in the same task: tasks that share primitives do not take budget from each"
        " other)",
        "plus",
        choices=("pool", "task"),
    ),
)

#: The paper's value of every option in :data:`OPTION_FLAGS` (what ``--method sieve`` uses).
PAPER_VALUES: dict[str, Any] = {
    "transitions": True,
    "primitive_terms": True,
    "within": "medoid",
    "task_scope": False,
    "min_support": 0.0,
    "dedup": 0.0,
    "quality": 0.0,
    "quality_budget": False,
    "end_state": "pool",
    "scope_text": "exact",
    "task_floor": 1.0,
    "task_floor_cap": "none",
    "task_split": "proportional",
    "cross_exposure": "pool",
}


@dataclass(frozen=True)
class Variant:
    """A registered SIEVE method: the options it fixes and one line on what it is."""

    summary: str
    options: dict[str, Any] = field(default_factory=dict)
    combination: bool = False  # a SIEVE+ combination (named as a whole by method_name)


_PLUS = {
    "task_scope": True,
    "scope_text": "auto",
    "min_support": 0.05,
    "within": "coverage",
    "quality": 3.0,
    "quality_budget": True,
}

#: Registered name -> what it fixes. ``sieve`` is the paper; the rest are its ablations,
#: the SIEVE+ combinations (docs/sieve_plus.md), and each SIEVE+ option alone.
VARIANTS: dict[str, Variant] = {
    "sieve": Variant("the paper's method"),
    "sieve-no-transitions": Variant("ablation", {"transitions": False}),
    "sieve-no-primitives": Variant("ablation", {"primitive_terms": False}),
    "sieve-within-random": Variant("ablation", {"within": "random"}),
    "sieve-within-most-dissimilar": Variant("ablation", {"within": "most-dissimilar"}),
    "sieve-within-coverage": Variant("beyond the paper", {"within": "coverage"}),
    "sieve-plus": Variant("beyond the paper, the default", dict(_PLUS), combination=True),
    "sieve-plus-cross": Variant(
        "sieve-plus with budget moving across tasks", {**_PLUS, "task_floor": 0.5}, True
    ),
    "sieve-plus-cross-local": Variant(
        "sieve-plus-cross, exposure counted within each task",
        {**_PLUS, "task_floor": 0.5, "cross_exposure": "task"},
        True,
    ),
    "sieve-plus-capped": Variant(
        "sieve-plus whose larger-than-average tasks give budget to where exposure gains",
        {**_PLUS, "task_floor_cap": "equal", "cross_exposure": "task"},
        True,
    ),
    "sieve-plus-sqrt": Variant(
        "sieve-plus with the budget split over tasks by the square root of their counts",
        {**_PLUS, "task_split": "sqrt"},
        True,
    ),
    "sieve-plus-end-state": Variant(
        "sieve-plus whose end-state flag scales the last state within each task",
        {**_PLUS, "end_state": "task"},
        True,
    ),
    "sieve-plus-order": Variant(
        "0.2's sieve-plus",
        {"task_scope": True, "min_support": 0.05, "within": "coverage", "quality": 3.0},
        True,
    ),
    "sieve-plus-dedup": Variant(
        "the first sieve-plus",
        {"task_scope": True, "min_support": 0.05, "dedup": 0.25, "quality": 3.0},
        True,
    ),
    "sieve-task-scope": Variant("a part of sieve-plus", {"task_scope": True}),
    "sieve-task-scope-auto": Variant(
        "a part of sieve-plus", {"task_scope": True, "scope_text": "auto"}
    ),
    "sieve-quality-budget": Variant(
        "a part of sieve-plus", {"quality": 3.0, "quality_budget": True}
    ),
    "sieve-min-support": Variant("a part of sieve-plus", {"min_support": 0.05}),
    "sieve-dedup": Variant("a part of sieve-plus", {"dedup": 0.25}),
    "sieve-quality": Variant("a part of sieve-plus", {"quality": 3.0}),
}


def _flag_text(flag: OptionFlag, value: Any) -> str:
    if flag.action != "value":
        return flag.flag
    return f"{flag.flag} {value:g}" if isinstance(value, float) else f"{flag.flag} {value}"


def as_flags(options: dict[str, Any]) -> str:
    """``options`` as the ``sieve select`` flags that set them (``--task-scope --dedup 0.25``)."""
    by_field = {o.field: o for o in OPTION_FLAGS}
    return " ".join(_flag_text(by_field[name], value) for name, value in options.items())


def method_help(baselines: list[str]) -> str:
    """The ``--method`` help: every variant with what it sets, then the baselines."""
    groups: dict[str, list[str]] = {}
    for name, variant in VARIANTS.items():
        text = name if not variant.options else f"{name} ({as_flags(variant.options)})"
        groups.setdefault(variant.summary, []).append(text)
    lines = [f"{summary}: {', '.join(names)}" for summary, names in groups.items()]
    lines.append(f"or a baseline: {', '.join(baselines)}")
    return "; ".join(lines)

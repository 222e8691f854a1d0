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
    "PRESET_FOLDER",
    "PRESET_PACKAGE",
    "VARIANTS",
    "OptionFlag",
    "Variant",
    "as_flags",
    "method_help",
    "preset_names",
    "read_preset_text",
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

#: Where the preset files live (``sieve select --preset NAME``), inside the package.
PRESET_PACKAGE = "sieve.configs"
PRESET_FOLDER = "presets"


def read_preset_text(text: str, source: str) -> Variant:
    """A preset file's text (TOML: ``summary`` and an ``[options]`` table) as a variant.

    Only the layout is checked here; the values are checked where a config is built from
    them, with the rules of their flags.
    """
    import tomllib

    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"preset {source} is not valid TOML: {exc}") from None
    unknown = sorted(set(raw) - {"summary", "options"})
    if unknown:
        raise ValueError(f"preset {source} has unknown keys {unknown}; a preset holds"
                         " summary and [options]")  # fmt: skip
    options = raw.get("options", {})
    if not isinstance(options, dict):
        raise ValueError(f"preset {source}: options must be a table ([options])")
    known = {o.field for o in OPTION_FLAGS}
    bad = sorted(set(options) - known)
    if bad:
        raise ValueError(f"preset {source} sets unknown option(s) {bad}; known: {sorted(known)}")
    return Variant(str(raw.get("summary", "")), dict(options))


def preset_names() -> list[str]:
    """The presets shipped in the package, by name."""
    from importlib import resources

    folder = resources.files(PRESET_PACKAGE).joinpath(PRESET_FOLDER)
    return sorted(f.name[: -len(".toml")] for f in folder.iterdir() if f.name.endswith(".toml"))


def _preset_variants() -> dict[str, Variant]:
    """Every shipped preset as a registered variant (their old ``--method`` names)."""
    from importlib import resources

    folder = resources.files(PRESET_PACKAGE).joinpath(PRESET_FOLDER)
    out: dict[str, Variant] = {}
    for name in preset_names():
        found = read_preset_text(folder.joinpath(f"{name}.toml").read_text("utf-8"), name)
        combination = name.startswith("sieve-plus")
        out[name] = Variant(found.summary, found.options, combination=combination)
    return out


#: Registered name -> what it fixes. ``sieve`` is the paper, ``sieve-plus`` the default; the
#: rest are the presets shipped in the package (configs/presets/NAME.toml: the paper's
#: ablations by their old names, the other SIEVE+ combinations and each SIEVE+ option alone),
#: whose names ``sieve.select(method=...)`` still takes for one release.
VARIANTS: dict[str, Variant] = {
    "sieve": Variant("the paper's method"),
    "sieve-plus": Variant("beyond the paper, the default", dict(_PLUS), combination=True),
    **_preset_variants(),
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

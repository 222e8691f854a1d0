"""What shapes a SIEVE selection: the budget and :class:`SelectConfig`.

Budgets are a fraction of the pool in (0, 1] or an integer episode count
(:func:`parse_budget` for text, :func:`resolve_budget` against a pool size).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from sieve.errors import ConfigError
from sieve.pipeline.variants import PAPER_VALUES, VARIANTS
from sieve.stages.configs import (
    SEED_INTERVAL,
    STAGE_CONFIGS,
    WITHIN_CHOICES,
    AllocationConfig,
    EncodeConfig,
    PrimitiveConfig,
    QualityConfig,
    ScopeConfig,
    SegmentConfig,
    WithinConfig,
)
from sieve.stages.params import build, check_declared, declared, param

__all__ = [
    "PLUS_COMBINATIONS",
    "WITHIN_CHOICES",
    "SelectConfig",
    "budget_note",
    "option_keys",
    "parse_budget",
    "resolve_budget",
]


# ---- budget --------------------------------------------------------------------------------


def parse_budget(text: str) -> float | int:
    """``"0.5"`` -> 0.5 (fraction), ``"120"`` -> 120 (count); anything else: ConfigError."""
    s = str(text).strip()
    try:
        value: float | int = int(s) if s.isdigit() else float(s)
    except ValueError:
        raise ConfigError(
            f"budget must be a fraction in (0, 1] or a positive episode count, got {text!r}"
        ) from None
    # Everything that does not depend on the dataset's size is checked here, up front.
    resolve_budget(value, value if isinstance(value, int) and value > 0 else 1)
    return value


def resolve_budget(budget: float | int, n: int) -> int:
    """The number of episodes a budget keeps out of a pool of ``n``.

    A float is a fraction in (0, 1], rounded half up and at least 1 episode; an int is a
    count in [1, n].
    """
    if n <= 0:
        raise ConfigError("the pool has no episodes: nothing to select from")
    if isinstance(budget, bool) or not isinstance(budget, int | float | np.integer | np.floating):
        raise ConfigError(
            f"budget must be a fraction in (0, 1] or a positive episode count, got {budget!r}"
        )
    if isinstance(budget, int | np.integer):
        count = int(budget)
        if count < 1:
            raise ConfigError(f"budget must be at least 1 episode, got {count}")
        if count > n:
            raise ConfigError(
                f"budget of {count} episodes is larger than the dataset ({n} episodes); "
                f"use at most {n} or a fraction such as 0.5"
            )
        return count
    frac = float(budget)
    if not math.isfinite(frac) or not 0.0 < frac <= 1.0:
        hint = " (for a count, pass an integer)" if frac > 1 and frac.is_integer() else ""
        raise ConfigError(f"budget fraction must be in (0, 1], got {budget!r}{hint}")
    return max(1, min(n, math.floor(frac * n + 0.5)))


def budget_note(budget: float | int, n: int) -> str:
    """How a budget was read, for a summary line: ``"1, a count: 1 episode; write 1.0 to
    keep all 10"``, ``"1.0, a fraction: all 10 episodes"``, ``"0.5 of 10 episodes"``,
    ``"120 episodes"``."""
    if isinstance(budget, float | np.floating):
        if float(budget) == 1.0:
            return f"1.0, a fraction: all {n} episodes"
        return f"{float(budget):g} of {n} episodes"
    count = int(budget)
    if count == 1 and n > 1:
        return f"1, a count: 1 episode; write 1.0 to keep all {n}"
    return f"{count} episode{'s' if count != 1 else ''}"


def _with_suffixes(name: str, options: Mapping[str, Any], *, within: bool) -> str:
    """``name`` plus the suffixes of the paper's ablations the options set."""
    if not options["transitions"]:
        name += "-no-transitions"
    if not options["primitive_terms"]:
        name += "-no-primitives"
    if within and options["within"] != "medoid":
        name += f"-within-{options['within']}"
    return name


def _plain_name(o: Mapping[str, Any]) -> str:
    """The name of a config that is no SIEVE+ combination: ``sieve`` and its suffixes."""
    name = "sieve"
    if o["task_scope"]:
        name += "-task-scope"
        if o["scope_text"] != "exact":
            name += f"-{o['scope_text']}"
        if o["task_floor"] < 1:
            name += "-floor"
        if o["task_floor_cap"] != "none":
            name += "-capped"
        if o["task_split"] != "proportional":
            name += f"-{o['task_split']}"
        if o["cross_exposure"] != "pool":
            name += "-local"
    if o["min_support"]:
        name += "-min-support"
    if o["dedup"]:
        name += "-dedup"
    if o["quality"]:
        name += "-quality"
        if o["quality_budget"]:
            name += "-budget"
            if o["end_state"] != "pool":
                name += "-end-state"
    return _with_suffixes(name, o, within=True)


# ---- config --------------------------------------------------------------------------------

#: The SIEVE+ combinations (docs/sieve_plus.md): registered name -> the options it sets
#: (read from the variant table, :mod:`sieve.pipeline.variants`).
PLUS_COMBINATIONS: dict[str, dict[str, Any]] = {
    name: dict(variant.options) for name, variant in VARIANTS.items() if variant.combination
}
#: The SIEVE+ options switched off (the paper's values).
_PLUS_OFF: dict[str, Any] = dict(PAPER_VALUES)

#: The stage configs that ``to_dict()`` writes flat (``selection.json``'s ``config``, the
#: layout of 0.3); the primitives' fields go in a ``primitives`` table, and the
#: segmentation is recorded in ``selection.json``'s ``segmentation`` entry.
_FLAT_STAGES = ("encode", "scope", "quality", "allocation", "within")


@dataclass(frozen=True)
class SelectConfig:
    """Everything that shapes a SIEVE selection: one config per stage, in the paper's order
    (:mod:`sieve.stages.configs`), and the seed.

    Each stage config checks its own fields (errors name the field and its ``sieve select``
    flag). Build one from flat options, the keys of ``options=`` and preset files, with
    :meth:`from_options`; :meth:`options` gives them back and :meth:`with_options` changes
    some.
    """

    segment: SegmentConfig = field(default_factory=SegmentConfig)
    """1. Segmentation (--gripper, --gripper-threshold, --gripper-invert, --min-hold)."""
    encode: EncodeConfig = field(default_factory=EncodeConfig)
    """2. Encoder and PCA (--encoder, --n-components, --pca-fit-rows)."""
    primitives: PrimitiveConfig = field(default_factory=PrimitiveConfig)
    """3. K search and clustering (--k, --k-range, --k-candidates, --k-sample, --kmeans)."""
    scope: ScopeConfig = field(default_factory=ScopeConfig)
    """SIEVE+: task scopes and the budget across them (--task-scope, --task-floor, ...)."""
    quality: QualityConfig = field(default_factory=QualityConfig)
    """SIEVE+: the degraded-episode guard (--quality, --quality-budget, --end-state)."""
    allocation: AllocationConfig = field(default_factory=AllocationConfig)
    """5. The exposure objective (--weights, --no-transitions, --no-primitives, ...)."""
    within: WithinConfig = field(default_factory=WithinConfig)
    """6. The order inside a bucket (--within, --dedup)."""
    seed: int = param(
        0,
        kind="int",
        interval=SEED_INTERVAL,
        flag="--seed",
        metavar="N",
        group="input",
        help="random seed",
    )
    """Seed of every random step (episode sample, k-means, random ablation, ...)."""

    def __post_init__(self) -> None:
        for name, cls in STAGE_CONFIGS.items():
            value = getattr(self, name)
            if not isinstance(value, cls):
                raise ConfigError(
                    f"{name} must be a {cls.__name__}, got {type(value).__name__}"
                    " (for options by name: SelectConfig.from_options(...))"
                )
        check_declared(self)

    @classmethod
    def from_options(cls, **options: Any) -> SelectConfig:
        """Build from flat options: the keys of every stage config's fields side by side
        (``k``, ``quality``, ``within``, ``seed``, ...; :func:`option_keys`)."""
        unknown = sorted(set(options) - set(_OWNER))
        if unknown:
            raise ConfigError(f"unknown SIEVE option(s) {unknown}; known: {sorted(_OWNER)}")
        parts: dict[str, dict[str, Any]] = {name: {} for name in STAGE_CONFIGS}
        for key, value in options.items():
            if _OWNER[key] != "seed":
                parts[_OWNER[key]][key] = value
        stages = {name: build(STAGE_CONFIGS[name], parts[name]) for name in STAGE_CONFIGS}
        return cls(**stages, seed=options.get("seed", 0))

    def options(self) -> dict[str, Any]:
        """The flat options of this config (what :meth:`from_options` takes)."""
        out: dict[str, Any] = {}
        for name in STAGE_CONFIGS:
            stage = getattr(self, name)
            out.update({d.key: getattr(stage, d.name) for d in declared(stage)})
        out["seed"] = self.seed
        return out

    def with_options(self, **changes: Any) -> SelectConfig:
        """A copy with some flat options changed (``config.with_options(seed=1)``)."""
        unknown = sorted(set(changes) - set(_OWNER))
        if unknown:
            raise ConfigError(f"unknown SIEVE option(s) {unknown}; known: {sorted(_OWNER)}")
        return SelectConfig.from_options(**{**self.options(), **changes})

    @property
    def method_name(self) -> str:
        """The registered method name this config corresponds to (``sieve``, ablations)."""
        o = self.options()
        for combination, fixed in PLUS_COMBINATIONS.items():
            if all(o[k] == v for k, v in {**_PLUS_OFF, **fixed}.items()):
                return _with_suffixes(combination, o, within=False)
        return _plain_name(o)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (``selection.json``'s ``config``): the options of every stage but
        the segmentation, flat, with the primitives' in a ``primitives`` table."""
        out: dict[str, Any] = {}
        for name in _FLAT_STAGES:
            stage = getattr(self, name)
            out.update({d.key: getattr(stage, d.name) for d in declared(stage)})
        out["encoder_options"] = dict(self.encode.encoder_options)
        out["seed"] = self.seed
        prim = asdict(self.primitives)
        if prim.get("k_list") is not None:
            prim["k_list"] = list(prim["k_list"])
        out["primitives"] = prim
        return out


def _owners() -> dict[str, str]:
    """Option key -> the SelectConfig attribute (stage) it belongs to."""
    owner: dict[str, str] = {}
    for name, cls in STAGE_CONFIGS.items():
        for d in declared(cls):
            if d.key in owner:
                raise AssertionError(f"option {d.key!r} declared by two stages")
            owner[d.key] = name
    owner["seed"] = "seed"
    return owner


_OWNER = _owners()


def option_keys() -> list[str]:
    """Every flat option key a SIEVE config takes, in the stages' order."""
    return list(_OWNER)

"""What shapes a SIEVE selection: the budget and :class:`SelectConfig`.

Budgets are a fraction of the pool in (0, 1] or an integer episode count
(:func:`parse_budget` for text, :func:`resolve_budget` against a pool size).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np

from sieve.errors import ConfigError
from sieve.pipeline.limits import CONFIG_RANGES, check_range, check_seed
from sieve.pipeline.variants import PAPER_VALUES, VARIANTS
from sieve.stages.allocation import BACKENDS, WEIGHTS
from sieve.stages.episode_quality import END_STATE_SCALES
from sieve.stages.primitives import PrimitiveConfig
from sieve.stages.reduction import PCA_PRODUCTS
from sieve.stages.within_bucket import WITHIN_METHODS

#: ``SelectConfig.within`` choices: the ranks of :mod:`sieve.stages.within_bucket` plus SIEVE+'s
#: facility-location order (:mod:`sieve.stages.coverage`).
WITHIN_CHOICES = (*WITHIN_METHODS, "coverage")

__all__ = [
    "PLUS_COMBINATIONS",
    "WITHIN_CHOICES",
    "SelectConfig",
    "budget_note",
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


def _with_suffixes(name: str, config: SelectConfig, *, within: bool) -> str:
    """``name`` plus the suffixes of the paper's ablations the config sets."""
    if not config.transitions:
        name += "-no-transitions"
    if not config.primitive_terms:
        name += "-no-primitives"
    if within and config.within != "medoid":
        name += f"-within-{config.within}"
    return name


# ---- config --------------------------------------------------------------------------------

#: The SIEVE+ combinations (docs/sieve_plus.md): registered name -> the options it sets
#: (read from the variant table, :mod:`sieve.pipeline.variants`).
PLUS_COMBINATIONS: dict[str, dict[str, Any]] = {
    name: dict(variant.options) for name, variant in VARIANTS.items() if variant.combination
}
#: The SIEVE+ options switched off (the paper's values).
_PLUS_OFF: dict[str, Any] = dict(PAPER_VALUES)


@dataclass
class SelectConfig:
    """Everything that shapes a SIEVE selection (``sieve select`` flags in brackets)."""

    primitives: PrimitiveConfig = field(default_factory=PrimitiveConfig)
    """K search and clustering (--k, --k-range, --k-candidates, --k-sample, --kmeans)."""
    weights: str = "paper"
    """Exposure weights: "paper" (q / |P|) or "mean" (q / mean q per term type) (--weights)."""
    transitions: bool = True
    """Keep the transition term of the objective (False: --no-transitions ablation)."""
    primitive_terms: bool = True
    """Keep the primitive term of the objective (False: --no-primitives ablation)."""
    within: str = "medoid"
    """Within-bucket choice: "medoid", "random", "most-dissimilar" or, beyond the paper,
    "coverage" (facility location, SIEVE+) (--within)."""
    seed: int = 0
    """Seed of every random step (episode sample, k-means, random ablation) (--seed)."""
    n_components: int = 256
    """PCA dimensions (fewer when the data has fewer samples or features)."""
    incremental_pca: bool | None = None
    """None: exact PCA where it fits in memory; True: IncrementalPCA; False: always exact."""
    pca_products: str = "float32"
    """Arithmetic of the covariance PCA's per-block products, "float32" (twice as fast) or
    "float64"; blocks are summed in float64 either way (docs/scale.md)."""
    pca_fit_rows: int | None = None
    """Fit the PCA axes on a seeded sample of about this many segments (whole row groups
    of a features file that has enough of them, else exactly this many rows) and project
    all of them on those axes (--pca-fit-rows); None: fit on every segment
    (docs/scale.md)."""
    encoder: str = "proprio"
    """Segment encoder for dataset input (--encoder)."""
    encoder_options: dict[str, Any] = field(default_factory=dict)
    """Keyword options of the encoder (JSON-able)."""
    allocation_backend: str = "auto"
    """Lazy greedy implementation: "auto", "numba" or "python" (identical results)."""
    column_memory_gb: float = 4.0
    """Dataset input with the quality stage: memory (GB) for keeping the state, action and
    outcome columns from the encoder's read, so the quality stage does not read the
    dataset again (--column-memory; 0: it reads again). The same selection either way
    (docs/scale.md)."""
    task_scope: bool = False
    """SIEVE+ (beyond the paper): patterns and the budget per task (--task-scope)."""
    min_support: float = 0.0
    """SIEVE+: buckets under max(2, this x the task's episodes) are filled last (--min-support)."""
    dedup: float = 0.0
    """SIEVE+: defer near-duplicates closer than this x the bucket's median medoid distance
    (--dedup); 0 keeps the paper's medoid order."""
    quality: float = 0.0
    """SIEVE+: inside a bucket, take last the episodes whose action roughness or duration
    is more than this many robust z-scores above their task's (--quality); 0: off."""
    quality_budget: bool = False
    """SIEVE+: flagged episodes also lose budget, not only their place in a bucket: they do
    not count towards a bucket's size or support and are filled last; adds the timeout,
    stall, end-state and recorded-outcome signals (--quality-budget;
    sieve.stages.episode_quality)."""
    end_state: str = "pool"
    """SIEVE+: with quality_budget, how the end-state signal scales the last state: by each
    dimension's spread over the whole pool ("pool") or within the task ("task", which
    catches attempts that break off; --end-state; sieve.stages.episode_quality)."""
    scope_text: str = "exact"
    """SIEVE+: how task strings become scopes with task_scope: "exact" (as given) or "auto"
    (normalised; rare and empty strings placed by structure; scopes from structure when
    the text does not group the episodes; --scope-text; sieve.stages.task_scopes)."""
    task_floor: float = 1.0
    """SIEVE+: with task_scope, the share of its proportional budget each scope is
    guaranteed; the rest goes to one greedy over the buckets of every scope, continuing
    the exposure objective (--task-floor). 1: the budget is split in proportion."""
    task_floor_cap: str = "none"
    """SIEVE+: with task_scope, "equal" caps the share task_floor guarantees at the equal
    share (budget / scopes): only scopes larger than average give budget to the greedy over
    every scope's buckets (--task-floor-cap)."""
    task_split: str = "proportional"
    """SIEVE+: with task_scope, how the budget is split over scopes: "proportional" (by
    episode count) or "sqrt" (by its square root, at least half the proportional share;
    --task-split; sieve.stages.scoped_allocation.sqrt_split)."""
    cross_exposure: str = "pool"
    """SIEVE+: with task_floor below 1 or task_floor_cap "equal", what that greedy counts
    as already seen: "pool" (a
    primitive or transition in any task's kept episodes) or "task" (only in the same
    task's; --cross-exposure)."""

    def __post_init__(self) -> None:
        self._check_objective()
        self._check_seed_and_pca()
        self._check_encoder()
        self._check_task_options()
        self._check_plus_cutoffs()
        self._check_ranges()

    def _check_ranges(self) -> None:
        """The numeric fields within :data:`CONFIG_RANGES` (the limits of their flags)."""
        for name, limits in CONFIG_RANGES.items():
            owner = self if hasattr(self, name) else self.primitives
            value = getattr(owner, name)
            if value is not None:
                check_range(name, value, limits)

    def _check_objective(self) -> None:
        """Check the primitives config, the objective's terms and weights, and ``within``."""
        if not isinstance(self.primitives, PrimitiveConfig):
            raise ConfigError(
                f"primitives must be a PrimitiveConfig, got {type(self.primitives).__name__}"
            )
        if self.weights not in WEIGHTS:
            raise ConfigError(f"weights must be one of {WEIGHTS}, got {self.weights!r}")
        for name in ("transitions", "primitive_terms"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name} must be True or False, got {getattr(self, name)!r}")
        if not (self.transitions or self.primitive_terms):
            raise ConfigError(
                "transitions=False and primitive_terms=False together leave the exposure "
                "objective empty; use at most one of --no-transitions / --no-primitives"
            )
        if self.within not in WITHIN_CHOICES:
            raise ConfigError(f"within must be one of {WITHIN_CHOICES}, got {self.within!r}")

    def _check_seed_and_pca(self) -> None:
        """Check the seed and the PCA settings."""
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            raise ConfigError(f"seed must be an integer, got {self.seed!r}")
        if self.seed < 0:
            raise ConfigError(f"seed must be >= 0, got {self.seed}")
        check_seed(self.seed)
        if (
            isinstance(self.n_components, bool)
            or not isinstance(self.n_components, int | np.integer)
            or self.n_components < 1
        ):
            raise ConfigError(f"n_components must be a positive integer, got {self.n_components!r}")
        if self.incremental_pca not in (None, True, False):
            raise ConfigError(
                f"incremental_pca must be None, True or False, got {self.incremental_pca!r}"
            )
        if self.pca_products not in PCA_PRODUCTS:
            raise ConfigError(
                f"pca_products must be one of {PCA_PRODUCTS}, got {self.pca_products!r}"
            )
        memory = self.column_memory_gb
        if (
            isinstance(memory, bool)
            or not isinstance(memory, int | float | np.integer | np.floating)
            or not math.isfinite(float(memory))
            or memory < 0
        ):
            raise ConfigError(f"column_memory_gb must be a number of GB >= 0, got {memory!r}")
        if self.pca_fit_rows is not None and (
            isinstance(self.pca_fit_rows, bool)
            or not isinstance(self.pca_fit_rows, int | np.integer)
            or self.pca_fit_rows < 1
        ):
            raise ConfigError(
                f"pca_fit_rows must be a positive segment count or None, got {self.pca_fit_rows!r}"
            )

    def _check_encoder(self) -> None:
        """Check the encoder name and options, and copy the options into a plain dict."""
        if not isinstance(self.encoder, str) or not self.encoder:
            raise ConfigError(f"encoder must be an encoder name, got {self.encoder!r}")
        if not isinstance(self.encoder_options, Mapping):
            raise ConfigError(
                f"encoder_options must be a dict, got {type(self.encoder_options).__name__}"
            )
        self.encoder_options = dict(self.encoder_options)

    def _check_task_options(self) -> None:
        """Check SIEVE+'s task scope, scope text, quality budget and task floor options."""
        if not isinstance(self.task_scope, bool):
            raise ConfigError(f"task_scope must be True or False, got {self.task_scope!r}")
        if self.scope_text not in ("exact", "auto"):
            raise ConfigError(f"scope_text must be 'exact' or 'auto', got {self.scope_text!r}")
        if not isinstance(self.quality_budget, bool):
            raise ConfigError(f"quality_budget must be True or False, got {self.quality_budget!r}")
        if self.quality_budget and not self.quality:
            raise ConfigError(
                "quality_budget moves budget away from the episodes --quality flags; give a"
                " --quality cutoff too (sieve-plus uses 3)"
            )
        if self.end_state not in END_STATE_SCALES:
            raise ConfigError(
                f"end_state must be one of {END_STATE_SCALES}, got {self.end_state!r}"
            )
        if self.end_state != "pool" and not self.quality_budget:
            raise ConfigError(
                "end_state changes the end-state signal of --quality-budget; give"
                " --quality-budget (and a --quality cutoff) too"
            )
        value = self.task_floor
        if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value <= 1:
            raise ConfigError(f"task_floor must be a number in [0, 1], got {value!r}")
        if value < 1 and not self.task_scope:
            raise ConfigError(
                "task_floor guarantees each task scope part of its share; it needs task_scope"
                " (--task-scope)"
            )
        if self.task_floor_cap not in ("none", "equal"):
            raise ConfigError(
                f"task_floor_cap must be 'none' or 'equal', got {self.task_floor_cap!r}"
            )
        if self.task_floor_cap != "none" and not self.task_scope:
            raise ConfigError(
                "task_floor_cap caps what each task scope is guaranteed; it needs task_scope"
                " (--task-scope)"
            )
        if self.task_split not in ("proportional", "sqrt"):
            raise ConfigError(
                f"task_split must be 'proportional' or 'sqrt', got {self.task_split!r}"
            )
        if self.task_split != "proportional" and not self.task_scope:
            raise ConfigError(
                "task_split splits the budget over task scopes; it needs task_scope (--task-scope)"
            )
        if self.task_split != "proportional" and (value < 1 or self.task_floor_cap != "none"):
            raise ConfigError(
                "task_split sqrt already moves budget between tasks; it does not combine with"
                " --task-floor below 1 or --task-floor-cap equal"
            )
        if self.cross_exposure not in ("pool", "task"):
            raise ConfigError(
                f"cross_exposure must be 'pool' or 'task', got {self.cross_exposure!r}"
            )
        if self.cross_exposure != "pool" and value >= 1 and self.task_floor_cap == "none":
            raise ConfigError(
                "cross_exposure changes the greedy that spends the budget above each task's"
                " floor; with task_floor 1 there is none: give --task-floor below 1 or"
                " --task-floor-cap equal"
            )

    def _check_plus_cutoffs(self) -> None:
        """Check SIEVE+'s min-support, dedup and quality cutoffs, and the allocation backend."""
        for name in ("min_support", "dedup"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value < 1:
                raise ConfigError(f"{name} must be a number in [0, 1), got {value!r}")
        if (
            isinstance(self.quality, bool)
            or not isinstance(self.quality, int | float)
            or not 0 <= self.quality < 1e6
        ):
            raise ConfigError(f"quality must be a cutoff >= 0 (0: off), got {self.quality!r}")
        if self.dedup and self.within != "medoid":
            raise ConfigError(
                f"dedup re-orders the medoid order; it does not combine with within="
                f"{self.within!r} (the coverage order already passes over near-duplicates)"
            )
        if self.allocation_backend not in BACKENDS:
            raise ConfigError(
                f"allocation_backend must be one of {BACKENDS}, got {self.allocation_backend!r}"
            )

    @classmethod
    def from_options(cls, **options: Any) -> SelectConfig:
        """Build from flat keyword options: PrimitiveConfig fields (k, k_min, k_max, ...)
        and SelectConfig fields side by side."""
        prim_keys = {f.name for f in fields(PrimitiveConfig)}
        own_keys = {f.name for f in fields(cls)} - {"primitives"}
        unknown = sorted(set(options) - prim_keys - own_keys)
        if unknown:
            raise ConfigError(
                f"unknown SIEVE option(s) {unknown}; known: {sorted(prim_keys | own_keys)}"
            )
        prim = PrimitiveConfig(**{k: v for k, v in options.items() if k in prim_keys})
        return cls(primitives=prim, **{k: v for k, v in options.items() if k in own_keys})

    @property
    def method_name(self) -> str:
        """The registered method name this config corresponds to (``sieve``, ablations)."""
        for combination, options in PLUS_COMBINATIONS.items():
            if all(getattr(self, k) == v for k, v in {**_PLUS_OFF, **options}.items()):
                return _with_suffixes(combination, self, within=False)
        name = "sieve"
        if self.task_scope:
            name += "-task-scope"
            if self.scope_text != "exact":
                name += f"-{self.scope_text}"
            if self.task_floor < 1:
                name += "-floor"
            if self.task_floor_cap != "none":
                name += "-capped"
            if self.task_split != "proportional":
                name += f"-{self.task_split}"
            if self.cross_exposure != "pool":
                name += "-local"
        if self.min_support:
            name += "-min-support"
        if self.dedup:
            name += "-dedup"
        if self.quality:
            name += "-quality"
            if self.quality_budget:
                name += "-budget"
                if self.end_state != "pool":
                    name += "-end-state"
        return _with_suffixes(name, self, within=True)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (stored in selection.json)."""
        out = asdict(self)
        out["primitives"] = asdict(self.primitives)
        if out["primitives"].get("k_list") is not None:
            out["primitives"]["k_list"] = list(out["primitives"]["k_list"])
        return out

"""One config per stage, in the paper's order, each field declared once with its rule.

=================  =======================================================================
SegmentConfig      1. cut episodes at gripper flips (:mod:`sieve.stages.segmentation`)
EncodeConfig       2. segment -> vector (an encoder), then PCA (:mod:`sieve.stages.reduction`)
PrimitiveConfig    3. the K search and the clustering (:mod:`sieve.stages.primitives`)
ScopeConfig        SIEVE+: task scopes and how they share the budget
                   (:mod:`sieve.stages.task_scopes`, :mod:`sieve.stages.scoped_allocation`)
QualityConfig      SIEVE+: degraded-episode flags (:mod:`sieve.stages.episode_quality`)
AllocationConfig   5. the exposure greedy (:mod:`sieve.stages.allocation`)
WithinConfig       6. the order inside a bucket (:mod:`sieve.stages.within_bucket`,
                   :mod:`sieve.stages.coverage`)
=================  =======================================================================

Each is a frozen dataclass whose fields carry a :class:`~sieve.stages.params.Param`: kind,
interval or choices, None allowed, the key in ``options=`` and preset files, the ``sieve
select`` flag and its help line. ``__post_init__`` checks the fields against their
declarations, then the config's cross-field rules; every error names the field and its
flag. :class:`sieve.pipeline.config.SelectConfig` is the composition of the seven (and the
seed). The command line's flags, their ranges, the preset keys and the paper's values are
read from these declarations (``tests/cli/test_declared_flags.py`` checks it).

The names a stage accepts (``WEIGHTS``, ``PCA_PRODUCTS``, ...) are declared here too, and
the stage modules import them, so that a choice is listed once. This module is light (it
imports numpy and nothing heavier) because the command line reads it to build its flags.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sieve.errors import ConfigError
from sieve.stages.gripper import parse_gripper_specs
from sieve.stages.params import Interval, check_declared, declare, flag_of, flagged, param

__all__ = [
    "ALLOCATION_BACKENDS",
    "END_STATE_SCALES",
    "KMEANS_BACKENDS",
    "K_SEARCHES",
    "PCA_PRODUCTS",
    "SEED_INTERVAL",
    "STAGE_CONFIGS",
    "WEIGHTS",
    "WITHIN_CHOICES",
    "WITHIN_METHODS",
    "AllocationConfig",
    "EncodeConfig",
    "PrimitiveConfig",
    "QualityConfig",
    "ScopeConfig",
    "SegmentConfig",
    "WithinConfig",
]

#: Exposure weights (:func:`sieve.stages.allocation.allocate`).
WEIGHTS = ("paper", "mean")
#: Lazy-greedy implementations, identical results.
ALLOCATION_BACKENDS = ("auto", "numba", "python")
#: k-means implementations (:mod:`sieve.stages.kmeans`).
KMEANS_BACKENDS = ("auto", "sklearn", "faiss")
#: How the K search runs (:mod:`sieve.stages.primitives`).
K_SEARCHES = ("auto", "exhaustive", "bounded")
#: The arithmetic of the covariance PCA's per-block products.
PCA_PRODUCTS = ("float32", "float64")
#: The paper's within-bucket ranks (:mod:`sieve.stages.within_bucket`).
WITHIN_METHODS = ("medoid", "random", "most-dissimilar")
#: ... plus SIEVE+'s facility-location order (:mod:`sieve.stages.coverage`).
WITHIN_CHOICES = (*WITHIN_METHODS, "coverage")
#: How the end-state signal scales the last state (:mod:`sieve.stages.episode_quality`).
END_STATE_SCALES = ("pool", "task")
#: Every seed SIEVE takes: what numpy's legacy seeding accepts.
SEED_INTERVAL = Interval(0, 2**32 - 1)

_PRIM = "primitives"  # the --help group of the K search, clustering and PCA flags
_ABL = "ablation"  # the paper's ablations
_PLUS = "plus"  # beyond the paper (SIEVE+)
_DATA = "dataset"  # segmentation


@dataclass(frozen=True)
class SegmentConfig:
    """1. How episodes are cut into segments (``sieve segment``, ``sieve select``)."""

    gripper: str | None = param(
        None,
        kind="str",
        none=True,
        flag="--gripper",
        metavar="SPEC",
        group=_DATA,
        help="gripper signal, e.g. action[-1] (default: detected)",
    )
    """End-effector signal spec, e.g. ``action[-1]``, or several joined with ``|`` (two
    hands: each one's flips cut); ``None`` detects it from feature names and motion."""
    threshold: float | None = param(
        None,
        kind="float",
        none=True,
        interval=Interval(-1e12, 1e12),
        key="gripper_threshold",
        flag="--gripper-threshold",
        metavar="X",
        group=_DATA,
        help="closed above X (default: midpoint)",
    )
    """Open/closed threshold; ``None`` uses the midpoint of each signal's range over the dataset."""
    invert: bool = param(
        False,
        kind="bool",
        key="gripper_invert",
        flag="--gripper-invert",
        action="on",
        group=_DATA,
        help="closed below the threshold",
    )
    """Treat values below the threshold as closed (for signals where larger means open).
    Without it a given ``gripper`` is closed above the threshold, and a detected one takes
    its side from its name (``gripper_opening``) or else from the data: the side most
    episodes start on is open."""
    min_hold: int = param(
        5,
        kind="int",
        interval=Interval(1, 1_000_000),
        flag="--min-hold",
        metavar="N",
        group=_DATA,
        help="a flip counts when held N frames",
    )
    """A flip is a boundary only if the new state holds for this many consecutive frames."""

    def __post_init__(self) -> None:
        check_declared(self)
        if self.gripper is not None:
            parse_gripper_specs(self.gripper)


@dataclass(frozen=True)
class EncodeConfig:
    """2. How segments become vectors: the encoder, then the PCA (docs/encoders.md,
    docs/scale.md)."""

    encoder: str = param("proprio", kind="str", flag="--encoder", cli=False, help="segment encoder")
    """Segment encoder for dataset input (``--encoder``, declared with the other encoder
    flags in :mod:`sieve.cli._common`)."""
    encoder_options: dict[str, Any] = field(default_factory=dict, metadata=declare(kind="mapping"))
    """Keyword options of the encoder (JSON-able; the CLI's --camera, --device, ...)."""
    n_components: int = param(
        256,
        kind="int",
        interval=Interval(1, 100_000),
        flag="--n-components",
        metavar="D",
        group=_PRIM,
        help="PCA dimensions",
    )
    """PCA dimensions (fewer when the data has fewer samples or features)."""
    incremental_pca: bool | None = param(None, kind="bool", none=True)
    """None: exact PCA where it fits in memory; True: IncrementalPCA; False: always exact."""
    pca_products: str = param("float32", kind="str", choices=PCA_PRODUCTS)
    """Arithmetic of the covariance PCA's per-block products, "float32" (twice as fast) or
    "float64"; blocks are summed in float64 either way (docs/scale.md)."""
    pca_fit_rows: int | None = param(
        None,
        kind="int",
        none=True,
        interval=Interval(1, 10**12),
        flag="--pca-fit-rows",
        metavar="N",
        group=_PRIM,
        help="fit the PCA on about N segments (default: all)",
    )
    """Fit the PCA axes on a seeded sample of about this many segments (whole row groups
    of a features file that has enough of them, else exactly this many rows) and project
    all of them on those axes; None: fit on every segment (docs/scale.md)."""

    def __post_init__(self) -> None:
        check_declared(self)
        object.__setattr__(self, "encoder_options", dict(self.encoder_options))


@dataclass(frozen=True)
class PrimitiveConfig:
    """3. How primitives are discovered: the K search and the clustering."""

    k: int | None = param(
        None,
        kind="int",
        none=True,
        interval=Interval(1, 100_000),
        flag="--k",
        metavar="K",
        group=_PRIM,
        help="fix the number of primitives K (no search)",
    )
    """Fixed number of primitives K; skips the K search."""
    k_min: int = param(2, kind="int", interval=Interval(2, 100_000), flag="--k-range", cli=False)
    """Smallest candidate K of the search."""
    k_max: int | None = param(
        None, kind="int", none=True, interval=Interval(2, 100_000), flag="--k-range", cli=False
    )
    """Largest candidate K (default: sampled segments // 20)."""
    k_candidates: int | None = param(
        None,
        kind="int",
        none=True,
        interval=Interval(1, 10_000),
        flag="--k-candidates",
        metavar="N",
        group=_PRIM,
        help="K values of the exhaustive grid (default 20)",
    )
    """How many K values, spread uniformly over [k_min, k_max]; None: 20, or the bounded
    search where the pool is large (see ``k_search``). A number always gives the grid."""
    k_list: tuple[int, ...] | None = param(
        None, kind="ints", none=True, interval=Interval(2, 100_000)
    )
    """Explicit candidate K values (overrides the range); stored sorted and distinct."""
    k_sample: float = param(
        0.1,
        kind="float",
        interval=Interval(0.0, 1.0, "right"),
        flag="--k-sample",
        metavar="F",
        group=_PRIM,
        help="K search sample: this fraction",
    )
    """Fraction of episodes sampled for the K search."""
    k_sample_min: int = param(
        1000,
        kind="int",
        interval=Interval(0, 100_000_000),
        flag="--k-sample-min",
        metavar="N",
        group=_PRIM,
        help="K search sample: at least N episodes",
    )
    """... but at least this many episodes (all of them when there are fewer). The paper
    samples 10% of datasets with >= 50K episodes; on a small dataset 10% is a handful of
    episodes and leaves no K range to search (k_max = sampled segments // 20). At the
    paper's scale the floor changes nothing. 0 disables it."""
    kmeans: str = param(
        "auto",
        kind="str",
        choices=KMEANS_BACKENDS,
        flag="--kmeans",
        metavar="NAME",
        group=_PRIM,
        help="auto, sklearn (the paper's) or faiss",
    )
    """"auto" (faiss when installed, else sklearn), "sklearn" (MiniBatchKMeans, the paper's)
    or "faiss" (Lloyd seeded with k-means++: the same inertia, 3-7x faster at scale)."""
    batch_size: int = param(4096, kind="int", interval=Interval(1, 10_000_000))
    """MiniBatchKMeans mini-batch size."""
    k_search: str = param("auto", kind="str", choices=K_SEARCHES)
    """"auto": the bounded search (coarse-to-fine, early stop, capped sample) when nothing
    pins the candidates (no k_max, k_list or k_candidates) and the default k_max exceeds
    BOUNDED_MIN_K_MAX; the exhaustive grid otherwise. "exhaustive" / "bounded" force one."""

    def __post_init__(self) -> None:
        check_declared(self)
        if self.k is not None and self.k_list is not None:
            raise ConfigError(
                f"set either k (fixed, got {self.k}) or k_list (search, got"
                f" {self.k_list!r}), not both"
            )
        if self.k_max is not None and self.k_max < self.k_min:
            raise ConfigError(
                f"{flagged(self, 'k_max')} must be >= k_min ({self.k_min}), got {self.k_max}"
            )
        if self.k_list is not None:
            object.__setattr__(self, "k_list", tuple(sorted({int(v) for v in self.k_list})))


@dataclass(frozen=True)
class ScopeConfig:
    """SIEVE+ (beyond the paper): patterns and the budget per task, and how the task
    scopes share the budget (docs/sieve_plus.md)."""

    task_scope: bool = param(
        False,
        kind="bool",
        flag="--task-scope",
        action="on",
        group=_PLUS,
        variant=True,
        help="patterns and budget per task",
    )
    """Build patterns and split the budget per task (the dataset's task annotation)."""
    scope_text: str = param(
        "exact",
        kind="str",
        choices=("exact", "auto"),
        flag="--scope-text",
        metavar="NAME",
        group=_PLUS,
        variant=True,
        help="task text: exact or auto",
    )
    """How task strings become scopes: "exact" (as given) or "auto" (normalised; rare and
    empty strings placed by structure; scopes from structure when the text does not group
    the episodes; sieve.stages.task_scopes)."""
    task_floor: float = param(
        1.0,
        kind="float",
        interval=Interval(0.0, 1.0),
        flag="--task-floor",
        metavar="F",
        group=_PLUS,
        variant=True,
        help="each task's guaranteed share",
    )
    """The share of its proportional budget each scope is guaranteed; the rest goes to one
    greedy over the buckets of every scope, continuing the exposure objective. 1: the
    budget is split in proportion."""
    task_floor_cap: str = param(
        "none",
        kind="str",
        choices=("none", "equal"),
        flag="--task-floor-cap",
        metavar="NAME",
        group=_PLUS,
        variant=True,
        help="task floor cap: none or equal",
    )
    """"equal" caps the share task_floor guarantees at the equal share (budget / scopes):
    only scopes larger than average give budget to the greedy over every scope's buckets."""
    task_split: str = param(
        "proportional",
        kind="str",
        choices=("proportional", "sqrt"),
        flag="--task-split",
        metavar="NAME",
        group=_PLUS,
        variant=True,
        help="task split: proportional or sqrt",
    )
    """How the budget is split over scopes: "proportional" (by episode count) or "sqrt" (by
    its square root, at least half the proportional share;
    sieve.stages.scoped_allocation.sqrt_split)."""
    cross_exposure: str = param(
        "pool",
        kind="str",
        choices=("pool", "task"),
        flag="--cross-exposure",
        metavar="NAME",
        group=_PLUS,
        variant=True,
        help="cross-task exposure: pool or task",
    )
    """With task_floor below 1 or task_floor_cap "equal", what that greedy counts as already
    seen: "pool" (a primitive or transition in any task's kept episodes) or "task" (only in
    the same task's)."""

    def __post_init__(self) -> None:
        check_declared(self)
        needs_scope = [
            ("task_floor", self.task_floor < 1),
            ("task_floor_cap", self.task_floor_cap != "none"),
            ("task_split", self.task_split != "proportional"),
        ]
        for name, changed in needs_scope:
            if changed and not self.task_scope:
                raise ConfigError(
                    f"{flagged(self, name)} shares the budget between task scopes; it needs"
                    f" {flagged(self, 'task_scope')}"
                )
        greedy = self.task_floor < 1 or self.task_floor_cap != "none"
        if self.task_split != "proportional" and greedy:
            raise ConfigError(
                f"{flagged(self, 'task_split')} sqrt already moves budget between tasks; it"
                f" does not combine with {flag_of(self, 'task_floor')} below 1 or"
                f" {flag_of(self, 'task_floor_cap')} equal"
            )
        if self.cross_exposure != "pool" and not greedy:
            raise ConfigError(
                f"{flagged(self, 'cross_exposure')} changes the greedy that spends the budget"
                " above each task's floor; with task_floor 1 there is none: give"
                f" {flag_of(self, 'task_floor')} below 1 or {flag_of(self, 'task_floor_cap')}"
                " equal"
            )


@dataclass(frozen=True)
class QualityConfig:
    """SIEVE+ (beyond the paper): the degraded-episode guard (docs/sieve_plus.md)."""

    cutoff: float = param(
        0.0,
        kind="float",
        interval=Interval(0.0, 1_000.0),
        key="quality",
        flag="--quality",
        metavar="Z",
        group=_PLUS,
        variant=True,
        help="rough or long episodes last (z-score cutoff)",
    )
    """Inside a bucket, take last the episodes whose action roughness or duration is more
    than this many robust z-scores above their task's; 0: off."""
    budget: bool = param(
        False,
        kind="bool",
        key="quality_budget",
        flag="--quality-budget",
        action="on",
        group=_PLUS,
        variant=True,
        help="with --quality: flagged episodes lose budget",
    )
    """Flagged episodes also lose budget, not only their place in a bucket: they do not
    count towards a bucket's size or support and are filled last; adds the timeout, stall,
    end-state and recorded-outcome signals (sieve.stages.episode_quality)."""
    end_state: str = param(
        "pool",
        kind="str",
        choices=END_STATE_SCALES,
        flag="--end-state",
        metavar="NAME",
        group=_PLUS,
        variant=True,
        help="end-state scale: pool or task",
    )
    """With the quality budget, how the end-state signal scales the last state: by each
    dimension's spread over the whole pool ("pool") or within the task ("task", which
    catches attempts that break off)."""
    column_memory_gb: float = param(
        4.0,
        kind="float",
        interval=Interval(0.0, 1e6),
        flag="--column-memory",
        metavar="GB",
        group=_PRIM,
        help="columns kept from the first read for the later stages, GB",
    )
    """Dataset input: memory (GB) for keeping the state, action and outcome columns from
    the segmentation's read, so that the encoder and the quality stage do not read the
    dataset again (0: they read again; without the quality stage at most 1 GiB is kept,
    sieve.pipeline.run.SHARED_READ_BYTES). The same selection either way (docs/scale.md)."""

    def __post_init__(self) -> None:
        check_declared(self)
        if self.budget and not self.cutoff:
            raise ConfigError(
                f"{flagged(self, 'budget')} moves budget away from the episodes"
                f" {flag_of(self, 'cutoff')} flags; give a {flag_of(self, 'cutoff')} cutoff too"
                " (sieve-plus uses 3)"
            )
        if self.end_state != "pool" and not self.budget:
            raise ConfigError(
                f"{flagged(self, 'end_state')} changes the end-state signal of"
                f" {flag_of(self, 'budget')}; give {flag_of(self, 'budget')} (and a"
                f" {flag_of(self, 'cutoff')} cutoff) too"
            )


@dataclass(frozen=True)
class AllocationConfig:
    """5. The exposure objective and its greedy (docs/method.md, section 5)."""

    weights: str = param(
        "paper",
        kind="str",
        choices=WEIGHTS,
        flag="--weights",
        metavar="NAME",
        group=_ABL,
        help="exposure weights: paper or mean",
    )
    """Exposure weights: "paper" (q / |P|) or "mean" (q / mean q per term type)."""
    transitions: bool = param(
        True,
        kind="bool",
        flag="--no-transitions",
        action="off",
        group=_ABL,
        variant=True,
        help="ablation: drop the transition term",
    )
    """Keep the transition term of the objective (False: the --no-transitions ablation)."""
    primitive_terms: bool = param(
        True,
        kind="bool",
        flag="--no-primitives",
        action="off",
        group=_ABL,
        variant=True,
        help="ablation: drop the primitive term",
    )
    """Keep the primitive term of the objective (False: the --no-primitives ablation)."""
    min_support: float = param(
        0.0,
        kind="float",
        interval=Interval(0.0, 1.0, "left"),
        flag="--min-support",
        metavar="F",
        group=_PLUS,
        variant=True,
        help="fill buckets under F x the task's size last",
    )
    """SIEVE+: buckets under max(2, this x the task's episodes) are filled last."""
    backend: str = param("auto", kind="str", choices=ALLOCATION_BACKENDS, key="allocation_backend")
    """Lazy greedy implementation: "auto", "numba" or "python" (identical results)."""

    def __post_init__(self) -> None:
        check_declared(self)
        if not (self.transitions or self.primitive_terms):
            raise ConfigError(
                "transitions=False and primitive_terms=False together leave the exposure"
                f" objective empty; use at most one of {flagged(self, 'transitions')} and"
                f" {flagged(self, 'primitive_terms')}"
            )


@dataclass(frozen=True)
class WithinConfig:
    """6. Which episodes a bucket keeps (docs/method.md, section 6)."""

    order: str = param(
        "medoid",
        kind="str",
        choices=WITHIN_CHOICES,
        key="within",
        flag="--within",
        metavar="NAME",
        group=_ABL,
        variant=True,
        help="medoid, random, most-dissimilar, coverage",
    )
    """"medoid" (the paper's: closest to the bucket's medoid first), "random",
    "most-dissimilar" or, beyond the paper, "coverage" (facility location, SIEVE+)."""
    dedup: float = param(
        0.0,
        kind="float",
        interval=Interval(0.0, 1.0, "left"),
        flag="--dedup",
        metavar="R",
        group=_PLUS,
        variant=True,
        help="defer near-duplicates",
    )
    """SIEVE+: defer near-duplicates closer than this x the bucket's median medoid distance;
    0 keeps the paper's medoid order."""

    def __post_init__(self) -> None:
        check_declared(self)
        if self.dedup and self.order != "medoid":
            raise ConfigError(
                f"{flagged(self, 'dedup')} re-orders the medoid order; it does not combine"
                f" with {flagged(self, 'order')} {self.order} (the coverage order already"
                " passes over near-duplicates)"
            )


#: SelectConfig's attribute -> its stage config, in the paper's order.
STAGE_CONFIGS: dict[str, type[Any]] = {
    "segment": SegmentConfig,
    "encode": EncodeConfig,
    "primitives": PrimitiveConfig,
    "scope": ScopeConfig,
    "quality": QualityConfig,
    "allocation": AllocationConfig,
    "within": WithinConfig,
}

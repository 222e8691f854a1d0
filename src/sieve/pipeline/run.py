"""The SIEVE pipeline after segmentation: PCA, primitives, patterns, allocation, medoids.

Three entry points with the same reach and the same result (:class:`SelectionRun`):

- :func:`select_from_dataset` - a LeRobot dataset on disk: segment it, encode every
  segment (``config.encoder``), then select;
- :func:`select_from_features` - precomputed segment features (a parquet file or a
  :class:`~sieve.features.table.SegmentFeatures`);
- :func:`select_from_arrays` - plain arrays: one feature row per segment plus its episode
  and segment index.

>>> from sieve.pipeline.run import SelectConfig, select_from_features
>>> run = select_from_features("segments.parquet", 0.5, config=SelectConfig(seed=0))
>>> run.selected[:5], run.k
>>> run.write("out/")            # selection.json, episodes.parquet, segments.parquet

Budgets are a fraction of the pool in (0, 1] or an integer episode count
(:func:`resolve_budget`).
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa

from sieve.errors import ConfigError
from sieve.features.table import SegmentFeatures
from sieve.io.kept_columns import KeptColumnsReader
from sieve.pipeline.auto_features import FeatureSwitch, choose_features, wants_auto
from sieve.pipeline.config import SelectConfig, parse_budget, resolve_budget
from sieve.pipeline.memory import release_free_memory, without_huge_page_advice
from sieve.pipeline.reuse import keep, reuse_key, take
from sieve.stages.allocation import allocate, exposure
from sieve.stages.configs import (
    AllocationConfig,
    EncodeConfig,
    PrimitiveConfig,
    QualityConfig,
    ScopeConfig,
    WithinConfig,
)
from sieve.stages.episode_quality import (
    QualitySignals,
    flag_episodes,
    read_quality_signals,
    rough_or_long,
)
from sieve.stages.patterns import Patterns, build_patterns
from sieve.stages.within_bucket import (
    WithinBucketResult,
    dedup_ranks,
    demote,
    rank_within_buckets,
)

if TYPE_CHECKING:
    from sieve.features.stream import StreamedFeatures
    from sieve.io.protocol import DatasetReader
    from sieve.methods.base import MethodResult
    from sieve.stages.primitives import PrimitiveResult
    from sieve.stages.reduction import ReductionResult
    from sieve.stages.segmentation import SegmentationConfig
    from sieve.stages.setup_warnings import SetupChecks
    from sieve.stages.task_scopes import Scopes

__all__ = [
    "SelectConfig",
    "SelectionRun",
    "parse_budget",
    "resolve_budget",
    "select_from_arrays",
    "select_from_dataset",
    "select_from_features",
]

log = logging.getLogger(__name__)

#: Segment features up to this size (float32) that a run computes stay in memory and go
#: to the PCA from there, besides being written to the embedding store (``--out``): the
#: proprio encoder's at 1,000,000 episodes are 0.9 GB, and writing them, reading them back
#: and streaming them twice through the PCA took longer than encoding them (issue 39).
KEEP_FEATURES_BYTES = 2 * 1024**3

#: ``on_stage(name)`` is called as each stage starts (the CLI prints it).
StageCallback = Callable[[str], None]
#: tqdm-like factory ``progress(desc=..., total=..., unit=...)`` for long loops.
ProgressFactory = Callable[..., Any]

#: Memory for the state and action kept from the segmentation's read for the proprio
#: encoder's (the paper method, without the quality stage): 1 GiB holds about 350K
#: episodes of 50 frames of an 8-dim state and a 7-dim action in float32. With a row group
#: per episode each walk of 100K episodes costs about 5 s of CPU, with a file per episode
#: (LeRobot v2.1) each walk of 20K episodes about 14 s. A million such episodes (3 GB) are
#: read twice instead, within the 4 GB a run of that size is meant to take.
SHARED_READ_BYTES = 2**30


# ---- result --------------------------------------------------------------------------------


@dataclass(eq=False)
class SelectionRun:
    """The outcome of one SIEVE selection, with everything needed to inspect it."""

    selected: np.ndarray  # sorted int64 episode indices kept
    episodes: pa.Table  # one row per episode (see ARCHITECTURE "Output files")
    segments: pa.Table  # one row per segment with its primitive id
    k: int
    k_curve: list[dict[str, float]]
    patterns: Patterns
    allocation: np.ndarray  # (P,) episodes kept per bucket
    config: SelectConfig
    budget: float | int  # as given
    budget_episodes: int
    method: str = "sieve"
    dataset: dict[str, Any] | None = None
    timings: dict[str, float] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    tasks: dict[int, str] | None = None  # episode -> task text, when the dataset is known

    @property
    def num_episodes(self) -> int:
        return int(self.episodes.num_rows)

    @property
    def pattern_distribution(self) -> dict[str, list[dict[str, Any]]]:
        return {
            "before": self.patterns.distribution(),
            "after": self.patterns.distribution(self.allocation),
        }

    def info(self) -> dict[str, Any]:
        """JSON-able extras for selection.json."""
        return {
            "k": int(self.k),
            "k_curve": self.k_curve,
            "pattern_distribution": self.pattern_distribution,
            "num_patterns": self.patterns.num_patterns,
            "num_transitions": int(self.patterns.transitions.shape[0]),
            **self.extra,
        }

    def to_method_result(self) -> MethodResult:
        from sieve.methods.base import MethodResult

        return MethodResult(
            selected=self.selected, episodes=self.episodes, info=self.info(), segments=self.segments
        )

    def write(self, out_dir: str | os.PathLike[str]) -> Path:
        """Write selection.json, timings.json, episodes.parquet, segments.parquet atomically."""
        from sieve.io.selection_files import write_selection

        return write_selection(
            out_dir,
            self.to_method_result(),
            method=self.method,
            budget=self.budget,
            seed=self.config.seed,
            config=self.config.to_dict(),
            dataset=self.dataset,
            timings=self.timings,
            budget_episodes=self.budget_episodes,
            tasks=self.tasks,
        )

    def summary(self) -> dict[str, Any]:
        """Numbers for a one-screen summary."""
        return {
            "episodes_before": self.num_episodes,
            "episodes_after": int(self.selected.size),
            "k": int(self.k),
            "patterns": self.patterns.num_patterns,
            "patterns_kept": int((self.allocation > 0).sum()),
            "seconds": float(sum(v for k, v in self.timings.items() if "." not in k)),
        }


# ---- pipeline ------------------------------------------------------------------------------


class _Clock:
    def __init__(self, on_stage: StageCallback | None) -> None:
        self.timings: dict[str, float] = {}
        self.on_stage = on_stage

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        if self.on_stage is not None:
            self.on_stage(name)
        log.debug("stage %s", name)
        t0 = time.perf_counter()
        try:
            yield
        finally:
            release_free_memory()  # what the stage freed is not held through the next
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0


def _config_of(config: SelectConfig | None) -> SelectConfig:
    if config is None:
        return SelectConfig()
    if not isinstance(config, SelectConfig):
        raise ConfigError(f"config must be a SelectConfig, got {type(config).__name__}")
    return config


@dataclass(frozen=True)
class _KFitBar:
    """The k-means bar's callbacks (all None without a progress factory): fits done (the
    total can shrink: the bounded K search stops early), the K being fitted, close."""

    update: Callable[[int, int], None] | None = None
    candidate: Callable[[int], None] | None = None
    close: Callable[[], None] | None = None


def _kfit_progress(progress: ProgressFactory | None) -> _KFitBar:
    """The k-means bar (shown once the first fit reports), as :class:`_KFitBar`."""
    if progress is None:
        return _KFitBar()
    bar: dict[str, Any] = {}

    def _bar(total: int | None) -> Any:
        if "bar" not in bar:
            bar["bar"] = progress(desc="k-means", total=total, unit="fit")
            bar["done"] = 0
        return bar["bar"]

    def update(done: int, total: int) -> None:
        b = _bar(total)
        if getattr(b, "total", total) != total:
            b.total = total
        b.update(done - bar["done"])
        bar["done"] = done

    def candidate(k: int) -> None:
        b = _bar(None)
        if hasattr(b, "set_postfix_str"):
            b.set_postfix_str(f"K={k}")

    def close() -> None:
        if "bar" in bar:
            bar["bar"].close()

    return _KFitBar(update, candidate, close)


def _pca_progress(progress: ProgressFactory | None, total: int) -> tuple[Any, Any]:
    """A bar per PCA pass (fit, project) over the segment rows."""
    if progress is None:
        return None, None
    bars: dict[str, list[Any]] = {}  # phase -> [bar, rows shown]

    def update(phase: str, done: int, total_rows: int) -> None:
        if phase not in bars:
            for bar, _ in bars.values():
                bar.close()
            bars[phase] = [progress(desc=f"PCA {phase}", total=total_rows, unit="seg"), 0]
        entry = bars[phase]
        entry[0].update(done - entry[1])
        entry[1] = done

    def close() -> None:
        for bar, _ in bars.values():
            bar.close()

    del total
    return update, close


def _check_inputs(
    features: SegmentFeatures | StreamedFeatures,
    config: SelectConfig,
    tasks: Mapping[int, str] | None,
    reader: DatasetReader | None,
) -> None:
    """What the config needs beyond the features, checked before any stage runs."""
    if config.quality.cutoff > 0 and reader is None:
        raise ConfigError(
            "quality (--quality, sieve-plus) reads each episode's actions: give the DATASET"
            " (with --features, pass it too)"
        )
    if config.scope.task_scope and tasks is None:
        raise ConfigError(
            "task_scope (--task-scope, sieve-plus) needs the dataset's task annotation: give"
            " the DATASET (with --features, pass it too)"
        )
    k_fixed = config.primitives.k
    if k_fixed is not None and k_fixed > features.num_segments:
        raise ConfigError(
            f"k={k_fixed} is larger than the number of segments ({features.num_segments}); "
            f"choose k <= {features.num_segments} (--k {features.num_segments})"
        )


def _stage_pca(
    features: SegmentFeatures | StreamedFeatures,
    encode: EncodeConfig,
    seed: int,
    clock: _Clock,
    progress: ProgressFactory | None,
) -> ReductionResult:
    """Stage 2: PCA of the segment features (sieve.stages.reduction)."""
    from sieve.stages.reduction import pca_method, reduce_features

    pca_update, pca_close = _pca_progress(progress, features.num_segments)
    with clock.stage("pca"):
        try:
            red = reduce_features(
                features,
                n_components=encode.n_components,
                method=pca_method(encode.incremental_pca, features.dim),
                products=encode.pca_products,
                progress=pca_update,
                fit_rows=encode.pca_fit_rows,
                seed=seed,
            )
        finally:
            if pca_close is not None:
                pca_close()
    for name, seconds in red.timings.items():
        clock.timings[f"pca.{name}"] = float(seconds)
    return red


def _stage_primitives(
    z: np.ndarray,
    features: SegmentFeatures | StreamedFeatures,
    primitives: PrimitiveConfig,
    seed: int,
    clock: _Clock,
    progress: ProgressFactory | None,
) -> PrimitiveResult:
    """Stage 3: the K search and the primitives (sieve.stages.primitives)."""
    from sieve.stages.primitives import discover_primitives

    bar = _kfit_progress(progress)
    with clock.stage("primitives"):
        try:
            prim = discover_primitives(
                z,
                features.episode_index,
                primitives,
                seed=seed,
                progress=bar.update,
                on_candidate=bar.candidate,
            )
        finally:
            if bar.close is not None:
                bar.close()
    for name, seconds in prim.timings.items():
        clock.timings[f"primitives.{name}"] = float(seconds)
    return prim


@dataclass
class _Scopes:
    """Who belongs with whom: the task of each episode position, and the scopes."""

    task_names: list[str]
    task_id: np.ndarray  # (N,) int64 id of the task string (0 for all without tasks)
    scope: np.ndarray  # (N,) int64 scope id (0 for all without task_scope)
    resolved: Scopes | None = None  # sieve.stages.task_scopes' scopes, with task_scope


def _stage_scopes(
    z: np.ndarray,
    offsets: np.ndarray,
    episodes: np.ndarray,
    tasks: Mapping[int, str] | None,
    scope: ScopeConfig,
    seed: int,
    clock: _Clock,
) -> _Scopes:
    """SIEVE+: the task of every episode, and the scopes made from them
    (sieve.stages.task_scopes)."""
    n_eps = episodes.size
    task_names: list[str] = ["" for _ in range(n_eps)]
    task_id = np.zeros(n_eps, dtype=np.int64)
    if tasks is not None:
        task_names = [tasks.get(int(e), "") for e in episodes]
        task_id = np.unique(np.asarray(task_names, dtype=object), return_inverse=True)[1]
        task_id = task_id.astype(np.int64)
    out = _Scopes(task_names, task_id, np.zeros(n_eps, dtype=np.int64))
    if scope.task_scope:
        from sieve.stages.task_scopes import episode_vectors, resolve_scopes

        with clock.stage("scopes"):
            vectors = episode_vectors(z, offsets) if scope.scope_text == "auto" else None
            out.resolved = resolve_scopes(task_names, vectors, mode=scope.scope_text, seed=seed)
        out.scope = out.resolved.scope
    return out


@dataclass
class _QualityFlags:
    """What the quality stage found (SIEVE+): the episodes it flags, why, and the counts
    for ``selection.json``; all None when the stage is off."""

    flagged: np.ndarray | None = None  # (N,) bool per episode position
    reasons: list[str] | None = None  # per episode position, with the quality budget
    info: dict[str, Any] | None = None
    costs_budget: bool = False  # the quality budget: the allocation fills them last

    @property
    def last_in_allocation(self) -> np.ndarray | None:
        """The flags the allocation fills last (with the quality budget), else None."""
        return self.flagged if self.costs_budget else None


def _stage_quality(
    reader: DatasetReader | None,
    episodes: np.ndarray,
    scopes: _Scopes,
    quality: QualityConfig,
    columns: dict[str, str | None],
    clock: _Clock,
    signals: QualitySignals | None = None,
) -> _QualityFlags:
    """SIEVE+: the episodes the quality guard flags, their reasons and the counts (from
    ``signals`` where the dataset was read for them already, else reading ``columns``:
    :func:`_quality_columns`). With task scopes a flag is relative to the episode's scope,
    else to its task."""
    if quality.cutoff <= 0:
        return _QualityFlags()
    assert reader is not None  # _check_inputs refuses quality without the dataset
    with clock.stage("quality"):
        if quality.budget:
            if signals is None:
                signals = read_quality_signals(reader, episodes, extended=True, **columns)
            report = flag_episodes(
                signals,
                scopes.scope if scopes.resolved is not None else scopes.task_id,
                cutoff=quality.cutoff,
                end_state=quality.end_state,
            )
            return _QualityFlags(report.flagged, report.reasons, report.info, costs_budget=True)
        try:
            flagged, info = rough_or_long(
                reader,
                episodes,
                scopes.task_id,
                cutoff=quality.cutoff,
                column=columns["column"],
                signals=signals,
            )
        except ValueError as exc:
            raise ConfigError(str(exc)) from exc
        return _QualityFlags(flagged, None, info)


def _quality_columns(encode: EncodeConfig) -> dict[str, str | None]:
    """The state and action columns the quality stage reads: those the proprio encoder was
    told to describe (``--state`` / ``--action``), else the dataset's usual names."""
    options = encode.encoder_options or {}
    state, action = options.get("state"), options.get("action")
    return {
        "state": state if isinstance(state, str) else None,
        "column": action if isinstance(action, str) else None,
    }


@dataclass
class _Buckets:
    """The allocation's answer per episode position: its bucket, that bucket's size and
    budget, and the per-scope summary where the allocation was scoped (SIEVE+)."""

    bucket: np.ndarray  # (N,) int64 bucket id
    size: np.ndarray  # (N,) episodes in the bucket
    budget: np.ndarray  # (N,) episodes the bucket keeps
    scopes_info: list[dict[str, Any]] | None = None


def _objective(allocation: AllocationConfig) -> dict[str, Any]:
    """The exposure objective's keyword options (allocate, exposure)."""
    return {
        "weights": allocation.weights,
        "primitives": allocation.primitive_terms,
        "transitions": allocation.transitions,
    }


def _stage_allocation(
    prim: PrimitiveResult,
    pats: Patterns,
    offsets: np.ndarray,
    episodes: np.ndarray,
    budget_n: int,
    scopes: _Scopes,
    quality: _QualityFlags,
    allocation: AllocationConfig,
    scope: ScopeConfig,
    seed: int,
    clock: _Clock,
) -> _Buckets:
    """Stage 5: episodes per bucket; scoped by task, with the rare-pattern guard or the
    quality budget (SIEVE+) when the configs ask for them."""
    alloc_options = {**_objective(allocation), "backend": allocation.backend}
    with clock.stage("allocation"):
        if not (scope.task_scope or allocation.min_support > 0 or quality.costs_budget):
            alloc = allocate(pats, budget_n, **alloc_options)
            bucket = pats.bucket_of_episode
            return _Buckets(bucket, pats.bucket_sizes[bucket], alloc[bucket])
        from sieve.stages.scoped_allocation import scoped_allocation

        scoped = scoped_allocation(
            prim.labels,
            offsets,
            episodes,
            scopes.scope,
            budget_n,
            num_primitives=prim.k,
            min_support=allocation.min_support,
            patterns=pats,
            flagged=quality.last_in_allocation,
            tie_seed=seed if scope.scope_text == "auto" else None,
            floor=scope.task_floor,
            floor_cap=scope.task_floor_cap,
            cross_exposure=scope.cross_exposure,
            split=scope.task_split,
            **alloc_options,
        )
        if scopes.resolved is not None:
            for row in scoped.scopes:
                row["task"] = scopes.resolved.names[int(row["scope"])]
        return _Buckets(scoped.bucket, scoped.size, scoped.budget, scoped.scopes)


@dataclass
class _Ranking:
    """The order inside every bucket: the medoid ranking (distance, similarity), the final
    rank (kept if rank < the bucket's budget) and the near-duplicate flags (dedup)."""

    within: WithinBucketResult
    rank: np.ndarray  # (N,) final rank inside the bucket
    duplicate: np.ndarray | None = None  # (N,) near-duplicate flags, with dedup


def _stage_within(
    z: np.ndarray,
    offsets: np.ndarray,
    buckets: _Buckets,
    quality_flag: np.ndarray | None,
    within_config: WithinConfig,
    seed: int,
    clock: _Clock,
) -> _Ranking:
    """Stage 6: the order inside each bucket (medoid, or an ablation or SIEVE+ order)."""
    bucket, bucket_budget = buckets.bucket, buckets.budget
    with clock.stage("within_bucket"):
        coverage = within_config.order == "coverage"
        method = "medoid" if coverage else within_config.order
        within = rank_within_buckets(z, offsets, bucket, method=method, seed=seed)
        rank = within.rank
        duplicate = None
        if within_config.dedup > 0:
            rank, duplicate = dedup_ranks(
                z, offsets, bucket, rank, within.distance, bucket_budget, ratio=within_config.dedup
            )
        if coverage:
            from sieve.stages.coverage import coverage_ranks

            rank = coverage_ranks(
                z, offsets, bucket, rank, bucket_budget, last=quality_flag, seed=seed
            )
        if quality_flag is not None:
            rank = demote(rank, bucket, quality_flag)
    return _Ranking(within, rank, duplicate)


def _episodes_table(
    features: SegmentFeatures | StreamedFeatures,
    labels: np.ndarray,
    columns: dict[str, np.ndarray],
    extra: dict[str, tuple[Any, Any]],
) -> pa.Table:
    """``episodes.parquet``: the standard columns, then the optional ones given."""
    offsets = features.offsets
    pattern_col = pa.ListArray.from_arrays(
        pa.array(offsets.astype(np.int32), type=pa.int32()),
        pa.array(labels.astype(np.int64), type=pa.int64()),
    )
    types = {"distance": pa.float64(), "similarity": pa.float64(), "selected": pa.bool_()}
    table = pa.table(
        {
            "episode_index": pa.array(features.episodes, type=pa.int64()),
            "pattern": pattern_col,
            "num_segments": pa.array(features.lengths.astype(np.int64), type=pa.int64()),
            **{
                name: pa.array(values, type=types.get(name, pa.int64()))
                for name, values in columns.items()
            },
        }
    )
    for name, (values, typ) in extra.items():
        if values is not None:
            table = table.append_column(name, pa.array(values, type=typ))
    return table


def _run_info(
    red: ReductionResult,
    prim: PrimitiveResult,
    pats: Patterns,
    alloc: np.ndarray,
    features: SegmentFeatures | StreamedFeatures,
    config: SelectConfig,
    scope_source: dict[str, Any] | None,
    buckets: _Buckets,
    quality: _QualityFlags,
    checks: SetupChecks,
    switch: FeatureSwitch | None,
) -> dict[str, Any]:
    """What ``selection.json`` records of the run beyond the selection itself: the stages'
    numbers, the setup checks and a switch of ``--proprio-features auto``."""
    from sieve.stages.kmeans import resolve_backend

    z = red.z
    objective = _objective(config.allocation)
    extra: dict[str, Any] = {
        "exposure": {
            "selected": exposure(pats, alloc, **objective),
            "all": exposure(pats, pats.bucket_sizes, **objective),
        },
        "pca": {
            "method": red.method,
            "products": red.products,
            "block_rows": int(red.block_rows),
            "fit_rows": int(red.fit_rows),
            "fit_sample": red.fit_sample,
            "n_components": int(z.shape[1]),
            # a share: rounding in the eigen-decomposition can sum it to 1 + 1e-7
            "explained_variance": min(1.0, float(np.sum(red.explained_variance_ratio))),
        },
        "k_sample_episodes": int(prim.sample_episodes.size),
        "kmeans": resolve_backend(config.primitives.kmeans),
        "num_segments": features.num_segments,
        "feature_dim": features.dim,
    }
    if buckets.scopes_info is not None:
        extra["scopes"] = buckets.scopes_info
    if scope_source is not None:
        extra["scope_source"] = scope_source
    if quality.info is not None:
        extra["quality"] = quality.info
    extra.update(checks.info())
    if switch is not None:
        extra["proprio_features"] = switch.info()
    return extra


def _selection_episodes_table(
    features: SegmentFeatures | StreamedFeatures,
    labels: np.ndarray,
    buckets: _Buckets,
    ranking: _Ranking,
    keep: np.ndarray,
    quality: _QualityFlags,
    scope: np.ndarray | None,
) -> pa.Table:
    """``episodes.parquet`` of a run: the placement and selection of every episode, plus the
    near-duplicate, quality and scope columns where the run has them."""
    return _episodes_table(
        features,
        labels,
        {
            "bucket": buckets.bucket,
            "bucket_size": buckets.size,
            "bucket_budget": buckets.budget.astype(np.int64),
            "rank": ranking.rank,
            "distance": ranking.within.distance,
            "similarity": ranking.within.similarity,
            "selected": keep,
        },
        {
            "near_duplicate": (ranking.duplicate, pa.bool_()),
            "quality_flag": (quality.flagged, pa.bool_()),
            "quality_reason": (quality.reasons, pa.string()),
            "scope": (scope, pa.int64()),
        },
    )


def _structural_scopes(
    scopes: _Scopes,
    tasks: Mapping[int, str] | None,
    z: np.ndarray,
    offsets: np.ndarray,
    seed: int,
) -> Callable[[np.ndarray], np.ndarray] | None:
    """Where the task text is there but does not group the episodes (near-unique strings,
    many empty), what stands in for the tasks in the session check: the structural task
    scopes (sieve.stages.task_scopes), those of the run where it made them, else made when
    the check asks, for the episodes it scores; None where the text groups the episodes or
    there is none."""
    from sieve.stages.task_scopes import structural_scopes_at

    if tasks is None or _text_groups(scopes) is not False:
        return None
    resolved = scopes.resolved
    if resolved is not None and resolved.info.get("source") == "structure":
        return lambda positions: resolved.scope[positions]
    return lambda positions: structural_scopes_at(z, offsets, positions, seed)


def _text_groups(scopes: _Scopes) -> bool | None:
    """:func:`sieve.stages.task_scopes.text_groups` of the run's task strings, read off
    the automatic scopes where the run made them (they answered the same question from the
    same strings: normalising a million strings again costs about a second)."""
    from sieve.stages.task_scopes import text_groups

    resolved = scopes.resolved
    if resolved is None or resolved.info.get("mode") != "auto":
        return text_groups(scopes.task_names)
    if resolved.info["empty"] == len(scopes.task_names):
        return None  # no string at all: no text to judge
    return bool(resolved.info["source"] == "text")


def _stage_checks(
    prim: PrimitiveResult,
    z: np.ndarray,
    features: SegmentFeatures | StreamedFeatures,
    segments: pa.Table | None,
    reader: DatasetReader | None,
    tasks: Mapping[int, str] | None,
    scopes: _Scopes,
    config: SelectConfig,
    clock: _Clock,
) -> SetupChecks:
    """The setup warnings (sieve.stages.setup_warnings) and the numbers behind them, for
    ``selection.json``; they report only (only ``--proprio-features auto`` looks at them,
    see sieve.pipeline.auto_features)."""
    from sieve.stages.setup_warnings import setup_checks

    with clock.stage("checks"):
        return setup_checks(
            prim.labels,
            features.offsets,
            features.episodes,
            k=int(prim.k),
            k_curve=prim.k_curve,
            searched=config.primitives.k is None,
            num_primitives=int(prim.k),
            segments=segments,
            reader=reader,
            task_id=scopes.task_id if tasks is not None else None,
            structure=_structural_scopes(scopes, tasks, z, features.offsets, config.seed),
            seed=config.seed,
        )


@dataclass
class _Found:
    """What the stages up to the setup checks found on one set of segment features."""

    features: SegmentFeatures | StreamedFeatures
    red: ReductionResult
    prim: PrimitiveResult
    scopes: _Scopes
    checks: SetupChecks


def _find_primitives(
    features: SegmentFeatures | StreamedFeatures,
    config: SelectConfig,
    clock: _Clock,
    progress: ProgressFactory | None,
    segments: pa.Table | None,
    reader: DatasetReader | None,
    tasks: Mapping[int, str] | None,
) -> _Found:
    """PCA, primitives, task scopes and the setup checks of ``features``."""
    _check_inputs(features, config, tasks, reader)
    seed = config.seed
    red = _stage_pca(features, config.encode, seed, clock, progress)
    prim = _stage_primitives(red.z, features, config.primitives, seed, clock, progress)
    offsets, episodes = features.offsets, features.episodes
    scopes = _stage_scopes(red.z, offsets, episodes, tasks, config.scope, seed, clock)
    checks = _stage_checks(prim, red.z, features, segments, reader, tasks, scopes, config, clock)
    return _Found(features, red, prim, scopes, checks)


def _found_with_features(
    features: SegmentFeatures | StreamedFeatures,
    config: SelectConfig,
    encode: Callable[[SelectConfig], SegmentFeatures | StreamedFeatures] | None,
    *found_with: Any,
) -> tuple[_Found, SelectConfig, FeatureSwitch | None]:
    """What :func:`_find_primitives` finds on ``features`` (``found_with``: its arguments
    after the config), or with ``--proprio-features auto`` and primitives that follow
    sessions what it finds on motion features (sieve.pipeline.auto_features); without
    ``encode`` (the features were given, not encoded here) there is nothing to switch."""
    first = _find_primitives(features, config, *found_with)
    if encode is None:
        return first, config, None
    return choose_features(
        config,
        first,
        lambda found: found.checks,
        lambda motion: _find_primitives(encode(motion), motion, *found_with),
    )


#: What :func:`_found_with_features` gives: the structure, the config it was found with
#: (motion features after an ``auto`` switch) and the switch.
_FoundRun = tuple[_Found, SelectConfig, FeatureSwitch | None]


def _k_curve_rows(k_curve: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The K search's curve as JSON-able rows: ``k`` an int, every other value a float."""
    return [{k: float(v) if k != "k" else int(v) for k, v in e.items()} for e in k_curve]


@dataclass(frozen=True)
class _Steps:
    """What the SIEVE+ stages and the last two stages of the paper gave, for the tables."""

    scopes: _Scopes
    quality: _QualityFlags
    buckets: _Buckets
    ranking: _Ranking


@dataclass
class _Tables:
    """What the selection keeps, as ``selection.json`` and the tables record it."""

    selected: np.ndarray  # sorted int64 episode indices kept
    allocation: np.ndarray  # (P,) episodes kept per pattern
    episodes: pa.Table
    segments: pa.Table
    scope_source: dict[str, Any] | None  # how the scopes were made, when not by exact text


def _stage_tables(
    features: SegmentFeatures | StreamedFeatures,
    prim: PrimitiveResult,
    pats: Patterns,
    steps: _Steps,
    segments: pa.Table | None,
    config: SelectConfig,
    clock: _Clock,
) -> _Tables:
    """The kept episodes (rank inside the bucket below its budget) and the output tables."""
    scopes, quality, buckets, ranking = steps.scopes, steps.quality, steps.buckets, steps.ranking
    with clock.stage("tables"):
        keep = ranking.rank < buckets.budget
        # episodes kept per pattern (whatever the buckets were scoped by)
        alloc = np.bincount(pats.bucket_of_episode[keep], minlength=pats.num_patterns)
        resolved = scopes.resolved
        scoped = resolved is not None and config.scope.scope_text != "exact"
        ep_table = _selection_episodes_table(
            features,
            prim.labels,
            buckets,
            ranking,
            keep,
            quality,
            scopes.scope if scoped else None,
        )
        seg_table = _segments_table(features, prim.labels, segments)
    source = resolved.info if scoped and resolved is not None else None
    return _Tables(features.episodes[keep], alloc, ep_table, seg_table, source)


@without_huge_page_advice()  # for every stage (see sieve.pipeline.memory)
def _run(
    features: SegmentFeatures | StreamedFeatures,
    budget: float | int,
    config: SelectConfig,
    *,
    method: str,
    segments: pa.Table | None,
    dataset: dict[str, Any] | None,
    clock: _Clock,
    progress: ProgressFactory | None,
    tasks: Mapping[int, str] | None = None,
    reader: DatasetReader | None = None,
    quality_signals: QualitySignals | None = None,
    encode: Callable[[SelectConfig], SegmentFeatures | StreamedFeatures] | None = None,
    found_before: _FoundRun | None = None,
    on_found: Callable[[_FoundRun], None] | None = None,
    chosen: Callable[[], None] | None = None,
) -> SelectionRun:
    """The stages in the paper's order, each handed its own config (``quality_signals``:
    the quality stage's reading, done already while the dataset's columns were at hand;
    ``encode``: the features again with another config, for ``--proprio-features auto``;
    ``found_before``: what a run of the same inputs found before the budget mattered,
    used instead of finding it again; ``on_found`` is handed what this run found;
    ``chosen`` is called once the features are chosen, when ``encode`` is no longer
    needed)."""
    n_eps = features.num_episodes
    budget_n = resolve_budget(budget, n_eps)
    if found_before is None:
        found_before = _found_with_features(
            features, config, encode, clock, progress, segments, reader, tasks
        )
        if chosen is not None:
            chosen()
        if on_found is not None:
            on_found(found_before)
    found, config, switch = found_before
    features, red, prim, scopes = found.features, found.red, found.prim, found.scopes
    seed = config.seed
    z = red.z
    offsets, episodes = features.offsets, features.episodes
    with clock.stage("patterns"):
        pats = build_patterns(prim.labels, offsets, episodes, num_primitives=prim.k)
    columns = _quality_columns(config.encode)
    quality = _stage_quality(
        reader, episodes, scopes, config.quality, columns, clock, quality_signals
    )
    buckets = _stage_allocation(
        prim, pats, offsets, episodes, budget_n, scopes, quality, config.allocation,
        config.scope, seed, clock,
    )  # fmt: skip
    ranking = _stage_within(z, offsets, buckets, quality.flagged, config.within, seed, clock)
    steps = _Steps(scopes, quality, buckets, ranking)
    tables = _stage_tables(features, prim, pats, steps, segments, config, clock)
    extra = _run_info(
        red, prim, pats, tables.allocation, features, config, tables.scope_source, buckets,
        quality, found.checks, switch,
    )  # fmt: skip
    log.info(
        "selected %d of %d episodes (K=%d, %d patterns, %d kept)",
        *(tables.selected.size, n_eps, prim.k, pats.num_patterns),
        int((tables.allocation > 0).sum()),
    )
    return SelectionRun(
        selected=tables.selected,
        episodes=tables.episodes,
        segments=tables.segments,
        k=int(prim.k),
        k_curve=_k_curve_rows(prim.k_curve),
        patterns=pats,
        allocation=tables.allocation,
        config=config,
        budget=budget,
        budget_episodes=budget_n,
        method=method,
        dataset=dataset,
        timings=clock.timings,
        extra=extra,
        tasks=dict(tasks) if tasks is not None else None,
    )


def _segments_table(
    features: SegmentFeatures | StreamedFeatures, labels: np.ndarray, segments: pa.Table | None
) -> pa.Table:
    n = features.num_segments
    cols: dict[str, pa.Array] = {
        "episode_index": pa.array(features.episode_index, type=pa.int64()),
        "segment_index": pa.array(features.segment_index, type=pa.int64()),
    }
    if segments is not None:
        ep = np.asarray(segments.column("episode_index").to_numpy(), dtype=np.int64)
        seg = np.asarray(segments.column("segment_index").to_numpy(), dtype=np.int64)
        order = np.lexsort((seg, ep))
        if not (
            np.array_equal(ep[order], features.episode_index)
            and np.array_equal(seg[order], features.segment_index)
        ):
            raise ConfigError(
                "the segments table and the segment features describe different segments; "
                "re-run the encoder on this segmentation"
            )
        for name in ("start_frame", "end_frame"):
            cols[name] = pa.array(
                np.asarray(segments.column(name).to_numpy(), dtype=np.int64)[order],
                type=pa.int64(),
            )
        if "gripper_state" in segments.column_names:
            cols["gripper_state"] = pa.array(
                np.asarray(segments.column("gripper_state").to_numpy())[order], type=pa.int8()
            )
    else:  # features without frame spans (e.g. --features): spans unknown
        cols["start_frame"] = pa.nulls(n, type=pa.int64())
        cols["end_frame"] = pa.nulls(n, type=pa.int64())
    cols["primitive"] = pa.array(np.asarray(labels, dtype=np.int64), type=pa.int64())
    return pa.table(cols)


# ---- entry points --------------------------------------------------------------------------


def select_from_features(
    features: SegmentFeatures | StreamedFeatures | str | os.PathLike[str],
    budget: float | int,
    *,
    config: SelectConfig | None = None,
    segments: pa.Table | None = None,
    method: str | None = None,
    dataset: dict[str, Any] | None = None,
    on_stage: StageCallback | None = None,
    progress: ProgressFactory | None = None,
    tasks: Mapping[int, str] | None = None,
    reader: DatasetReader | None = None,
) -> SelectionRun:
    """Select from segment features: a :class:`SegmentFeatures` (in memory), a
    :class:`~sieve.features.stream.StreamedFeatures` or a features parquet path (both read
    block by block: memory stays O(segments x 256) whatever the feature width).

    ``segments`` (optional): the segments table the features were computed on; its frame
    spans then appear in ``segments.parquet``. ``tasks`` (optional, episode -> task text,
    see :func:`episode_tasks`): reported per task, and needed by ``task_scope``.
    ``reader`` (optional, the dataset the features belong to): needed by ``quality``.
    """
    config = _config_of(config)
    clock = _Clock(on_stage)
    if isinstance(features, str | os.PathLike):
        from sieve.features.stream import StreamedFeatures

        with clock.stage("load_features"):  # the index now; the vectors stream in the PCA
            features = StreamedFeatures.from_parquet(features)
    return _run(
        features,
        budget,
        config,
        method=method or config.method_name,
        segments=segments,
        dataset=dataset,
        clock=clock,
        progress=progress,
        tasks=tasks if tasks is not None or reader is None else episode_tasks(reader),
        reader=reader,
    )


def select_from_arrays(
    values: np.ndarray,
    episode_index: np.ndarray,
    segment_index: np.ndarray,
    budget: float | int,
    *,
    config: SelectConfig | None = None,
    on_stage: StageCallback | None = None,
    progress: ProgressFactory | None = None,
) -> SelectionRun:
    """Select from a ``(n_segments, d)`` feature array and per-row episode/segment indices."""
    features = SegmentFeatures.from_arrays(values, episode_index, segment_index)
    return select_from_features(
        features, budget, config=config, on_stage=on_stage, progress=progress
    )


def episode_tasks(reader: DatasetReader) -> dict[int, str]:
    """Episode -> task text of a dataset reader (its first task when it lists several)."""
    task = reader.episode_task
    return {e: str(task(e)) for e in np.asarray(reader.episode_indices).tolist()}


def dataset_info(reader: DatasetReader) -> dict[str, Any]:
    """The ``dataset`` entry of selection.json for a reader."""
    info: dict[str, Any] = {
        "path": str(Path(reader.root).resolve()),
        "fingerprint": reader.fingerprint(),
        "version": reader.version,
    }
    if reader.source_id:
        info["repo_id"] = str(reader.source_id)
    if reader.split:
        info["split"] = str(reader.split)
    if reader.restricted_from is not None:
        # --episodes / --exclude-episodes: the pool is part of the dataset
        info["episodes_total"] = int(reader.restricted_from)
        info["episodes_used"] = int(reader.num_episodes)
    return info


def embed_dataset(
    reader: DatasetReader,
    config: SelectConfig,
    segmentation: SegmentationConfig | None,
    *,
    segments: pa.Table | None = None,
    clock: _Clock | None = None,
    progress: ProgressFactory | None = None,
    embedding_cache: str | os.PathLike[str] | None = None,
) -> tuple[pa.Table, SegmentFeatures | StreamedFeatures]:
    """Segment (unless ``segments`` is given) and encode a dataset: (segments, features).

    With ``embedding_cache`` (a run directory) the segment features are kept in
    ``embedding_cache/embeddings/`` as they are computed: a rerun reuses them and an
    interrupted run resumes (the store of :mod:`sieve.encoders.store`, as ``sieve embed``).
    """
    from sieve.encoders.base import make_encoder
    from sieve.encoders.embed import run_embedding
    from sieve.stages.segmentation import segment_dataset

    clock = clock or _Clock(None)
    if segments is None:
        with clock.stage("segmentation"):
            segments = segment_dataset(reader, segmentation or config.segment, progress=progress)
    with clock.stage("encoding"):
        encoder = make_encoder(config.encode.encoder, **config.encode.encoder_options)
        # With a store, features up to KEEP_FEATURES_BYTES computed in this run stay in
        # memory too and go to the PCA from there; larger ones, those of a resumed run,
        # and those of a PCA fitted on a sample of the store's row groups stream from
        # its shards.
        keep = KEEP_FEATURES_BYTES if config.encode.pca_fit_rows is None else 0
        features = run_embedding(
            reader,
            segments,
            encoder,
            progress=progress,
            store=embedding_cache,
            stream=embedding_cache is not None,
            shard_episodes=_shard_episodes(encoder),
            keep_bytes=keep,
        ).features
    features.check_episodes(np.asarray(reader.episode_indices))
    return segments, features


def _shard_episodes(encoder: Any) -> int:
    """Episodes per embedding-store shard: what an interruption can lose. A clip encoder
    (video model) takes seconds per shard of 64 episodes; the proprio encoder takes about a
    millisecond, and writing and reading 64-episode shards then cost twice the encoding
    (100K episodes: 45 s against 14 s), so its shards hold 8,192 episodes."""
    from sieve.encoders.engine import ClipEncoder

    return 64 if isinstance(encoder, ClipEncoder) else 8192


def select_from_dataset(
    root: str | os.PathLike[str] | DatasetReader,
    budget: float | int,
    *,
    config: SelectConfig | None = None,
    segmentation: SegmentationConfig | None = None,
    segments: pa.Table | None = None,
    on_stage: StageCallback | None = None,
    progress: ProgressFactory | None = None,
    embedding_cache: str | os.PathLike[str] | None = None,
) -> SelectionRun:
    """Select from a LeRobot dataset (a directory or an open reader): segment, encode, select.

    ``segmentation`` defaults to ``config.segment`` (by default the gripper auto-detected,
    ``min_hold=5``); a precomputed ``segments`` table (``sieve segment``) skips that step.
    ``embedding_cache``: a directory whose ``embeddings/`` store keeps the segment features
    (reused by a rerun, resumed after an interruption; ``sieve select`` uses ``--out``).
    """
    from sieve.io.dispatch import open_dataset

    config = _config_of(config)
    segmentation = segmentation if segmentation is not None else config.segment
    clock = _Clock(on_stage)
    with clock.stage("open_dataset"):
        reader = open_dataset(root) if isinstance(root, str | os.PathLike) else root
    # Check the budget against the dataset now, before hours of segmentation and encoding.
    resolve_budget(budget, reader.num_episodes)
    key = None if segments is not None else reuse_key(reader, config, segmentation, embedding_cache)
    before = take(key)
    if before is not None:  # found by a run of the same inputs (sieve.pipeline.reuse)
        return _run_again(before, reader, budget, config, clock, progress)
    walked = _kept_reader(reader, config)
    try:
        if segments is None:
            from sieve.stages.segmentation import segment_dataset

            with clock.stage("segmentation"):  # the first walk: keeps the columns
                segments = segment_dataset(walked, segmentation, progress=progress)
        segments, features = embed_dataset(
            walked,
            config,
            segmentation,
            segments=segments,
            clock=clock,
            progress=progress,
            embedding_cache=embedding_cache,
        )
        quality_signals = None
        if config.quality.cutoff > 0:  # read now, from the columns the encoder's walks kept
            from sieve.stages.episode_quality import read_quality_signals

            with clock.stage("quality_read"):
                quality_signals = read_quality_signals(
                    walked,
                    features.episodes,
                    extended=config.quality.budget,
                    **_quality_columns(config.encode),
                )
    finally:
        if not _kept_for_motion(walked, config):
            walked.release()
    dataset = dataset_info(reader)
    if walked.kept:  # what the quality stage read from memory (selection.json)
        dataset["kept_columns"] = dict(walked.kept_info)
    encode = _encoder(walked, segmentation, segments, clock, progress, embedding_cache)
    return _run(
        features, budget, config, method=config.method_name, segments=segments,
        dataset=dataset, clock=clock, progress=progress, tasks=episode_tasks(reader),
        reader=reader, quality_signals=quality_signals,
        encode=encode if wants_auto(config) else None,
        on_found=_keeper(key, features, segments, dataset, quality_signals),
        chosen=walked.release,
    )  # fmt: skip


def _kept_for_motion(walked: KeptColumnsReader, config: SelectConfig) -> bool:
    """Whether the columns ``walked`` kept stay in memory until ``--proprio-features
    auto`` has chosen: its motion encoding (where the check switches) walks them again.
    Only a copy within :data:`SHARED_READ_BYTES` stays (a larger one is let go, and a
    switch reads the files again): re-reading 100K episodes with a row group each took
    about 3 s of the run's 22 s, LeRobot v2.1 20K episodes more."""
    return wants_auto(config) and 0 < walked.kept_bytes <= SHARED_READ_BYTES


def _keeper(
    key: str | None,
    features: SegmentFeatures | StreamedFeatures,
    segments: pa.Table,
    dataset: dict[str, Any],
    quality_signals: QualitySignals | None,
) -> Callable[[_FoundRun], None] | None:
    """What keeps a run's structure under ``key`` once it is found (None: nothing to keep
    it for, outside :func:`sieve.pipeline.reuse.reuse_structure`)."""
    if key is None:
        return None
    return lambda found: keep(key, _Reusable(features, segments, dataset, quality_signals, found))


def _run_again(
    before: _Reusable,
    reader: DatasetReader,
    budget: float | int,
    config: SelectConfig,
    clock: _Clock,
    progress: ProgressFactory | None,
) -> SelectionRun:
    """:func:`select_from_dataset` with what a run of the same inputs found before the
    budget mattered: the allocation and the tables alone."""
    log.info("reusing the structure found by an earlier run of %s", reader.root)
    return _run(
        before.features, budget, config, method=config.method_name, segments=before.segments,
        dataset=dict(before.dataset), clock=clock, progress=progress,
        tasks=episode_tasks(reader), reader=reader, quality_signals=before.quality_signals,
        found_before=before.found,
    )  # fmt: skip


@dataclass(frozen=True)
class _Reusable:
    """What :func:`select_from_dataset` keeps for a later run of the same inputs
    (:mod:`sieve.pipeline.reuse`): all it computed before the budget mattered."""

    features: SegmentFeatures | StreamedFeatures
    segments: pa.Table
    dataset: dict[str, Any]
    quality_signals: QualitySignals | None
    found: _FoundRun


def _encoder(
    reader: DatasetReader,
    segmentation: SegmentationConfig | None,
    segments: pa.Table,
    clock: _Clock,
    progress: ProgressFactory | None,
    embedding_cache: str | os.PathLike[str] | None,
) -> Callable[[SelectConfig], SegmentFeatures | StreamedFeatures]:
    """Encode the same segments with another config's encoder (``--proprio-features
    auto``'s motion run), kept in the embedding store as the first encoding is."""

    def encode(config: SelectConfig) -> SegmentFeatures | StreamedFeatures:
        return embed_dataset(
            reader,
            config,
            segmentation,
            segments=segments,
            clock=clock,
            progress=progress,
            embedding_cache=embedding_cache,
        )[1]

    return encode


def _kept_reader(reader: DatasetReader, config: SelectConfig) -> KeptColumnsReader:
    """``reader`` with the columns the later stages read kept from the first walk over the
    dataset, the segmentation's (:mod:`sieve.io.kept_columns`): the proprio encoder's state
    and action (its fit reads them again), and with the quality stage an outcome column
    too (the quality stage reads them twice). The encoder's columns alone are kept only
    up to :data:`SHARED_READ_BYTES`: a larger dataset is read by the segmentation and by
    the encoder (whose fit keeps its raw features for the encoding) rather than held twice
    in memory; with the quality stage up to ``--column-memory``."""
    from sieve.encoders.proprio import state_action_columns
    from sieve.stages.episode_quality import SUCCESS_COLUMNS

    numeric = list(reader.numeric_columns)
    chosen = _quality_columns(config.encode)
    pair = [c for c in state_action_columns(numeric, chosen["state"], chosen["column"]) if c]
    memory = int(config.quality.column_memory_gb * 2**30)
    wanted: list[str] = []
    if config.quality.cutoff > 0:
        wanted = pair + [c for c in SUCCESS_COLUMNS if c in numeric][:1]
    elif config.encode.encoder == "proprio" and not config.encode.encoder_options.get("columns"):
        wanted, memory = pair, min(memory, SHARED_READ_BYTES)
    return KeptColumnsReader(reader, wanted, memory)


def with_seed(config: SelectConfig, seed: int) -> SelectConfig:
    """A copy of ``config`` with another seed."""
    return config.with_options(seed=int(seed))

"""``sieve.select``: one call for every method, shared by the CLI, the benchmark and users.

A SIEVE variant (``sieve``, ``sieve-plus``, the ablations of
:data:`sieve.pipeline.variants.VARIANTS`) runs the pipeline of :mod:`sieve.pipeline.run`; a
baseline (``random``, ``deminf``, ``scizor``) is made through the registry of
:mod:`sieve.methods.base` after the dataset is segmented. Either way the answer is a
:class:`Selection`: the kept episodes, the time of each stage, a few summary lines and
``write(out)``, which writes the same files ``sieve select --out`` does::

    import sieve

    sel = sieve.select("path/to/lerobot_dataset", 0.5, method="sieve-plus", seed=0)
    sel.write("runs/sel")
"""

from __future__ import annotations

import os
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sieve.errors import ConfigError
from sieve.methods.base import BASELINE_NAMES, SelectionInput, make_method
from sieve.pipeline.config import SelectConfig, budget_note, resolve_budget
from sieve.pipeline.limits import check_seed
from sieve.pipeline.variants import DEFAULT_METHOD, METHODS, VARIANTS

if TYPE_CHECKING:
    import pyarrow as pa

    from sieve.io.protocol import DatasetReader
    from sieve.pipeline.run import ProgressFactory, SelectionRun, StageCallback
    from sieve.stages.segmentation import SegmentationConfig

__all__ = ["Selection", "select"]


@dataclass
class Selection:
    """What :func:`select` returns, for any method."""

    method: str
    selected: list[int]
    """Kept episode indices, sorted."""
    budget: float | int
    """The budget as given (a fraction or a count)."""
    budget_episodes: int
    timings: dict[str, float]
    """Seconds per stage (also written to ``timings.json``)."""
    rows: list[tuple[str, str]]
    """Summary lines for a person: (what, value)."""
    run: Any
    """The method's own result: a :class:`~sieve.pipeline.run.SelectionRun` for a SIEVE
    variant, a :class:`~sieve.methods.base.MethodResult` for a baseline."""
    _write: Callable[[Path], object] = field(repr=False)

    def write(self, out_dir: str | os.PathLike[str]) -> Path:
        """Write ``selection.json``, ``episodes.parquet``, ``segments.parquet`` and
        ``timings.json`` into ``out_dir`` (each to a temporary name, then renamed)."""
        out = Path(out_dir)
        self._write(out)
        return out


def select(
    source: DatasetReader | str | os.PathLike[str] | None,
    budget: float | int,
    *,
    method: str = DEFAULT_METHOD,
    seed: int | None = None,
    config: SelectConfig | None = None,
    options: Mapping[str, Any] | None = None,
    features: Any = None,
    segments: pa.Table | None = None,
    segmentation: SegmentationConfig | None = None,
    embedding_cache: str | os.PathLike[str] | None = None,
    progress: ProgressFactory | None = None,
    on_stage: StageCallback | None = None,
) -> Selection:
    """Select ``budget`` episodes (a fraction in (0, 1] or a count) with ``method``
    (default ``sieve-plus``; ``method="sieve"`` is the paper's method).

    ``source`` is a dataset folder, an open reader, or None when ``features`` (segment
    features, in memory or streamed) are all there is. A SIEVE variant takes ``config``
    (a :class:`SelectConfig`) or ``options`` (its fields by name, as
    ``SelectConfig.from_options``); the fields the variant fixes are set, and an option that
    says otherwise is an error. A baseline takes ``options`` (``--method-opt`` of the CLI).
    ``seed`` (default: the config's, else 0) makes the result reproducible byte for byte.

    The arguments are checked with the rules of ``sieve select``'s flags (a seed is a whole
    number in [0, 2**32 - 1], K and the PCA settings in the ranges of --k, --n-components,
    ...); anything else is a :class:`~sieve.errors.ConfigError` that names the argument.
    """
    seed = _check_arguments(budget, method, seed, config, options)
    if method in VARIANTS and method not in METHODS:
        warnings.warn(
            f"method={method!r} is deprecated and goes in the next release; it is the preset"
            f" {method!r} now: method='sieve', options=load_preset({method!r}).options"
            f" (sieve.pipeline.presets), or `sieve select --preset {method}`",
            DeprecationWarning,
            stacklevel=2,
        )
    if method in VARIANTS:
        return _select_sieve(
            source,
            budget,
            method=method,
            config=_variant_config(method, config, options, seed),
            features=features,
            segments=segments,
            segmentation=segmentation,
            embedding_cache=embedding_cache,
            progress=progress,
            on_stage=on_stage,
        )
    if config is not None:
        raise ConfigError(f"config=SelectConfig(...) is for SIEVE variants, not {method!r}")
    return _select_baseline(
        source,
        budget,
        method=method,
        seed=0 if seed is None else seed,
        options=dict(options or {}),
        features=features,
        segments=segments,
        segmentation=segmentation,
        progress=progress,
        on_stage=on_stage,
    )


def _check_arguments(budget: Any, method: Any, seed: Any, config: Any, options: Any) -> int | None:
    """Refuse arguments of the wrong type or out of range before any work; the seed as an
    int (None: not given)."""
    if not isinstance(method, str):
        raise ConfigError(f"method must be a method name (a str), got {method!r}")
    if config is not None and not isinstance(config, SelectConfig):
        hint = " (for settings by name, pass options={...})" if isinstance(config, Mapping) else ""
        raise ConfigError(f"config must be a SelectConfig, got {type(config).__name__}{hint}")
    if options is not None and not isinstance(options, Mapping):
        raise ConfigError(f"options must be a dict of settings, got {type(options).__name__}")
    if options is not None and not all(isinstance(key, str) for key in options):
        raise ConfigError(f"options must be keyed by setting names (str), got {list(options)!r}")
    # what does not depend on the pool's size, as `--budget` is checked up front
    resolve_budget(budget, int(budget) if _is_count(budget) and budget > 0 else 1)
    return None if seed is None else check_seed(seed)


def _is_count(budget: Any) -> bool:
    return isinstance(budget, int | np.integer) and not isinstance(budget, bool)


def _variant_config(
    method: str,
    config: SelectConfig | None,
    options: Mapping[str, Any] | None,
    seed: int | None,
) -> SelectConfig:
    fixed = dict(VARIANTS[method].options)
    if config is not None and options:
        raise ConfigError(f"{method}: pass either config=SelectConfig(...) or options, not both")
    given = dict(options or {})
    for key, value in fixed.items():
        if key in given and given[key] != value:
            raise ConfigError(f"{method} fixes {key}={value!r}; got {key}={given[key]!r}")
    if config is None:
        config = SelectConfig.from_options(**{**given, **fixed})
    else:
        config = config.with_options(**fixed)
    return config if seed is None else config.with_options(seed=seed)


def _open(source: DatasetReader | str | os.PathLike[str] | None) -> DatasetReader | None:
    if source is None or not isinstance(source, str | os.PathLike):
        return source
    from sieve.io.dispatch import open_dataset

    return open_dataset(source)


def _select_sieve(
    source: DatasetReader | str | os.PathLike[str] | None,
    budget: float | int,
    *,
    method: str,
    config: SelectConfig,
    features: Any,
    segments: pa.Table | None,
    segmentation: SegmentationConfig | None,
    embedding_cache: str | os.PathLike[str] | None,
    progress: ProgressFactory | None,
    on_stage: StageCallback | None,
) -> Selection:
    from sieve.pipeline.run import (
        dataset_info,
        episode_tasks,
        select_from_dataset,
        select_from_features,
    )

    reader = _open(source)
    run: SelectionRun
    if features is not None:
        run = select_from_features(
            features,
            budget,
            config=config,
            segments=segments,
            dataset=dataset_info(reader) if reader is not None else None,
            on_stage=on_stage,
            progress=progress,
            tasks=episode_tasks(reader) if reader is not None else None,
            reader=reader,
        )
    elif reader is None:
        raise ConfigError(f"{method} needs a dataset or segment features; got neither")
    else:
        run = select_from_dataset(
            reader,
            budget,
            config=config,
            segmentation=segmentation,
            segments=segments,
            on_stage=on_stage,
            progress=progress,
            embedding_cache=embedding_cache,
        )
    s = run.summary()
    note = budget_note(budget, int(s["episodes_before"]))
    searched = "" if config.primitives.k is not None else f" (searched {len(run.k_curve)} values)"
    rows = [
        ("method", run.method),
        ("episodes", f"{s['episodes_before']} -> {s['episodes_after']} (budget {note})"),
        ("K (primitives)", f"{s['k']}{searched}"),
        ("buckets (patterns)", f"{s['patterns']}, {s['patterns_kept']} kept"),
        ("segments", str(run.extra.get("num_segments"))),
    ]
    switch = run.extra.get("proprio_features")
    if switch:  # --proprio-features auto chose motion (sieve.pipeline.auto_features)
        rows.append(("proprio features", str(switch["line"])))
    # the setup warnings (sieve.stages.setup_warnings): one line each, with the fix
    rows += [
        (f"warning ({w['code']})", f"{w['message']}; {w['fix']}")
        for w in run.extra.get("warnings", ())
    ]
    return Selection(
        method=run.method,
        selected=[int(e) for e in run.selected],
        budget=budget,
        budget_episodes=run.budget_episodes,
        timings=run.timings,
        rows=rows,
        run=run,
        _write=run.write,
    )


def _select_baseline(
    source: DatasetReader | str | os.PathLike[str] | None,
    budget: float | int,
    *,
    method: str,
    seed: int,
    options: dict[str, Any],
    features: Any,
    segments: pa.Table | None,
    segmentation: SegmentationConfig | None,
    progress: ProgressFactory | None,
    on_stage: StageCallback | None,
) -> Selection:
    from sieve.io.selection_files import write_selection
    from sieve.pipeline.run import dataset_info, episode_tasks

    chosen = make_method(method, **options)
    reader = _open(source)
    timings: dict[str, float] = {}
    if reader is not None and segments is None:
        from sieve.stages.segmentation import segment_dataset

        t0 = time.perf_counter()
        if on_stage is not None:
            on_stage("segmentation")
        segments = segment_dataset(reader, segmentation, progress=progress)
        timings["segmentation"] = time.perf_counter() - t0
    if reader is not None:
        pool = np.asarray(reader.episode_indices, dtype=np.int64)
    elif features is not None:
        pool = features.episodes
    else:
        raise ConfigError(f"{method} needs a dataset or segment features; got neither")
    budget_n = resolve_budget(budget, int(pool.size))
    if on_stage is not None:
        on_stage(method)
    t0 = time.perf_counter()
    result = chosen.select(
        SelectionInput(episode_indices=pool, reader=reader, segments=segments, features=features),
        budget_n,
        seed=seed,
    )
    timings[method] = time.perf_counter() - t0
    recorded = {"method_options": options, **dict(result.info.get("method_config") or {})}
    dataset = dataset_info(reader) if reader is not None else None
    tasks = episode_tasks(reader) if reader is not None else None

    def write(out: Path) -> None:
        write_selection(
            out,
            result,
            method=method,
            budget=budget,
            seed=seed,
            config=recorded,
            dataset=dataset,
            timings=timings,
            budget_episodes=budget_n,
            tasks=tasks,
        )

    rows = [
        ("method", method),
        (
            "episodes",
            f"{pool.size} -> {len(result.selected)} (budget {budget_note(budget, pool.size)})",
        ),
    ]
    return Selection(
        method=method,
        selected=sorted(int(e) for e in result.selected),
        budget=budget,
        budget_episodes=budget_n,
        timings=timings,
        rows=rows,
        run=result,
        _write=write,
    )


#: Every name :func:`select` accepts, SIEVE variants first.
METHOD_NAMES: tuple[str, ...] = (*VARIANTS, *BASELINE_NAMES)

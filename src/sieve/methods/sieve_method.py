"""SIEVE and its ablations as selection methods (``sieve select --method NAME``).

Registered names:

- ``sieve`` - the method as the paper states it (docs/method.md, sections 2-6);
- ``sieve-no-transitions`` / ``sieve-no-primitives`` - the exposure-term ablations;
- ``sieve-within-random`` / ``sieve-within-most-dissimilar`` - the within-bucket ablations;
- ``sieve-plus`` and its parts (beyond the paper, docs/sieve_plus.md).

Every name accepts the same keyword options, the flat fields of
:class:`~sieve.pipeline.run.SelectConfig` and :class:`~sieve.stages.primitives.PrimitiveConfig`
(``k``, ``k_min``, ``k_max``, ``k_candidates``, ``k_sample``, ``kmeans``, ``weights``,
``within``, ``n_components``, ``encoder``, ...), or a whole ``config=SelectConfig(...)``.
The seed comes from ``select(..., seed=)``.

Input: segment features (``SelectionInput.features``). Without them, a dataset reader and
its segments table are encoded first with ``config.encoder``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sieve.errors import ConfigError
from sieve.features.table import SegmentFeatures
from sieve.methods.base import MethodResult, SelectionInput, register_method
from sieve.pipeline import variants
from sieve.pipeline.run import SelectConfig, embed_dataset, episode_tasks, select_from_features

__all__ = ["SieveMethod"]

#: Registered name -> the SelectConfig fields it fixes (from
#: :data:`sieve.pipeline.variants.VARIANTS`, where each variant is declared once).
VARIANTS: dict[str, dict[str, Any]] = {
    name: dict(variant.options) for name, variant in variants.VARIANTS.items()
}


class SieveMethod:
    """SIEVE as a :class:`~sieve.methods.base.SelectionMethod`."""

    def __init__(self, name: str = "sieve", *, config: SelectConfig | None = None) -> None:
        self.name = name
        self.config = config or SelectConfig()

    def select(self, data: SelectionInput, budget: int, *, seed: int) -> MethodResult:
        if isinstance(budget, bool) or not isinstance(budget, int | np.integer):
            raise ConfigError(
                f"{self.name}: budget must be an episode count (int), got {budget!r}; convert "
                "a fraction with sieve.pipeline.run.resolve_budget(budget, num_episodes)"
            )
        config = self.config.with_options(seed=int(seed))
        features = data.features
        segments = data.segments
        if features is None:
            if data.reader is None or segments is None:
                raise ConfigError(
                    f"{self.name} needs segment features, or a dataset reader and its "
                    "segments table to compute them"
                )
            segments, features = embed_dataset(data.reader, config, None, segments=segments)
        if not isinstance(features, SegmentFeatures):
            raise ConfigError(
                f"{self.name}: SelectionInput.features must be a sieve.features.SegmentFeatures,"
                f" got {type(features).__name__}"
            )
        features.check_episodes(np.asarray(data.episode_indices, dtype=np.int64))
        tasks = episode_tasks(data.reader) if data.reader is not None else None
        run = select_from_features(
            features,
            int(budget),
            config=config,
            segments=segments,
            method=self.name,
            tasks=tasks,
            reader=data.reader,
        )
        return run.to_method_result()


def _factory(name: str) -> Any:
    fixed = VARIANTS[name]

    def make(config: SelectConfig | None = None, **options: Any) -> SieveMethod:
        if config is not None and options:
            raise ConfigError(f"{name}: pass either config=SelectConfig(...) or options, not both")
        for key, value in fixed.items():
            if key in options and options[key] != value:
                raise ConfigError(f"{name} fixes {key}={value!r}; got {key}={options[key]!r}")
        if config is None:
            config = SelectConfig.from_options(**{**options, **fixed})
        else:
            config = config.with_options(**fixed)
        return SieveMethod(name, config=config)

    return make


for _name in VARIANTS:
    register_method(_name, _factory(_name))

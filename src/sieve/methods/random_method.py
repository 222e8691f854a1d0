"""``random``: the uniform baseline.

Draws ``budget`` episodes uniformly without replacement from the pool with
``numpy.random.default_rng(seed)``. Same seed and pool, same selection. Needs nothing but
the episode indices, so it works from a dataset or a features file alike.
"""

from __future__ import annotations

import numpy as np

from sieve.errors import ConfigError
from sieve.methods._common import check_budget, episode_table, pool_indices
from sieve.methods.base import MethodResult, SelectionInput, register_method

__all__ = ["RandomMethod"]


class RandomMethod:
    """Uniform selection without replacement (no options)."""

    name = "random"

    def select(self, data: SelectionInput, budget: int, *, seed: int) -> MethodResult:
        eps = pool_indices(data, method=self.name)
        k = check_budget(budget, len(eps), method=self.name)
        rng = np.random.default_rng(seed)
        order = rng.permutation(len(eps))
        draw_rank = np.empty(len(eps), dtype=np.int64)
        draw_rank[order] = np.arange(len(eps))
        chosen = draw_rank < k
        table = episode_table(eps, chosen, rank=draw_rank)
        return MethodResult(
            selected=np.sort(eps[chosen]),
            episodes=table,
            info={"method_config": {}},
        )


def _make_random(**options: object) -> RandomMethod:
    if options:
        raise ConfigError(f"random takes no options, got {sorted(options)}")
    return RandomMethod()


register_method("random", _make_random)

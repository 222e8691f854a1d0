"""Paired differences and the noise floor of the benchmark tables, on rows built by hand."""

from __future__ import annotations

import math

import pytest

from sieve.bench.tables import (
    format_paired,
    noise_floor,
    paired_differences,
    repetition_averages,
)


def _rows(
    method: str, budget: float, values: dict[tuple[int, int], tuple[float, float]]
) -> list[dict]:
    out = []
    for (s, t), per_task in values.items():
        for task, v in zip(("a", "b"), per_task, strict=True):
            out.append(
                dict(
                    method=method,
                    budget=budget,
                    task=task,
                    success=v,
                    selection_seed=s,
                    training_seed=t,
                )
            )
    return out


def test_paired_differences_pair_by_seeds() -> None:
    rows = (
        _rows("random", 0.5, {(0, 0): (0.5, 0.5), (0, 1): (0.2, 0.4), (1, 0): (0.6, 0.6)})
        + _rows("sieve", 0.5, {(0, 0): (0.7, 0.5), (0, 1): (0.4, 0.4), (1, 0): (0.7, 0.7)})
        + _rows("full", 1.0, {(0, 0): (0.5, 0.7), (0, 1): (0.1, 0.1)})
    )
    paired = {(e["method"], e["budget"]): e for e in paired_differences(rows)}
    sieve = paired[("sieve", 0.5)]
    # per-repetition averages: sieve 0.6, 0.4, 0.7; random 0.5, 0.3, 0.6 -> +0.1 each
    assert sieve["random"]["n"] == 3
    assert sieve["random"]["mean"] == pytest.approx(0.1)
    assert sieve["random"]["ci95"] == pytest.approx(0.0, abs=1e-12)
    # against full by training seed: (0.6 - 0.6), (0.4 - 0.1), (0.7 - 0.6)
    assert sieve["full"]["n"] == 3
    assert sieve["full"]["mean"] == pytest.approx((0.0 + 0.3 + 0.1) / 3)
    assert paired[("random", 0.5)]["random"] is None
    assert ("full", 1.0) not in paired
    text = format_paired(list(paired.values()))
    assert "| sieve | 0.5 | +0.100 ± 0.000 (n=3) **>0** |" in text


def test_noise_floor_is_the_spread_between_training_seeds() -> None:
    rows = _rows("random", 0.5, {(0, 0): (0.5, 0.5), (0, 1): (0.2, 0.4), (1, 0): (0.6, 0.6)})
    floor = noise_floor(rows)
    assert floor["mean_abs_seed_difference"] == pytest.approx(0.2)  # one pair: 0.5 vs 0.3
    assert floor["subsets"] == 2
    assert not math.isnan(floor["max_abs_seed_difference"])


def test_repetition_averages_average_the_tasks_of_each_repetition() -> None:
    rows = _rows("sieve", 0.5, {(0, 0): (0.2, 0.6), (1, 0): (1.0, 0.5)}) + _rows(
        "random", 0.3, {(0, 1): (0.0, 0.1)}
    )
    reps = repetition_averages(rows)
    assert set(reps) == {("sieve", 0.5), ("random", 0.3)}
    assert reps[("sieve", 0.5)] == pytest.approx({(0, 0): 0.4, (1, 0): 0.75})
    assert reps[("random", 0.3)] == pytest.approx({(0, 1): 0.05})

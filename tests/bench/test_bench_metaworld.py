"""Smoke test: the shipped `quick` benchmark config runs end to end in the simulator.

It checks that every stage produces its files and that the tables hold every method
and task; the success values of so small a run are noise and are not asserted.
"""

from __future__ import annotations

import json

import pytest

from sieve.bench.config import load_bench_config
from sieve.cli import main


@pytest.mark.slow
def _labels(out):
    from sieve.sim.generate import load_labels

    (pool,) = (out / "pool").iterdir()
    return load_labels(pool).column("quality").to_pylist()


def test_quick_benchmark_produces_tables_and_plots(tmp_path, capsys, monkeypatch):
    out = tmp_path / "bench"
    assert main(["bench", "metaworld", "--config", "quick", "--out", str(out)]) == 0
    config = load_bench_config("quick")
    printed = capsys.readouterr().out
    for method in config.selection.methods:
        assert f"| {method} |" in printed
    results = json.loads((out / "results.json").read_text())
    averages = {(r["method"], r["budget"]) for r in results["summary"] if r["task"] == "average"}
    assert averages == {
        ("full", 1.0),
        ("random", 0.5),
        ("sieve", 0.5),
        ("sieve-plus", 0.5),
        ("oracle", 0.5),
    }
    # the oracle reference keeps the clean episodes first (hidden labels)
    clean = sum(1 for q in _labels(out) if q == "clean")
    assert results["composition"]["oracle@0.5"]["clean"] == pytest.approx(
        min(1.0, clean / (config.pool.num_episodes // 2))
    )
    # paired differences: every subset method against random and full, same seeds
    paired = {(e["method"], e["budget"]): e for e in results["paired"]}
    assert paired[("sieve", 0.5)]["random"]["n"] == 1
    assert paired[("sieve-plus", 0.5)]["full"]["n"] == 1
    assert "minus random (paired)" in (out / "results.md").read_text()
    assert results["noise_floor"]["subsets"] >= 4
    tasks = {r["task"] for r in results["rows"]}
    assert tasks == set(config.pool.tasks)
    assert all(0.0 <= r["success"] <= 1.0 for r in results["rows"])
    # Composition is read from the hidden labels: every subset's fractions sum to 1 and
    # the budgeted subsets hold half the pool.
    for fractions in results["composition"].values():
        assert sum(fractions.values()) == pytest.approx(1.0)
    per_task = results["episodes_per_task"]
    assert sum(per_task["random@0.5"].values()) == config.pool.num_episodes // 2
    assert sum(per_task["full@1"].values()) == config.pool.num_episodes
    for name in ("results.md", "composition.md", "success_by_method.png", "success_by_task.png"):
        assert (out / name).stat().st_size > 0
    # Every stage is cached: a rerun trains and evaluates nothing new, however --out is
    # spelled (here relative to the working directory).
    policies = sorted(p.name for p in (out / "policies").iterdir())
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "metaworld", "--config", "quick", "--out", "bench"]) == 0
    assert sorted(p.name for p in (out / "policies").iterdir()) == policies
    assert json.loads((out / "results.json").read_text())["rows"] == results["rows"]

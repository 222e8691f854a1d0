"""The benchmark's config loading, statistics and tables (no simulator needed)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sieve.bench.config import load_bench_config
from sieve.bench.policy import DemoArrays, train_bc_policy
from sieve.bench.tables import format_markdown, mean_ci, summarise
from sieve.errors import ConfigError


def test_builtin_configs_load():
    quick = load_bench_config("quick")
    standard = load_bench_config("standard")
    assert quick.pool.num_episodes == 16
    assert "full" in standard.selection.methods
    assert len(standard.repeats.selection_seeds) * len(standard.repeats.training_seeds) >= 9
    assert standard.training.steps_for(0.5) == standard.training.steps
    # every scenario of the suite loads, names only registered methods and has a baseline
    from sieve.bench.config import BUILTIN_CONFIGS, SOURCE_METHODS
    from sieve.methods import available_methods

    known = set(available_methods()) | {"full", "oracle"}
    for name in BUILTIN_CONFIGS:
        config = load_bench_config(name)
        assert config.name == name
        if config.pool.sources:  # a pool of several sources: its own methods
            assert set(config.selection.methods) == {"full", "oracle", "random",
                                                     *SOURCE_METHODS}, name  # fmt: skip
            continue
        assert set(config.selection.methods) | set(config.selection.ablations) <= known, name
        assert {"random", "sieve"} <= set(config.selection.methods), name
    # the ablations join the methods only when asked for
    polluted = load_bench_config("polluted")
    assert "sieve-quality" not in polluted.selection.methods
    every = polluted.selection.with_ablations()
    assert every.methods[: len(polluted.selection.methods)] == polluted.selection.methods
    assert {"sieve-quality", "sieve-within-coverage"} <= set(every.methods)
    assert every.ablations == ()


def test_proportional_schedule_scales_steps(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text(
        '[pool]\ntasks=["pick-place-v3"]\nepisodes_per_task=4\nmix={clean=1.0}\n'
        '[selection]\nmethods=["random"]\nbudgets=[0.5]\n'
        '[training]\nsteps=1000\nschedule="proportional"\n'
    )
    assert load_bench_config(path).training.steps_for(0.5) == 500


@pytest.mark.parametrize(
    ("body", "match"),
    [
        ('[selection]\nmethods=["random"]\nbudgets=[0.5]\n', r"needs a \[pool\] table"),
        (
            '[pool]\ntasks=["a"]\nepisodes_per_task=2\nmix={clean=0.5}\n'
            '[selection]\nmethods=["random"]\nbudgets=[0.5]\n',
            "sum to 1",
        ),
        (
            '[pool]\ntasks=["a"]\nepisodes_per_task=2\nmix={clean=1.0}\n'
            '[selection]\nmethods=["random"]\nbudgets=[1.5]\n',
            r"fractions in \(0, 1\]",
        ),
        (
            '[pool]\ntasks=["a"]\nepisodes_per_task=2\nmix={clean=1.0}\n'
            '[selection]\nmethods=["random"]\nablations=["random"]\nbudgets=[0.5]\n',
            r"ablations repeats methods already listed: \['random'\]",
        ),
        (
            '[pool]\ntasks=["a"]\nepisodes_per_task=2\nmix={clean=1.0}\nfoo=1\n'
            '[selection]\nmethods=["random"]\nbudgets=[0.5]\n',
            r"unknown keys \['foo'\]",
        ),
    ],
)
def test_bad_configs_name_the_problem(tmp_path, body, match):
    path = tmp_path / "bad.toml"
    path.write_text(body)
    with pytest.raises(ConfigError, match=match):
        load_bench_config(path)


def test_missing_config_lists_builtins():
    with pytest.raises(ConfigError, match="quick, standard"):
        load_bench_config("no-such-config")


def test_mean_ci_matches_t_interval():
    mean, half = mean_ci([0.2, 0.4, 0.6])
    assert mean == pytest.approx(0.4)
    # t_{0.975, 2} = 4.3027; sd = 0.2; sem = 0.2 / sqrt(3)
    assert half == pytest.approx(4.302653 * 0.2 / math.sqrt(3), rel=1e-5)
    assert mean_ci([0.7]) == (0.7, 0.0)


def test_summarise_averages_tasks_per_repetition():
    rows = [
        dict(method="m", budget=0.5, task=t, success=s, selection_seed=sel, training_seed=0)
        for sel, (a, b) in enumerate([(1.0, 0.0), (0.5, 0.5)])
        for t, s in (("a", a), ("b", b))
    ]
    summary = {(r.task): r for r in summarise(rows)}
    assert summary["average"].mean == pytest.approx(0.5)
    assert summary["average"].ci95 == pytest.approx(0.0)
    assert summary["a"].mean == pytest.approx(0.75)
    table = format_markdown(list(summary.values()), ["a", "b"])
    assert "| m | 0.5 | 0.75 ±" in table


def test_bc_policy_fits_a_linear_expert_and_is_deterministic(tmp_path):
    rng = np.random.default_rng(0)
    states = rng.normal(size=(2000, 5)).astype(np.float32)
    task_ids = rng.integers(0, 2, size=2000)
    weights = np.array([[0.5, -0.2], [0.1, 0.3], [0.0, 0.0], [-0.4, 0.2], [0.2, 0.1]])
    actions = np.tanh(states @ weights + 0.3 * task_ids[:, None]).astype(np.float32)
    demos = DemoArrays(states, task_ids, actions, num_tasks=2)
    policy = train_bc_policy(demos, steps=600, hidden=(32,), seed=1)
    again = train_bc_policy(demos, steps=600, hidden=(32,), seed=1)
    pred = np.stack([policy.act(s, t) for s, t in zip(states[:200], task_ids[:200], strict=True)])
    assert np.mean((pred - actions[:200]) ** 2) < 0.2 * np.var(actions)
    np.testing.assert_array_equal(pred[0], again.act(states[0], task_ids[0]))
    path = tmp_path / "p.pt"
    policy.save(path)
    from sieve.bench.policy import BCPolicy

    loaded = BCPolicy.load(path)
    np.testing.assert_allclose(loaded.act(states[3], 1), policy.act(states[3], 1))

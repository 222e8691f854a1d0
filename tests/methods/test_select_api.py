"""``sieve.select``: the one library call behind ``sieve select`` and the benchmark gives
the CLI's selection, for SIEVE variants and baselines alike."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import sieve
from factories import make_dataset
from sieve.cli import main
from sieve.errors import ConfigError
from sieve.pipeline.config import SelectConfig


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("api") / "ds"
    tasks = ["pick up the cube", "open the drawer", "push the block"]
    return make_dataset(root, n_episodes=18, with_video=False, seed=3, tasks=tasks)


def _cli(dataset: Path, out: Path, method: str, *extra: str) -> dict:
    argv = ["select", str(dataset), "--method", method, "--budget", "0.5", "--seed", "2"]
    assert main([*argv, "--out", str(out), *extra]) == 0
    return json.loads((out / "selection.json").read_text())


@pytest.mark.parametrize("method", ["sieve", "sieve-plus", "random", "deminf"])
def test_library_and_cli_select_the_same_episodes(tmp_path: Path, dataset: Path, method: str):
    extra = ("--kmeans", "sklearn") if method.startswith("sieve") else ()
    cli = _cli(dataset, tmp_path / "cli", method, *extra)
    options = {"kmeans": "sklearn"} if method.startswith("sieve") else None
    sel = sieve.select(dataset, 0.5, method=method, seed=2, options=options)
    assert sel.selected == cli["selected_episodes"]
    assert sel.method == cli["method"] == method
    assert sel.budget_episodes == cli["budget_episodes"] == 9
    out = sel.write(tmp_path / "lib")
    written = json.loads((out / "selection.json").read_text())
    assert written["selected_episodes"] == cli["selected_episodes"]
    assert (out / "episodes.parquet").read_bytes() == (
        tmp_path / "cli" / "episodes.parquet"
    ).read_bytes()
    assert dict(sel.rows)["method"] == method


def test_a_variant_refuses_an_option_it_fixes(dataset: Path):
    with pytest.raises(ConfigError, match="sieve-plus fixes min_support"):
        sieve.select(dataset, 0.5, method="sieve-plus", options={"min_support": 0.3})


def test_config_and_seed(dataset: Path):
    config = SelectConfig.from_options(kmeans="sklearn", seed=5)
    a = sieve.select(dataset, 6, config=config)
    b = sieve.select(dataset, 6, config=config, seed=5)
    c = sieve.select(dataset, 6, config=config, seed=6)
    assert a.selected == b.selected
    assert len(a.selected) == 6
    assert a.run.config.seed == 5
    assert c.run.config.seed == 6
    with pytest.raises(ConfigError, match="for SIEVE variants"):
        sieve.select(dataset, 6, method="random", config=config)


def test_nothing_to_select_from_is_a_clear_error():
    with pytest.raises(ConfigError, match="needs a dataset or segment features"):
        sieve.select(None, 0.5, method="random")
    with pytest.raises(ConfigError, match="needs a dataset or segment features"):
        sieve.select(None, 0.5)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"seed": 2**80}, "seed must be >= 0 and <= 4294967295, got 1208925819614629174706176"),
        ({"seed": 1.5}, "seed must be a whole number >= 0 and <= 4294967295, got 1.5"),
        ({"seed": "a"}, "seed must be a whole number >= 0 and <= 4294967295, got 'a'"),
        ({"seed": True}, "seed must be a whole number"),
        ({"seed": -1}, "seed must be >= 0 and <= 4294967295, got -1"),
        (
            {"config": {"k": 3}},
            r"config must be a SelectConfig, got dict \(for settings by name, pass options=",
        ),
        ({"options": [("k", 3)]}, "options must be a dict of settings, got list"),
        ({"options": {"k": 10**6}}, "k must be >= 1 and <= 100000, got 1000000"),
        ({"options": {"n_components": 0}}, "n_components must be"),
        ({"options": {"k_sample": 2.0}}, "k_sample must be > 0 and <= 1, got 2"),
        ({"method": 3}, "method must be a method name"),
    ],
)
def test_arguments_are_checked_with_the_cli_rules(dataset: Path, kwargs: dict, message: str):
    with pytest.raises(ConfigError, match=message):
        sieve.select(dataset, 0.5, **kwargs)


@pytest.mark.parametrize("seed", [2**80, 1.5, "a"])
def test_a_baseline_checks_its_seed_too(dataset: Path, seed: object):
    with pytest.raises(ConfigError, match="seed must be"):
        sieve.select(dataset, 0.5, method="random", seed=seed)


def test_a_budget_of_the_wrong_type_is_refused_before_any_work(dataset: Path):
    with pytest.raises(ConfigError, match="budget must be a fraction in"):
        sieve.select(dataset, "0.5")  # type: ignore[arg-type]


def test_the_cli_and_the_api_refuse_a_k_in_the_same_words(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    argv = ["select", str(dataset), "--budget", "0.5", "--k", "1000000", "--out", str(tmp_path)]
    assert main(argv) == 1
    assert "--k must be >= 1 and <= 100000, got 1000000" in capsys.readouterr().err
    with pytest.raises(ConfigError, match=r"^k must be >= 1 and <= 100000, got 1000000$"):
        SelectConfig.from_options(k=10**6)
    with pytest.raises(ConfigError, match="seed must be >= 0 and <= 4294967295"):
        SelectConfig(seed=2**32)


def test_the_summary_says_how_the_budget_was_read(dataset: Path):
    one = sieve.select(dataset, 1, method="random")
    assert len(one.selected) == 1
    assert dict(one.rows)["episodes"] == (
        "18 -> 1 (budget 1, a count: 1 episode; write 1.0 to keep all 18)"
    )
    every = sieve.select(dataset, 1.0, method="random")
    assert dict(every.rows)["episodes"] == "18 -> 18 (budget 1.0, a fraction: all 18 episodes)"

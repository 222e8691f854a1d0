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

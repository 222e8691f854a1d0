"""`sieve select` without --method runs sieve-plus (`--method sieve` is the paper's method),
and a command whose arguments are wrong stops before it makes any folder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

import sieve
from factories import make_dataset
from sieve.cli import main

TASKS = ["pick up the cube", "Pick up the cube.", "open the drawer", "", "push the block left"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """36 episodes over five task strings, one to three grasps each (some without any)."""
    rng = np.random.default_rng(11)
    toggles = []
    for i in range(36):
        grasps = int(rng.integers(0, 4)) if i % 7 else 0
        toggles.append(sorted(rng.choice(np.arange(6, 50), size=2 * grasps, replace=False)))
    lengths = rng.integers(40, 60, 36).tolist()
    root = tmp_path_factory.mktemp("default-method") / "ds"
    return make_dataset(root, version="v3.0", n_episodes=36, lengths=lengths,
                        gripper=[[int(t) for t in ep] for ep in toggles], with_video=False,
                        tasks=TASKS, seed=5)  # fmt: skip


def _select(dataset: Path, out: Path, *extra: str) -> dict:
    argv = ["select", str(dataset), "--budget", "0.5", "--out", str(out), "--no-progress"]
    assert main([*argv, *extra]) == 0
    return json.loads((out / "selection.json").read_text(encoding="utf-8"))


def test_select_without_method_is_sieve_plus(dataset: Path, tmp_path: Path, capsys) -> None:
    default = _select(dataset, tmp_path / "default", "--report")
    summary = capsys.readouterr().out
    plus = _select(dataset, tmp_path / "plus", "--method", "sieve-plus")
    paper = _select(dataset, tmp_path / "paper", "--method", "sieve")
    assert default["method"] == plus["method"] == "sieve-plus"
    assert paper["method"] == "sieve"
    assert len(default["selected_episodes"]) == 18
    assert default["selected_episodes"] == plus["selected_episodes"]
    assert default["config"] == plus["config"]
    same = pq.read_table(tmp_path / "default" / "episodes.parquet")
    assert same.equals(pq.read_table(tmp_path / "plus" / "episodes.parquet"))
    # the paper's method has no task scopes: its table is another one
    assert not same.equals(pq.read_table(tmp_path / "paper" / "episodes.parquet"))
    # the summary and the report name the method
    method_line = next(line for line in summary.splitlines() if line.split()[:1] == ["method"])
    assert method_line.split() == ["method", "sieve-plus"]
    assert "sieve-plus" in (tmp_path / "default" / "report.html").read_text(encoding="utf-8")


def test_the_library_default_is_sieve_plus(dataset: Path, tmp_path: Path) -> None:
    cli = _select(dataset, tmp_path / "cli", "--method", "sieve-plus", "--seed", "3")
    chosen = sieve.select(dataset, 0.5, seed=3)
    assert chosen.method == "sieve-plus"
    assert chosen.selected == cli["selected_episodes"]
    paper = sieve.select(dataset, 0.5, method="sieve", seed=3)
    assert paper.method == "sieve"


#: Arguments that are wrong in a way known before the dataset is read.
BAD = {
    "unknown method": ["--method", "sieve-best"],
    "a baseline option that does not exist": ["--method", "random", "--method-opt", "depth=3"],
    "an option the config refuses (--dedup >= 1)": ["--method", "sieve", "--dedup", "5"],
    "an option out of its flag's range": ["--min-support", "2"],
    "a choice that does not exist": ["--kmeans", "fastest"],
    "a flag that needs another one": ["--method", "sieve", "--task-floor", "0.5"],
    "a flag the method fixes otherwise": ["--within", "random"],
    "an ablation flag with sieve-plus": ["--no-transitions"],
    "an unknown encoder": ["--encoder", "none-such"],
    "a flag the encoder does not take": ["--camera", "observation.images.main"],
    "a budget out of range": ["--budget", "1.5"],
    "a bad segmentation option": ["--min-hold", "0"],
}


@pytest.mark.parametrize("extra", list(BAD.values()), ids=list(BAD))
def test_bad_arguments_exit_1_before_any_folder(
    dataset: Path, tmp_path: Path, capsys, extra: list[str]
) -> None:
    out = tmp_path / "runs" / "sel"
    argv = ["select", str(dataset), "--budget", "0.5", "--out", str(out), "--no-progress"]
    assert main([*argv, *extra]) == 1
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1, err
    assert err[0].startswith("sieve select: error: ")
    assert not (tmp_path / "runs").exists()


def test_features_alone_need_the_dataset_for_sieve_plus(tmp_path: Path, capsys) -> None:
    rng = np.random.default_rng(2)
    episodes = np.repeat(np.arange(40), 2)
    values = rng.normal(size=(80, 8)).astype(np.float32)
    path = tmp_path / "features.parquet"
    sieve.SegmentFeatures.from_arrays(values, episodes, np.tile([0, 1], 40)).to_parquet(path)
    out = tmp_path / "runs" / "sel"
    base = ["select", "--features", str(path), "--budget", "0.5", "--out", str(out), "--k", "3"]
    assert main([*base, "--no-progress"]) == 1
    err = capsys.readouterr().err.strip()
    assert "--method sieve-plus reads each episode's actions and task" in err
    assert "--method sieve alone for the features alone" in err
    assert not (tmp_path / "runs").exists()
    assert main([*base, "--no-progress", "--method", "sieve"]) == 0
    doc = json.loads((out / "selection.json").read_text(encoding="utf-8"))
    assert doc["method"] == "sieve"
    assert len(doc["selected_episodes"]) == 20


def test_a_mixture_with_a_bad_argument_makes_no_folder(
    dataset: Path, tmp_path: Path, capsys
) -> None:
    other = make_dataset(tmp_path / "other", version="v2.1", n_episodes=12, with_video=False)
    out = tmp_path / "runs" / "mix"
    argv = ["select", str(dataset), str(other), "--budget", "0.5", "--out", str(out)]
    assert main([*argv, "--no-progress", "--method", "sieve", "--dedup", "5"]) == 1
    assert "dedup" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()
    # the same mixture with good arguments runs
    assert main([*argv, "--no-progress", "--method", "sieve"]) == 0
    assert json.loads((out / "mixture.json").read_text(encoding="utf-8"))["method"] == "sieve"

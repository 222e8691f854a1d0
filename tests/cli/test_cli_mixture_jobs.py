"""``sieve select D1 D2 ... --jobs N``: the datasets of a proportional mixture selected in
worker processes, with the same folders, the same ``mixture.json`` and the same printed
summaries in the same order as one at a time."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from factories import make_dataset
from sieve.cli import main

FILES = ("selection.json", "episodes.parquet", "segments.parquet")
_TIMED = re.compile(r"\d\.\ds\b|total time")  # a line with seconds in it


@pytest.fixture
def parts(tmp_path: Path) -> list[Path]:
    return [
        make_dataset(tmp_path / "in" / "alpha", n_episodes=12, with_video=False, seed=1,
                     tasks=["pick up the cube", "open the drawer"]),
        make_dataset(tmp_path / "in" / "beta", version="v2.1", n_episodes=9, fps=15,
                     with_video=False, seed=3, state_dim=6, action_dim=3, tasks=["wipe"]),
        make_dataset(tmp_path / "in" / "gamma", n_episodes=10, with_video=False, seed=4,
                     tasks=["push the block"]),
    ]  # fmt: skip


def _run(parts: list[Path], out: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> str:
    argv = ["select", *map(str, parts), "--budget", "0.5", "--out", str(out), "--no-progress"]
    assert main([*argv, *extra]) == 0, capsys.readouterr().err
    return capsys.readouterr().out


def _without_times(doc: dict) -> dict:
    return {k: v for k, v in doc.items() if "time" not in k and "seconds" not in k}


def test_jobs_give_the_same_folders_and_summaries(
    parts: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    one = _run(parts, tmp_path / "one", capsys)
    two = _run(parts, tmp_path / "two", capsys, "--jobs", "2")
    for name in ("alpha", "beta", "gamma"):
        for f in FILES:
            a, b = tmp_path / "one" / name / f, tmp_path / "two" / name / f
            assert a.read_bytes() == b.read_bytes(), (name, f)
    mix_one = json.loads((tmp_path / "one" / "mixture.json").read_text())
    mix_two = json.loads((tmp_path / "two" / "mixture.json").read_text())
    assert _without_times(mix_one) == _without_times(mix_two)
    # each dataset's summary, in the datasets' order, as a run one at a time prints them
    lines_one = [ln.replace(str(tmp_path / "one"), "OUT") for ln in one.splitlines()]
    lines_two = [ln.replace(str(tmp_path / "two"), "OUT") for ln in two.splitlines()]
    keep = [ln for ln in lines_one if not _TIMED.search(ln)]
    assert keep == [ln for ln in lines_two if not _TIMED.search(ln)]
    assert [ln for ln in keep if ln.startswith("sieve select: wrote")] == [
        *(f"sieve select: wrote OUT/{name}/selection.json" for name in ("alpha", "beta", "gamma")),
        "sieve select: wrote OUT/mixture.json",
    ]


def test_an_error_in_a_worker_is_the_runs_own(
    parts: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # the plan's checks read metadata alone: a data file that does not decode stops the
    # dataset's own run, here in a worker
    broken = sorted((parts[1] / "data").rglob("*.parquet"))[3]
    broken.write_bytes(b"PAR1 not a parquet file")
    argv = ["select", *map(str, parts), "--budget", "0.5", "--no-progress"]
    assert main([*argv, "--out", str(tmp_path / "one")]) == 1
    alone = capsys.readouterr().err.strip().splitlines()[-1]
    assert main([*argv, "--out", str(tmp_path / "two"), "--jobs", "2"]) == 1
    in_worker = capsys.readouterr().err.strip().splitlines()[-1]
    assert in_worker == alone.replace(str(tmp_path / "one"), str(tmp_path / "two"))
    assert broken.name in in_worker
    assert (tmp_path / "two" / "alpha" / "selection.json").is_file()  # the run before it
    assert not (tmp_path / "two" / "mixture.json").exists()


def test_jobs_are_refused_where_they_do_not_apply(
    parts: list[Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    base = ["select", *map(str, parts[:2]), "--budget", "0.5", "--no-progress"]
    assert main([*base, "--out", str(tmp_path / "a"), "--jobs", "0"]) == 1
    assert "--jobs is a number of processes, at least 1; got 0" in capsys.readouterr().err
    exposure = ["--dataset-split", "exposure", "--jobs", "2"]
    assert main([*base, "--out", str(tmp_path / "b"), *exposure]) == 1
    assert "--jobs is for --dataset-split proportional" in capsys.readouterr().err
    single = ["select", str(parts[0]), "--budget", "0.5", "--out", str(tmp_path / "c")]
    assert main([*single, "--jobs", "2"]) == 1
    assert "--jobs is for several datasets" in capsys.readouterr().err
    for name in ("a", "b", "c"):
        assert not (tmp_path / name).exists()

"""Presets (`sieve select --preset PATH|NAME`): the old variant names select exactly what
their preset files do; bad presets stop before any folder; `--help` fits two screens."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

import selection_corpus as corpus
import sieve
from sieve.cli import main
from sieve.errors import ConfigError
from sieve.pipeline.presets import load_preset, preset_names
from sieve.pipeline.variants import METHODS, VARIANTS


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The corpus's v3.0 dataset: 48 episodes, five task strings (one empty)."""
    root = tmp_path_factory.mktemp("presets") / "v3.0"
    return Path(corpus.DATASETS["v3.0"](root)[0])


def test_every_old_name_is_a_shipped_preset() -> None:
    old = sorted(name for name in VARIANTS if name not in METHODS)
    assert old == preset_names()
    assert len(old) == 18
    for name in old:
        assert load_preset(name).options == VARIANTS[name].options


@pytest.mark.parametrize("name", preset_names())
def test_old_name_selects_what_its_preset_selects(dataset: Path, tmp_path: Path, name: str) -> None:
    with pytest.warns(DeprecationWarning, match=f"--preset {name}"):
        old = sieve.select(dataset, 0.5, method=name, seed=0)
    old.write(tmp_path / "old")
    argv = ["select", str(dataset), "--budget", "0.5", "--preset", name]
    assert main([*argv, "--out", str(tmp_path / "new"), "--no-progress"]) == 0
    doc = json.loads((tmp_path / "new" / "selection.json").read_text(encoding="utf-8"))
    assert doc["selected_episodes"] == old.selected
    assert len(old.selected) == 24
    assert doc["method"] == old.method
    new_table = pq.read_table(tmp_path / "new" / "episodes.parquet")
    assert new_table.equals(pq.read_table(tmp_path / "old" / "episodes.parquet"))


def test_a_preset_file_equals_the_flags_it_holds(dataset: Path, tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text('summary = "scoped"\n[options]\ntask_scope = true\nmin_support = 0.05\n')
    base = ["select", str(dataset), "--budget", "0.5", "--no-progress"]
    assert main([*base, "--preset", str(path), "--out", str(tmp_path / "a")]) == 0
    flags = ["--method", "sieve", "--task-scope", "--min-support", "0.05"]
    assert main([*base, *flags, "--out", str(tmp_path / "b")]) == 0
    a = pq.read_table(tmp_path / "a" / "episodes.parquet")
    assert a.equals(pq.read_table(tmp_path / "b" / "episodes.parquet"))
    doc = json.loads((tmp_path / "a" / "selection.json").read_text(encoding="utf-8"))
    assert doc["config"]["task_scope"] is True
    assert doc["config"]["min_support"] == 0.05


def test_preset_values_are_checked_by_their_declarations(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[options]\nmin_support = 5.0\n")
    with pytest.raises(ConfigError, match=r"^preset bad: min_support must be >= 0 and < 1, got 5$"):
        load_preset(path)
    path.write_text('[options]\nwithin = "nearest"\n')
    with pytest.raises(ConfigError, match=r"^preset bad: within must be one of 'medoid', .*"):
        load_preset(path)
    path.write_text("[options]\ntask_scope = true\ntask_floor = 0\n")
    assert load_preset(path).options == {"task_scope": True, "task_floor": 0.0}
    assert isinstance(load_preset(path).options["task_floor"], float)


BAD_PRESETS = {
    "not TOML": "summary = \n",
    "an unknown key": 'name = "x"\n[options]\ntask_scope = true\n',
    "an unknown option": "[options]\ntask_scopes = true\n",
    "a value out of range": "[options]\nmin_support = 5.0\n",
    "a value of the wrong kind": '[options]\nwithin = "nearest"\n',
    "options that need another": "[options]\ntask_floor = 0.5\n",
}


@pytest.mark.parametrize("text", list(BAD_PRESETS.values()), ids=list(BAD_PRESETS))
def test_a_bad_preset_exits_1_before_any_folder(
    dataset: Path, tmp_path: Path, capsys, text: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "runs" / "sel"
    argv = ["select", str(dataset), "--budget", "0.5", "--preset", str(path), "--out", str(out)]
    assert main(argv) == 1
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1, err
    assert err[0].startswith("sieve select: error: ")
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        (["--preset", "sieve-plus-best"], "neither a file nor a shipped preset"),
        (["--method", "sieve-plus-cross"], "--preset sieve-plus-cross"),
        (["--method", "sieve-no-transitions"], "--method sieve --no-transitions"),
        (["--preset", "sieve-plus-sqrt", "--method", "random"], "drop --method random"),
        (["--preset", "sieve-plus-sqrt", "--within", "medoid"], "sets --within to 'coverage'"),
    ],
)
def test_preset_and_method_mistakes_name_the_fix(
    dataset: Path, tmp_path: Path, capsys, extra: list[str], says: str
) -> None:
    out = tmp_path / "runs" / "sel"
    assert main(["select", str(dataset), "--budget", "0.5", "--out", str(out), *extra]) == 1
    assert says in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_select_help_fits_two_screens(capsys, monkeypatch) -> None:
    monkeypatch.setenv("COLUMNS", "80")
    assert main(["select", "--help"]) == 0
    text = capsys.readouterr().out
    assert len(text.splitlines()) <= 120
    assert "--preset" in text
    assert "--no-transitions" in text
    assert "sieve-plus-cross" not in text  # presets are not methods

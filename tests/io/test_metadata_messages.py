"""What a folder that is not a LeRobot dataset, or an empty one, is told."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from _safety import error_lines
from factories import make_dataset
from sieve.cli import main


def _inspect_error(path: Path, capsys: pytest.CaptureFixture[str]) -> str:
    capsys.readouterr()
    assert main(["inspect", str(path)]) == 1
    (line,) = error_lines(capsys.readouterr().err, "inspect")
    return line


def test_an_info_json_without_codebase_version_is_not_a_lerobot_dataset(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "other" / "meta").mkdir(parents=True)
    (tmp_path / "other" / "meta" / "info.json").write_text(json.dumps({"name": "x", "rows": 3}))
    line = _inspect_error(tmp_path / "other", capsys)
    assert "is not a LeRobot dataset" in line
    assert "'name', 'rows'" in line  # what was found
    assert "convert older datasets" not in line


@pytest.mark.parametrize("version", ["v3.0", "v2.1"])
def test_an_empty_dataset_says_0_episodes(
    version: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ds = make_dataset(tmp_path / "ds", version=version, n_episodes=2, with_video=False)
    info = json.loads((ds / "meta" / "info.json").read_text())
    info["total_episodes"] = 0
    (ds / "meta" / "info.json").write_text(json.dumps(info))
    if version == "v3.0":
        shutil.rmtree(ds / "meta" / "episodes")
    else:
        (ds / "meta" / "episodes.jsonl").write_text("")
    line = _inspect_error(ds, capsys)
    assert "has 0 episodes" in line
    assert "no episode metadata" not in line


def test_an_info_json_that_is_a_directory_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ds = make_dataset(tmp_path / "ds", version="v3.0", n_episodes=2, with_video=False)
    (ds / "meta" / "info.json").unlink()
    (ds / "meta" / "info.json").mkdir()
    line = _inspect_error(ds, capsys)
    assert "cannot be read: it is a directory" in line
    assert "is missing" not in line

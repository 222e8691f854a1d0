"""`sieve inspect` and `sieve export`, driven in-process on datasets written to tmp_path."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from factories import DEFAULT_CAMERA, make_dataset
from sieve.cli import main
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot import layout


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_inspect_table(tmp_path: Path, capsys: pytest.CaptureFixture[str], version: str) -> None:
    root = make_dataset(tmp_path / "ds", version=version, n_episodes=3, lengths=[10, 20, 30])
    assert main(["inspect", str(root)]) == 0
    out = capsys.readouterr().out
    assert f"version      {version}" in out
    assert "fps          10" in out
    assert "episodes     3" in out
    assert "frames       60  (episode length min 10 / mean 20.0 / max 30)" in out
    assert "cameras      observation.images.main" in out
    assert "[1] open the drawer" in out
    assert "observation.state        float32   (8,)" in out
    assert "observation.images.main  video     (32, 32, 3)" in out
    assert "gripper_opening" in out


def test_inspect_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = make_dataset(
        tmp_path / "ds", version="v3.0", n_episodes=2, lengths=[5, 7], with_video=False
    )
    assert main(["inspect", str(root), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["version"] == "v3.0"
    assert summary["episodes"] == 2
    assert summary["frames"] == 12
    assert summary["cameras"] == []
    assert summary["numeric_columns"] == [
        "observation.state",
        "action",
    ]
    assert summary["features"]["action"]["shape"] == [4]
    assert summary["fingerprint"] == open_dataset(root).fingerprint()


def test_inspect_bad_dataset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "sieve inspect: error:" in err
    assert "meta/info.json is missing" in err


def test_export_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = make_dataset(tmp_path / "ds", version="v2.1", n_episodes=5, lengths=[8, 9, 10, 11, 12])
    sel = tmp_path / "selection.json"
    sel.write_text(json.dumps({"selected_episodes": [1, 4], "method": "sieve", "budget": 0.4}))
    out_dir = tmp_path / "subset"
    assert (
        main(["export", str(root), "--selection", str(sel), "--out", str(out_dir), "--no-progress"])
        == 0
    )
    text = capsys.readouterr().out
    assert (
        f"wrote 2 episodes (21 frames) to {out_dir} as LeRobot v2.1; videos: 2 copied, 0 re-encoded"
        in text
    )
    assert "to train on the selection in place: --dataset.episodes=[1,4]" in text
    r = open_dataset(out_dir)
    assert r.version == "v2.1"  # the source's format
    assert [r.episode_length(e) for e in range(2)] == [9, 12]
    meta = json.loads((out_dir / layout.SIEVE_EXPORT_PATH).read_text())
    assert meta["original_episode_index"] == [1, 4]
    src = open_dataset(root)
    np.testing.assert_array_equal(r.read_episode(1)["action"], src.read_episode(4)["action"])
    np.testing.assert_array_equal(
        r.read_frames(0, DEFAULT_CAMERA, [0, 8]), src.read_frames(1, DEFAULT_CAMERA, [0, 8])
    )
    # again without --overwrite: refused, the first export untouched
    assert main(["export", str(root), "--selection", str(sel), "--out", str(out_dir)]) == 1
    assert "already exists" in capsys.readouterr().err
    # with --overwrite and a text selection
    sel_txt = tmp_path / "keep.txt"
    sel_txt.write_text("0 2 3\n")
    argv = [
        "export",
        str(root),
        "--selection",
        str(sel_txt),
        "--out",
        str(out_dir),
        "--overwrite",
        "--no-progress",
    ]
    assert main(argv) == 0
    assert open_dataset(out_dir).num_episodes == 3


def test_export_print_only_and_bad_selection(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = make_dataset(
        tmp_path / "ds", version="v3.0", n_episodes=3, lengths=[5, 5, 5], with_video=False
    )
    sel = tmp_path / "sel.json"
    sel.write_text("[2, 0]")
    assert main(["export", str(root), "--selection", str(sel)]) == 0
    assert (
        capsys.readouterr().out.strip()
        == "to train on the selection in place: --dataset.episodes=[0,2]"
    )
    sel.write_text("[0, 8]")
    assert main(["export", str(root), "--selection", str(sel), "--out", str(tmp_path / "o")]) == 1
    assert "selected episode(s) [8] do not exist" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()

"""`sieve segment` driven in-process: exit codes, the parquet it writes, its summary."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from factories import make_dataset
from sieve.cli import main
from sieve.stages.segmentation import SEGMENTS_SCHEMA, segmentation_info


def test_segment_writes_parquet_and_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = make_dataset(tmp_path / "ds", n_episodes=4, lengths=[30, 36, 42, 48], with_video=False)
    out = tmp_path / "out"
    assert main(["segment", str(root), "--out", str(out)]) == 0
    table = pq.read_table(out / "segments.parquet")
    assert table.schema.remove_metadata().equals(SEGMENTS_SCHEMA)
    assert table.num_rows == 12
    assert table.column("end_frame").to_pylist()[-1] == 48
    assert segmentation_info(table)["gripper"] == "action[3]"
    # no temp left; the marker says SIEVE wrote the directory
    assert sorted(p.name for p in out.iterdir()) == [".sieve-output.json", "segments.parquet"]
    text = capsys.readouterr().out
    assert "using action[3] (feature names contain 'gripper'" in text
    assert (
        "threshold: 0 (midpoint of the signal range [-1, 1]); closed = above 0 (open = smaller,"
        " where 4 of 4 episodes start)"
    ) in text
    assert "segments:  12 over 4 episodes (3.00 per episode, min 3, max 3)" in text
    assert "  3 |      4 " in text


def test_segment_options(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = make_dataset(
        tmp_path / "ds",
        version="v2.1",
        n_episodes=2,
        lengths=[40, 40],
        with_video=False,
        gripper=[[10, 12, 20], [30]],
    )
    out = tmp_path / "out"
    args = [
        "segment",
        str(root),
        "--out",
        str(out),
        "--no-progress",
        "--gripper",
        "observation.state[-1]",
        "--gripper-invert",
        "--gripper-threshold",
        "0.5",
        "--min-hold",
        "3",
    ]
    assert main(args) == 0
    rows = pq.read_table(out / "segments.parquet").to_pylist()
    assert [
        (r["episode_index"], r["start_frame"], r["end_frame"], r["gripper_state"]) for r in rows
    ] == [(0, 0, 20, 0), (0, 20, 40, 1), (1, 0, 30, 0), (1, 30, 40, 1)]
    text = capsys.readouterr().out
    assert "using observation.state[-1] (given)" in text
    assert "threshold: 0.5 (given); closed = below 0.5 (open = larger, --gripper-invert)" in text
    assert "min hold:  3 frames" in text


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--gripper", "act[0]"], "gripper column 'act' does not exist"),
        (["--gripper", "action[9]"], "index 9 is out of range"),
        (["--gripper", "action[1:x]"], "cannot parse index '1:x'"),
        (["--min-hold", "0"], "--min-hold must be >= 1 and <= 1000000, got 0"),
    ],
)
def test_segment_bad_input_exits_1_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    root = make_dataset(tmp_path / "ds", n_episodes=1, with_video=False)
    out = tmp_path / "out"
    assert main(["segment", str(root), "--out", str(out), *extra]) == 1
    assert message in capsys.readouterr().err
    assert not (out / "segments.parquet").exists()


def test_segment_no_gripper_found(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = make_dataset(tmp_path / "ds", n_episodes=1, with_video=False, gripper_names=False)
    assert main(["segment", str(root), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert "sieve segment: error: no end-effector signal found" in err
    assert "--gripper 'action[3]'" in err  # the dimension that flips, not a fixed guess


def test_segment_missing_dataset(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["segment", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 1
    assert "sieve segment: error:" in capsys.readouterr().err


def test_segment_defaults_to_the_embedded_dataset(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sieve.io.dispatch import open_dataset
    from sieve.io.embedded import default_dataset_path

    assert main(["segment", "--out", str(tmp_path), "--no-progress"]) == 0
    table = pq.read_table(tmp_path / "segments.parquet")
    reader = open_dataset(default_dataset_path())
    assert sorted(set(table.column("episode_index").to_pylist())) == list(reader.episode_indices)
    # Meta-World demonstrations grasp and release at least once: every episode is split
    ep = table.column("episode_index").to_numpy()
    assert min(np.bincount(ep)[reader.episode_indices]) >= 2
    assert "using action[3]" in capsys.readouterr().out

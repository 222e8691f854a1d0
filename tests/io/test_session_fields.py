"""The LeRobot reader's per-episode session fields (sieve.io.lerobot.session_fields), which
the session check of ``sieve select`` scores (issue 37, item 3)."""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from factories import make_dataset
from sieve.cli import main
from sieve.io.dispatch import open_dataset
from sieve.sim.session_offsets import write_session_pool


def _add_episode_columns(root: Path, columns: dict[str, pa.Array]) -> None:
    """Append columns to the v3.0 episodes table of a dataset written in the test."""
    [path] = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    table = pq.read_table(path)
    for name, values in columns.items():
        table = table.append_column(name, values)
    pq.write_table(table, path)


def test_v3_session_columns_are_episode_metadata(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "ds", version="v3.0", n_episodes=4, with_video=False)
    start = dt.datetime(2024, 5, 1, 9, 30)
    _add_episode_columns(
        root,
        {
            "session": pa.array(["a", "a", "b", "b"]),
            # a time to the second names every episode apart: its calendar date is kept
            "recorded_at": pa.array(
                [start, start + dt.timedelta(hours=1), start + dt.timedelta(days=1), None],
                type=pa.timestamp("us"),
            ),
            "success": pa.array([True, False, True, True]),  # not a session field
        },
    )
    reader = open_dataset(root)
    got = [reader.episode_metadata(ep) for ep in range(4)]
    assert got == [
        {"session": "a", "recorded_at": "2024-05-01"},
        {"session": "a", "recorded_at": "2024-05-01"},
        {"session": "b", "recorded_at": "2024-05-02"},
        {"session": "b"},  # a null is left out for that episode
    ]
    # LeRobot's own columns (stats/..., videos/..., timestamps) never count
    assert open_dataset(make_dataset(tmp_path / "plain", n_episodes=2)).episode_metadata(0) == {}
    # a view made by --episodes gives the same fields
    assert reader.restrict([2, 3]).episode_metadata(2) == got[2]


def test_v21_session_keys_are_episode_metadata(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "ds", version="v2.1", n_episodes=3, with_video=False)
    path = root / "meta" / "episodes.jsonl"
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    days = ["2024-05-01T10:00:00", "2024-05-01T11:00:00", "2024-05-03"]
    for row, day in zip(rows, days, strict=True):
        row["recording_date"] = day
        row["operator_id"] = 7
        row["notes"] = ["not", "a", "scalar"]
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    reader = open_dataset(root)
    assert [reader.episode_metadata(ep) for ep in range(3)] == [
        {"recording_date": "2024-05-01", "operator_id": 7},
        {"recording_date": "2024-05-01", "operator_id": 7},
        {"recording_date": "2024-05-03", "operator_id": 7},
    ]
    with pytest.raises(Exception, match="episode 9 does not exist"):
        reader.episode_metadata(9)


def test_the_session_check_scores_a_session_field(tmp_path: Path) -> None:
    pool = write_session_pool(tmp_path / "ds", seed=0)  # sessions of 10, 20, 10 episodes
    days = ["2024-05-0" + str(1 + int(s)) for s in pool.session]
    _add_episode_columns(pool.root, {"recording_date": pa.array(days)})
    out = tmp_path / "out"
    argv = ["select", str(pool.root), "--budget", "0.5", "--out", str(out), "--no-progress"]
    assert main([*argv, "--proprio-features", "pose"]) == 0
    doc = json.loads((out / "selection.json").read_text())
    scores = {s["source"]: s for s in doc["setup_checks"]["session"]}
    assert set(scores) == {"episode blocks", "recording_date"}
    field = scores["recording_date"]
    assert field["episodes"] == 40
    # pose primitives follow the sessions, which the field names exactly
    assert field["nmi"] > 0.5 > 0.2 > field["chance_max"]
    assert "session-blocks" in [w["code"] for w in doc["warnings"]]

"""write_selection: the shared output files, atomically."""

from __future__ import annotations

import json
import os

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import sieve.io.selection_files as results
from sieve.errors import ConfigError
from sieve.io.selection_files import read_selection, write_selection
from sieve.methods.base import MethodResult


def result(selected=(0, 3), n=5, **kw):
    flags = np.isin(np.arange(n), selected)
    table = pa.table(
        {
            "episode_index": np.arange(n, dtype=np.int64),
            "selected": flags,
            "score": np.linspace(0, 1, n),
        }
    )
    return MethodResult(selected=np.array(selected), episodes=table, **kw)


def test_writes_all_files(tmp_path):
    res = result(
        info={"k": 4, "k_curve": [{"k": 4, "J": 0.5, "R": 3.0, "score": 0.55}]},
        segments=pa.table({"episode_index": [0], "segment_index": [0], "primitive": [1]}),
        extra_tables={"frame_mask": pa.table({"a": [1, 2]})},
    )
    path = write_selection(
        tmp_path / "out",
        res,
        method="random",
        budget=0.4,
        seed=7,
        config={"x": np.int64(3)},
        dataset="/data/ds",
        timings={"select": 1.25},
    )
    doc = read_selection(tmp_path / "out")
    assert path == tmp_path / "out" / "selection.json"
    assert doc["selected_episodes"] == [0, 3]
    assert doc["method"] == "random"
    assert doc["budget"] == 0.4
    assert doc["budget_episodes"] == 2
    assert doc["seed"] == 7
    assert doc["k"] == 4
    assert doc["config"] == {"x": 3}
    assert doc["dataset"] == {"path": "/data/ds"}
    assert doc["num_episodes"] == 5
    assert doc["version"]
    assert doc["pattern_distribution"] is None
    assert "timings" not in doc
    assert doc["timings_file"] == "timings.json"
    assert json.loads((tmp_path / "out" / "timings.json").read_text()) == {"select": 1.25}
    assert sorted(os.listdir(tmp_path / "out")) == [
        ".sieve-output.json",  # lists what SIEVE wrote there, for later runs
        "episodes.parquet",
        "frame_mask.parquet",
        "segments.parquet",
        "selection.json",
        "timings.json",
    ]
    assert pq.read_table(tmp_path / "out" / "episodes.parquet").column_names == [
        "episode_index",
        "selected",
        "score",
    ]
    text = path.read_text()
    assert text == json.dumps(json.loads(text), sort_keys=True, indent=2) + "\n"


def test_failure_while_writing_leaves_no_selection(tmp_path, monkeypatch):
    out = tmp_path / "out"
    write_selection(out, result(), method="m", budget=2, seed=0, config={})
    real = pq.write_table

    def broken(table, where, **kw):
        if str(where).endswith("segments.parquet"):
            raise OSError("disk full")
        return real(table, where, **kw)

    monkeypatch.setattr(results.pq, "write_table", broken)
    seg = pa.table({"episode_index": [0]})
    with pytest.raises(OSError, match="disk full"):
        write_selection(out, result(segments=seg), method="m", budget=2, seed=1, config={})
    # the previous complete selection is untouched, no temporary directory is left
    assert read_selection(out)["seed"] == 0
    assert not [p for p in os.listdir(out) if p.startswith(".sieve-tmp-")]


def test_interrupted_move_leaves_no_selection_json(tmp_path, monkeypatch):
    out = tmp_path / "out"
    write_selection(out, result(), method="m", budget=2, seed=0, config={})
    real = os.replace
    calls = []

    def interrupted(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(src, dst)

    monkeypatch.setattr(results.os, "replace", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_selection(out, result(), method="m", budget=2, seed=1, config={})
    assert not (out / "selection.json").exists()  # an old one must not describe new files
    assert not [p for p in os.listdir(out) if p.startswith(".sieve-tmp-")]
    with pytest.raises(ConfigError, match="no selection found"):
        read_selection(out)


def test_inconsistent_results_are_rejected(tmp_path):
    with pytest.raises(ConfigError, match="disagrees with its selected episodes"):
        write_selection(
            tmp_path,
            MethodResult(
                selected=np.array([1]),
                episodes=pa.table({"episode_index": [0, 1, 2], "selected": [True, False, False]}),
            ),
            method="m",
            budget=1,
            seed=0,
            config={},
        )
    with pytest.raises(ConfigError, match="no 'selected' column"):
        write_selection(
            tmp_path,
            MethodResult(selected=np.array([0]), episodes=pa.table({"episode_index": [0]})),
            method="m",
            budget=1,
            seed=0,
            config={},
        )
    with pytest.raises(ConfigError, match="sorted by unique episode_index"):
        write_selection(
            tmp_path,
            MethodResult(
                selected=np.array([0]),
                episodes=pa.table({"episode_index": [1, 0], "selected": [False, True]}),
            ),
            method="m",
            budget=1,
            seed=0,
            config={},
        )
    assert not (tmp_path / "selection.json").exists()

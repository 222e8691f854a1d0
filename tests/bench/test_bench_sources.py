"""Pools made of several sources (``[[pool.sources]]``): each source recorded with its own
conventions, read by the selection on its own terms, mapped back for the policy; and the
methods of such a pool run end to end in the simulator (tiny sizes: only the mechanics are
asserted, not success rates)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from sieve.bench.config import load_bench_config
from sieve.errors import ConfigError
from sieve.io.dispatch import open_dataset
from sieve.sim.generate import generate_metaworld_dataset
from sieve.sim.quality import QualityMix
from sieve.sim.recording import Recording

TASK = "pick-place-v3"

SOURCES = """
[pool]
max_steps = 60
image_size = 16

[[pool.sources]]
name = "big"
tasks = ["pick-place-v3"]
episodes_per_task = 6
mix = { clean = 0.5, near-duplicate = 0.5 }
seed = 1

[[pool.sources]]
name = "small"
tasks = ["pick-place-v3", "reach-v3"]
episodes_per_task = { "pick-place-v3" = 1, "reach-v3" = 2 }
mix = { clean = 1.0 }
seed = 2
gripper_invert = true
state_scale = 10.0
action_scale = 0.5
fps = 40
"""

RUN = """
[selection]
methods = ["full", "oracle", "random", "random-per-source", "sieve-plus-per-source",
           "sieve-plus-exposure"]
budgets = [0.5]

[training]
steps = 20
batch_size = 32
hidden = [16]

[evaluation]
rollouts_per_task = 1
max_steps = 10
workers = 1
"""


def _config(tmp_path: Path, body: str):
    path = tmp_path / "mix.toml"
    path.write_text(body)
    return load_bench_config(path)


def test_the_pool_is_the_union_of_its_sources(tmp_path):
    config = _config(tmp_path, SOURCES + RUN)
    assert config.pool.tasks == ("pick-place-v3", "reach-v3")
    assert config.pool.episodes_per_task == {"pick-place-v3": 7, "reach-v3": 2}
    # the union's mix: each source's weighted by its size (6 and 3 episodes)
    assert config.pool.mix == pytest.approx({"clean": 0.5 * 6 / 9 + 3 / 9,
                                             "near-duplicate": 0.5 * 6 / 9})  # fmt: skip
    small = config.pool.sources[1]
    assert small.recording == Recording(True, 10.0, 0.5, 40)
    assert small.recording.frame_step == 2


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ('[pool]\ntasks = ["reach-v3"]', "per source"),
        ("fps = 40", "fps must divide"),  # replaced below by fps = 30
        ('name = "big"', "names must differ"),
        ("colour = 1", "unknown keys ['colour']"),
        ('"sieve-plus-exposure"]', "not ['sieve']"),
    ],
)
def test_bad_sources_name_the_problem(tmp_path, change, message):
    body = SOURCES + RUN
    if change.startswith("[pool]"):
        body = body.replace("[pool]", change)
    elif change == "fps = 40":
        body = body.replace("fps = 40", "fps = 30")
    elif change == 'name = "big"':
        body = body.replace('name = "small"', change)
    elif change == "colour = 1":
        body = body.replace("fps = 40", "fps = 40\ncolour = 1")
    else:
        body = body.replace(change, '"sieve-plus-exposure", "sieve"]')
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        _config(tmp_path, body)


def _arrays(root: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    reader = open_dataset(root)
    return [(d["observation.state"], d["action"]) for _, d in reader.iter_episodes()]


def test_a_source_records_its_own_way_and_maps_back(tmp_path):
    recording = Recording(gripper_invert=True, state_scale=100.0, action_scale=0.5, fps=20)
    kw = {"tasks": [TASK], "episodes_per_task": 2, "mix": QualityMix({"clean": 1.0}),
          "seed": 3, "image_size": 16, "max_steps": 60, "solvable_layouts": False}  # fmt: skip
    native = generate_metaworld_dataset(tmp_path / "native", **kw)
    stored = generate_metaworld_dataset(tmp_path / "stored", recording=recording, **kw)
    assert open_dataset(stored).fps == 20
    assert open_dataset(native).fps == 80
    for (s0, a0), (s1, a1) in zip(_arrays(native), _arrays(stored), strict=True):
        assert len(s1) == len(s0[::4])
        np.testing.assert_allclose(s1, s0[::4] * 100.0, rtol=1e-6)
        np.testing.assert_allclose(a1[:, :3], a0[::4, :3] * 0.5, rtol=1e-6)
        np.testing.assert_allclose(a1[:, 3], -a0[::4, 3] * 0.5, rtol=1e-6)
        back_s, back_a = recording.canonical(s1, a1)
        np.testing.assert_allclose(back_s, s0[::4], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(back_a, a0[::4], rtol=1e-5, atol=1e-6)


def test_the_methods_of_a_pool_of_sources_run_end_to_end(tmp_path, capsys):
    from sieve.cli import main

    path = tmp_path / "mix.toml"
    path.write_text(SOURCES + RUN)
    out = tmp_path / "bench"
    assert main(["bench", "metaworld", "--config", str(path), "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    averages = {(r["method"], r["budget"]) for r in results["summary"] if r["task"] == "average"}
    assert averages == {("full", 1.0)} | {
        (m, 0.5)
        for m in ("oracle", "random", "random-per-source", "sieve-plus-per-source",
                  "sieve-plus-exposure")
    }  # fmt: skip
    per_task = results["episodes_per_task"]
    assert sum(per_task["full@1"].values()) == 9
    for label in ("random@0.5", "random-per-source@0.5", "sieve-plus-per-source@0.5"):
        assert sum(per_task[label].values()) == 5, label  # 0.5 of 9, rounded half up
    pools = sorted((out / "pool").iterdir())
    assert [p.name.split("-")[0] for p in pools] == ["big", "small"]
    (run,) = (out / "selections").glob("sieve-plus-per-source-*[0-9a-f]")
    doc = json.loads((run / "mixture.json").read_text())
    rows = {r["name"]: r for r in doc["datasets"]}
    assert [rows["big"]["episodes_after"], rows["small"]["episodes_after"]] == [3, 2]  # 5 x 6:3
    # each source was segmented on its own terms: a segment is closed where Meta-World's
    # gripper effort (+1 closes) is mostly positive, in the small source read through its
    # inverted, halved command
    for name, sign in (("big", 1.0), ("small", -1.0)):
        segments = pq.read_table(run / name / "segments.parquet").to_pylist()
        reader = open_dataset(rows[name]["path"])
        assert segments
        for seg in segments:
            effort = reader.read_episode(seg["episode_index"], ["action"])["action"][:, 3]
            closed = sign * effort[seg["start_frame"] : seg["end_frame"]] > 0
            assert (closed.mean() > 0.5) == (seg["gripper_state"] == 1), (name, seg)
    (exposure,) = (out / "selections").glob("sieve-plus-exposure-*[0-9a-f]")
    doc = json.loads((exposure / "mixture.json").read_text())
    assert doc["dataset_split"] == "exposure"
    assert sum(r["episodes_after"] for r in doc["datasets"]) == 5
    assert "| sieve-plus-exposure | 0.5 |" in (out / "results.md").read_text()

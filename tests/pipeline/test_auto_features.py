"""``--proprio-features auto`` (the default): pose features, and motion features where the
pose primitives follow recording sessions (sieve.pipeline.auto_features; issue 37, item 4).

The pools are written here: :func:`sieve.sim.session_offsets.write_session_pool` (sessions of
10, 20 and 10 episodes whose idle arm and hand rest at a per-session offset; each segment
moves the other arm along one of 4 directions), with and without the offsets, and a pool
whose two sessions move differently, which no feature set can make look alike.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from sklearn.metrics import normalized_mutual_info_score

from sieve.cli import main
from sieve.io.lerobot.writer import LeRobotV3Writer
from sieve.pipeline.mixture_primitives import feature_store
from sieve.sim.session_offsets import SessionPool, add_session_field, write_session_pool


def _select(root: Path, out: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> str:
    argv = ["select", str(root), "--budget", "0.5", "--out", str(out), "--no-progress", *extra]
    assert main(argv) == 0, capsys.readouterr().err
    return capsys.readouterr().out


def _agreement(pool: SessionPool, out: Path) -> tuple[float, float]:
    """NMI of the primitive ids of a run with the motion class and with the session."""
    seg = pq.read_table(out / "segments.parquet")
    episodes = seg.column("episode_index").to_numpy()
    middles = (seg.column("start_frame").to_numpy() + seg.column("end_frame").to_numpy()) // 2
    motion = [
        next(c for (s, e), c in zip(pool.spans[ep], pool.motion[ep], strict=True) if s <= m < e)
        for ep, m in zip(episodes.tolist(), middles.tolist(), strict=True)
    ]
    primitive = seg.column("primitive").to_numpy()
    return (
        float(normalized_mutual_info_score(motion, primitive)),
        float(normalized_mutual_info_score(pool.session[episodes], primitive)),
    )


def _doc(out: Path) -> dict:
    return json.loads((out / "selection.json").read_text())


@pytest.fixture(scope="module")
def session_pool(tmp_path_factory: pytest.TempPathFactory) -> SessionPool:
    return write_session_pool(tmp_path_factory.mktemp("sessions") / "ds", seed=0)


def test_the_default_switches_to_motion_where_primitives_follow_sessions(
    session_pool: SessionPool, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "auto"
    text = _select(session_pool.root, out, capsys, "--report")
    nmi_motion, nmi_session = _agreement(session_pool, out)
    assert nmi_motion > 0.7
    assert nmi_session < 0.2
    doc = _doc(out)
    switch = doc["proprio_features"]
    assert (switch["requested"], switch["used"], switch["reason"]) == (
        "auto",
        "motion",
        "session-blocks",
    )
    assert switch["pose"]["source"] == "episode blocks"
    assert switch["pose"]["nmi"] > 0.5 > 0.2 > switch["motion"]["nmi"]
    assert switch["still_blocks"] is False
    # the run is what motion features select (and says so in its config)
    assert doc["config"]["encoder_options"]["features"] == "motion"
    assert "session-blocks" not in [w["code"] for w in doc["warnings"]]
    # said once, in one line, with the numbers before and after
    line = switch["line"]
    assert line.startswith("motion instead of pose (--proprio-features auto)")
    assert f"NMI {switch['pose']['nmi']:.2f}" in line
    assert f"with motion NMI {switch['motion']['nmi']:.2f}" in line
    assert text.count("motion instead of pose") == 1
    assert text.count("proprio features") == 1
    page = (out / "report.html").read_text()
    assert page.count('id="proprio-features"') == 1
    assert f"NMI {switch['pose']['nmi']:.2f}" in page


def test_pose_and_motion_force_one_set(
    session_pool: SessionPool, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _select(session_pool.root, tmp_path / "pose", capsys, "--proprio-features", "pose")
    nmi_motion, nmi_session = _agreement(session_pool, tmp_path / "pose")
    assert nmi_session > 0.5 > 0.2 > nmi_motion
    doc = _doc(tmp_path / "pose")
    assert "proprio_features" not in doc
    assert "session-blocks" in [w["code"] for w in doc["warnings"]]
    # auto's result is motion's, selection and primitives
    _select(session_pool.root, tmp_path / "auto", capsys)
    _select(session_pool.root, tmp_path / "motion", capsys, "--proprio-features", "motion")
    assert "proprio_features" not in _doc(tmp_path / "motion")
    assert (
        _doc(tmp_path / "auto")["selected_episodes"]
        == _doc(tmp_path / "motion")["selected_episodes"]
    )
    for name in ("episodes.parquet", "segments.parquet"):
        auto = pq.read_table(tmp_path / "auto" / name)
        assert auto.equals(pq.read_table(tmp_path / "motion" / name))


def test_without_sessions_auto_is_pose(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pool = write_session_pool(tmp_path / "ds", offset_scale=0.0, seed=1)
    text = _select(pool.root, tmp_path / "auto", capsys, "--proprio-features", "auto")
    assert "motion instead of pose" not in text
    _select(pool.root, tmp_path / "pose", capsys, "--proprio-features", "pose")
    auto, pose = _doc(tmp_path / "auto"), _doc(tmp_path / "pose")
    assert "proprio_features" not in auto
    assert auto["selected_episodes"] == pose["selected_episodes"]
    assert auto["k"] == pose["k"]
    for name in ("episodes.parquet", "segments.parquet"):
        assert pq.read_table(tmp_path / "auto" / name).equals(
            pq.read_table(tmp_path / "pose" / name)
        )
    # one encoding only: nothing made the run encode again
    assert len(list((tmp_path / "auto" / "embeddings").iterdir())) == 1


def test_a_rerun_reuses_both_encodings(
    session_pool: SessionPool, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "auto"
    _select(session_pool.root, out, capsys)
    stores = sorted((out / "embeddings").iterdir())
    keys = [json.loads((s / "key.json").read_text())["settings"] for s in stores]
    assert sorted(k.get("features", "pose") for k in keys) == ["motion", "pose"]

    def shards() -> dict[str, int]:
        return {str(p): p.stat().st_mtime_ns for s in stores for p in s.glob("shard-*.parquet")}

    before = shards()
    assert len(before) == 2
    first = _doc(out)["selected_episodes"]
    _select(session_pool.root, out, capsys)
    assert shards() == before  # both stores read back, no shard written again
    assert sorted((out / "embeddings").iterdir()) == stores
    assert _doc(out)["selected_episodes"] == first
    # a mixture's shared primitives read the store of the features the run selected with
    found = feature_store(out, _doc(out))
    assert found is not None
    assert found[1]["settings"]["features"] == "motion"
    assert found[1]["settings"]["dim"] == _doc(out)["feature_dim"]
    as_pose = _doc(out)
    as_pose["config"]["encoder_options"]["features"] = "pose"
    found = feature_store(out, as_pose)
    assert found is not None
    assert "features" not in found[1]["settings"]  # the pose store


def _two_way_pool(root: Path, seed: int = 0) -> Path:
    """40 episodes in two sessions of 20 that move the arm along different directions:
    the sessions differ in motion, not by an offset."""
    rng = np.random.default_rng(seed)
    directions = rng.normal(size=(4, 6))
    directions *= 0.5 / np.linalg.norm(directions, axis=1, keepdims=True)
    names = [*(f"arm_{i}" for i in range(6)), "gripper"]
    features = {
        "observation.state": {"dtype": "float32", "shape": [7], "names": names},
        "action": {"dtype": "float32", "shape": [7], "names": names},
    }
    with LeRobotV3Writer(root, fps=10, features=features, robot_type="arm") as writer:
        for ep in range(40):
            classes = 2 * (ep >= 20) + rng.integers(2, size=3)  # session 1: directions 2, 3
            arm, pieces = np.zeros(6), []
            for i, c in enumerate(classes.tolist()):
                n = int(rng.integers(20, 41))
                ease = 0.5 - 0.5 * np.cos(np.pi * np.arange(1, n + 1) / n)
                x = np.zeros((n, 7))
                x[:, :6] = arm + ease[:, None] * directions[c]
                x[:, 6] = float(i % 2)
                arm = x[-1, :6]
                pieces.append(x)
            state = np.vstack(pieces) + rng.normal(scale=0.005, size=(sum(map(len, pieces)), 7))
            action = np.vstack([state[1:], state[-1:]])
            writer.add_episode(
                {
                    "observation.state": state.astype(np.float32),
                    "action": action.astype(np.float32),
                },
                task="move the arm",
            )
    return root


def test_sessions_that_motion_does_not_remove_keep_the_warning(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = _two_way_pool(tmp_path / "ds")
    text = _select(root, tmp_path / "auto", capsys)
    doc = _doc(tmp_path / "auto")
    switch = doc["proprio_features"]
    assert switch["still_blocks"] is True
    assert switch["motion"]["nmi"] > 0.3
    assert "the primitives still follow the sessions" in switch["line"]
    assert "session-blocks" in [w["code"] for w in doc["warnings"]]
    assert "warning (session-blocks)" in text
    assert text.count("motion instead of pose") == 1


def test_a_session_field_of_the_dataset_makes_auto_switch(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # sessions shuffled over the episode indices: no block of episodes shows them
    pool = write_session_pool(tmp_path / "ds", seed=0, interleaved=True)
    _select(pool.root, tmp_path / "no-field", capsys)
    assert "proprio_features" not in _doc(tmp_path / "no-field")
    assert _agreement(pool, tmp_path / "no-field")[1] > 0.5  # pose follows the sessions
    # the recording script's session column in meta/episodes names them
    add_session_field(pool, "recorded_at")
    _select(pool.root, tmp_path / "auto", capsys)
    switch = _doc(tmp_path / "auto")["proprio_features"]
    assert switch["pose"]["source"] == "recorded_at"
    assert "the episodes' 'recorded_at' field" in switch["line"]
    nmi_motion, nmi_session = _agreement(pool, tmp_path / "auto")
    assert nmi_motion > 0.7
    assert nmi_session < 0.2


@pytest.mark.parametrize(
    "texts",
    [
        ["pick the cube", "open the drawer"] * 20,  # the text groups the episodes
        [f"take {i}: pick" for i in range(40)],  # near unique: structure
        [""] * 40,  # no text at all
        [""] * 30 + ["wipe"] * 10,  # a few annotated, the rest empty
    ],
)
def test_the_check_reads_the_text_decision_off_the_runs_scopes(texts: list[str]) -> None:
    """Where sieve-plus made automatic scopes from the task strings, the session check
    takes whether the text groups the episodes from them, with the answer text_groups
    gives on the same strings."""
    from sieve.pipeline.run import _Scopes, _text_groups
    from sieve.stages.task_scopes import resolve_scopes, text_groups

    rng = np.random.default_rng(0)
    vectors = rng.normal(size=(len(texts), 4))
    vectors /= np.linalg.norm(vectors, axis=1, keepdims=True)
    resolved = resolve_scopes(texts, vectors, mode="auto", seed=0)
    n = len(texts)
    with_scopes = _Scopes(texts, np.zeros(n, np.int64), resolved.scope, resolved)
    without = _Scopes(texts, np.zeros(n, np.int64), np.zeros(n, np.int64))
    assert _text_groups(with_scopes) == text_groups(texts) == _text_groups(without)

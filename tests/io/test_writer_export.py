"""LeRobotV3Writer and export_subset: files on disk, round trips, atomicity, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from factories import DEFAULT_CAMERA, expected_frame, make_dataset
from sieve.errors import ConfigError, DatasetFormatError, EpisodeDataError, VideoError
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot import layout
from sieve.io.lerobot.export import export_subset, load_selection, training_episodes_arg
from sieve.io.lerobot.video import VideoFileEncoder
from sieve.io.lerobot.writer import LeRobotV3Writer

FEATURES = {
    "observation.state": {"dtype": "float32", "shape": [3], "names": ["a", "b", "gripper"]},
    "action": {"dtype": "float32", "shape": [2], "names": None},
    "reward": {"dtype": "float64", "shape": [1], "names": None},
    DEFAULT_CAMERA: {"dtype": "video", "shape": [32, 32, 3], "names": None},
}


def _episode(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    return {
        "observation.state": rng.normal(size=(n, 3)).astype(np.float32),
        "action": rng.normal(size=(n, 2)).astype(np.float32),
        "reward": rng.normal(size=n),
    }


def _frames(ep: int, n: int) -> np.ndarray:
    return np.stack([expected_frame(ep, t) for t in range(n)])


def _no_temp_dirs(parent: Path) -> bool:
    return not [p for p in parent.iterdir() if ".tmp-" in p.name or ".old-" in p.name]


def test_writer_layout_matches_lerobot_v3(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    eps = [_episode(rng, n) for n in (12, 15, 9)]
    with LeRobotV3Writer(
        tmp_path / "ds", fps=15, features=FEATURES, robot_type="arm", episodes_per_file=2
    ) as w:
        for i, data in enumerate(eps):
            w.add_episode(
                data,
                task=["reach", "push", "reach"][i],
                videos={DEFAULT_CAMERA: _frames(i, len(data["reward"]))},
            )
    root = tmp_path / "ds"
    info = json.loads((root / layout.INFO_PATH).read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["fps"] == 15
    assert isinstance(info["fps"], int)
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, 36, 2)
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert (
        info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    )
    for name in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert name in info["features"]
    vinfo = info["features"][DEFAULT_CAMERA]["info"]
    assert vinfo["video.codec"] == "h264"
    assert vinfo["video.height"] == 32
    assert vinfo["video.fps"] == 15
    assert sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()) == [
        ".sieve-output.json",  # marks the directory as SIEVE's own (see sieve.io.output_guard)
        "data/chunk-000/file-000.parquet",
        "data/chunk-000/file-001.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
        "meta/info.json",
        "meta/stats.json",
        "meta/tasks.parquet",
        "videos/observation.images.main/chunk-000/file-000.mp4",
        "videos/observation.images.main/chunk-000/file-001.mp4",
    ]
    # tasks.parquet reads back in pandas the way lerobot reads it (task text is the index)
    tasks = pd.read_parquet(root / layout.TASKS_PARQUET)
    assert list(tasks.index) == ["reach", "push"]
    assert tasks.loc["push"].task_index == 1
    ep_table = pq.read_table(root / layout.episodes_path_v3(0, 0)).to_pylist()
    assert [r["dataset_from_index"] for r in ep_table] == [0, 12, 27]
    assert [r["dataset_to_index"] for r in ep_table] == [12, 27, 36]
    assert [r["data/file_index"] for r in ep_table] == [0, 0, 1]
    assert [r[f"videos/{DEFAULT_CAMERA}/file_index"] for r in ep_table] == [0, 0, 1]
    assert [r[f"videos/{DEFAULT_CAMERA}/from_timestamp"] for r in ep_table] == [0.0, 0.8, 0.0]
    assert [r[f"videos/{DEFAULT_CAMERA}/to_timestamp"] for r in ep_table] == [0.8, 1.8, 0.6]
    assert ep_table[1]["tasks"] == ["push"]
    assert ep_table[1]["length"] == 15
    data = pq.read_table(root / "data/chunk-000/file-000.parquet")
    assert str(data.schema.field("observation.state").type) == "fixed_size_list<element: float>[3]"
    assert data.column("index").to_pylist() == list(range(27))
    # every episode starts on a keyframe inside the shared mp4
    with av.open(str(root / "videos/observation.images.main/chunk-000/file-000.mp4")) as c:
        keys = [
            float(p.pts * p.time_base)
            for p in c.demux(c.streams.video[0])
            if p.size and p.is_keyframe
        ]
    assert 0.0 in keys
    assert pytest.approx(0.8) in keys
    stats = json.loads((root / layout.STATS_PATH).read_text())
    allstate = np.concatenate([e["observation.state"] for e in eps])
    np.testing.assert_allclose(stats["observation.state"]["mean"], allstate.mean(0), rtol=1e-5)
    np.testing.assert_allclose(stats["observation.state"]["std"], allstate.std(0), rtol=1e-5)
    assert stats["observation.state"]["count"] == [36]
    assert np.asarray(stats[DEFAULT_CAMERA]["mean"]).shape == (3, 1, 1)
    # and the reader gets it all back
    r = open_dataset(root)
    for i, e in enumerate(eps):
        got = r.read_episode(i, ["observation.state", "action", "reward"])
        for k in e:
            np.testing.assert_array_equal(got[k], e[k])
    assert _no_temp_dirs(tmp_path)


def test_writer_is_atomic_and_validates(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    root = tmp_path / "ds"

    def fail_midway() -> None:
        with LeRobotV3Writer(root, fps=10, features=FEATURES) as w:
            w.add_episode(_episode(rng, 5), task="t", videos={DEFAULT_CAMERA: _frames(0, 5)})
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        fail_midway()
    assert not root.exists()
    assert _no_temp_dirs(tmp_path)

    with LeRobotV3Writer(root, fps=10, features=FEATURES) as w:
        bad = _episode(rng, 5)
        del bad["reward"]
        with pytest.raises(EpisodeDataError, match=r"episode 0: missing column\(s\) \['reward'\]"):
            w.add_episode(bad, task="t", videos={DEFAULT_CAMERA: _frames(0, 5)})
        with pytest.raises(EpisodeDataError, match=r"episode 0 is empty \(0 frames\)"):
            w.add_episode(
                _episode(rng, 0),
                task="t",
                videos={DEFAULT_CAMERA: np.zeros((0, 32, 32, 3), np.uint8)},
            )
        with pytest.raises(
            EpisodeDataError,
            match=r"camera 'observation.images.main' has 4 frames, the data columns have 5",
        ):
            w.add_episode(_episode(rng, 5), task="t", videos={DEFAULT_CAMERA: _frames(0, 4)})
        wrong = _episode(rng, 5)
        wrong["action"] = wrong["action"][:, :1]
        with pytest.raises(
            EpisodeDataError,
            match=r"column 'action' has per-frame shape \(1,\), the feature says \(2,\)",
        ):
            w.add_episode(wrong, task="t", videos={DEFAULT_CAMERA: _frames(0, 5)})
        w.add_episode(_episode(rng, 5), task="t", videos={DEFAULT_CAMERA: _frames(0, 5)})
    assert open_dataset(root).num_episodes == 1

    with pytest.raises(
        DatasetFormatError, match=r"already exists; choose another path or pass overwrite=True"
    ):
        LeRobotV3Writer(root, fps=10, features=FEATURES).open()
    with pytest.raises(ConfigError, match=r"fps must be a positive integer"):
        LeRobotV3Writer(root, fps=7.5, features=FEATURES)
    with LeRobotV3Writer(root, fps=10, features=FEATURES, overwrite=True) as w:
        for i in range(2):
            w.add_episode(_episode(rng, 4), task="t", videos={DEFAULT_CAMERA: _frames(i, 4)})
    assert open_dataset(root).num_episodes == 2
    assert _no_temp_dirs(tmp_path)


@pytest.mark.parametrize(
    ("version", "asked", "written"),
    [
        ("v2.0", None, "v2.1"),  # by default the source's format (v2.0 is written as v2.1)
        ("v2.1", None, "v2.1"),
        ("v3.0", None, "v3.0"),
        ("v2.0", "v3.0", "v3.0"),
        ("v2.1", "v3.0", "v3.0"),
        ("v3.0", "v2.1", "v2.1"),
    ],
)
def test_export_round_trip(tmp_path: Path, version: str, asked: str | None, written: str) -> None:
    src_root = make_dataset(
        tmp_path / "src", version=version, n_episodes=5, seed=7, episodes_per_file=2
    )
    src = open_dataset(src_root)
    res = export_subset(src, [4, 1, 3], tmp_path / "out", version=asked)
    assert res.original_episode_index == [1, 3, 4]
    assert res.videos_copied == 3
    assert res.videos_reencoded == []
    out = open_dataset(tmp_path / "out")
    assert out.version == written
    assert out.num_episodes == 3
    assert out.num_frames == sum(src.episode_length(e) for e in (1, 3, 4))
    meta = json.loads((tmp_path / "out" / layout.SIEVE_EXPORT_PATH).read_text())
    assert meta["original_episode_index"] == [1, 3, 4]
    assert meta["source_fingerprint"] == src.fingerprint()
    assert meta["source_version"] == version
    start = 0
    for new, orig in enumerate([1, 3, 4]):
        a, b = out.read_episode(new), src.read_episode(orig)
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
        n = src.episode_length(orig)
        idx = out.read_episode(new, ["episode_index", "index", "frame_index", "task_index"])
        np.testing.assert_array_equal(idx["episode_index"], np.full(n, new))
        np.testing.assert_array_equal(idx["index"], np.arange(start, start + n))
        np.testing.assert_array_equal(idx["frame_index"], np.arange(n))
        assert out.tasks[idx["task_index"][0]] == src.episode_task(orig)
        start += n
        # copied packets decode to exactly the source pixels
        np.testing.assert_array_equal(
            out.read_frames(new, DEFAULT_CAMERA, np.arange(n)),
            src.read_frames(orig, DEFAULT_CAMERA, np.arange(n)),
        )
    assert _no_temp_dirs(tmp_path)


def test_export_copies_av1_packets(tmp_path: Path) -> None:
    """lerobot's own codec (AV1, decoded by libdav1d): packets are copied, pixels identical."""
    feats = {
        "observation.state": {"dtype": "float32", "shape": [2], "names": None},
        "cam": {"dtype": "video", "shape": [64, 64, 3], "names": None},
    }
    frames = [np.repeat(np.repeat(_frames(e, 12), 2, axis=1), 2, axis=2) for e in range(3)]
    with LeRobotV3Writer(tmp_path / "src", fps=10, features=feats, vcodec="libsvtav1") as w:
        for e in range(3):
            w.add_episode(
                {"observation.state": np.full((12, 2), e, np.float32)},
                task="t",
                videos={"cam": frames[e]},
            )
    src = open_dataset(tmp_path / "src")
    assert src.info["features"]["cam"]["info"]["video.codec"] == "av1"
    res = export_subset(src, [2, 1], tmp_path / "out")
    assert res.videos_copied == 2
    assert not res.videos_reencoded
    out = open_dataset(tmp_path / "out")
    assert out.info["features"]["cam"]["info"]["video.codec"] == "av1"
    for new, orig in enumerate([1, 2]):
        np.testing.assert_array_equal(
            out.read_frames(new, "cam", np.arange(12)), src.read_frames(orig, "cam", np.arange(12))
        )


def test_export_reencodes_episode_not_starting_on_keyframe(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    root = make_dataset(tmp_path / "src", version="v3.0", n_episodes=3, lengths=[20, 20, 20])
    # rewrite the shared mp4 as one stream with a single keyframe: episodes 1, 2 start mid-GOP
    vpath = root / layout.video_path_v3(DEFAULT_CAMERA, 0, 0)
    enc = VideoFileEncoder(
        vpath, fps=10, width=32, height=32, gop=1000, options={"x264-params": "scenecut=0"}
    )
    enc.add_frames(np.concatenate([_frames(e, 20) for e in range(3)]))
    enc.close()
    src = open_dataset(root)
    with caplog.at_level("WARNING", logger="sieve.io.lerobot.export"):
        res = export_subset(src, [0, 2], tmp_path / "out")
    assert res.videos_copied == 1
    assert res.videos_reencoded == [
        {
            "episode": 2,
            "camera": DEFAULT_CAMERA,
            "reason": "the episode does not start on a keyframe in"
            " videos/observation.images.main/chunk-000/file-000.mp4",
        }
    ]
    assert "episode 2, camera observation.images.main: re-encoding" in caplog.text
    out = open_dataset(tmp_path / "out")
    # the re-encoded episode goes to a file of its own
    assert out.episode(1).videos[DEFAULT_CAMERA].path.endswith("file-001.mp4")
    for new, orig in enumerate([0, 2]):
        got = out.read_frames(new, DEFAULT_CAMERA, np.arange(20)).astype(int)
        want = src.read_frames(orig, DEFAULT_CAMERA, np.arange(20)).astype(int)
        assert np.abs(got - want).max() <= 6  # one extra lossy generation at CRF 18
    meta = json.loads((tmp_path / "out" / layout.SIEVE_EXPORT_PATH).read_text())
    assert meta["videos_reencoded"][0]["episode"] == 2


def test_export_bad_input_and_atomicity(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "src", version="v2.1", n_episodes=4, lengths=[10, 10, 10, 10])
    src = open_dataset(root)
    with pytest.raises(
        EpisodeDataError,
        match=r"selected episode\(s\) \[7, 9\] do not exist .*4 episodes, indices 0..3",
    ):
        export_subset(src, [1, 7, 9], tmp_path / "out")
    with pytest.raises(ConfigError, match=r"the selection is empty"):
        export_subset(src, [], tmp_path / "out")
    with pytest.raises(ConfigError, match=r"is the input dataset itself"):
        export_subset(src, [0], root)
    (tmp_path / "taken").mkdir()
    with pytest.raises(
        ConfigError, match=r"taken already exists; choose another path or pass --overwrite"
    ):
        export_subset(src, [0], tmp_path / "taken")
    # a corrupt video in the middle of the selection: nothing is left behind
    (root / layout.video_path_v2(2, DEFAULT_CAMERA, 1000)).write_bytes(b"not an mp4 at all" * 20)
    with pytest.raises(VideoError, match=r"episode_000002.mp4 cannot be opened"):
        export_subset(open_dataset(root), [0, 1, 2, 3], tmp_path / "out")
    assert not (tmp_path / "out").exists()
    assert _no_temp_dirs(tmp_path)


def test_load_selection_formats(tmp_path: Path) -> None:
    (tmp_path / "selection.json").write_text(
        json.dumps({"selected_episodes": [5, 1, 2], "method": "sieve"})
    )
    (tmp_path / "list.json").write_text("[3, 4]")
    (tmp_path / "list.txt").write_text("# kept episodes\n1, 2\n10 11  # tail\n")
    assert load_selection(tmp_path / "selection.json") == [5, 1, 2]
    assert load_selection(tmp_path / "list.json") == [3, 4]
    assert load_selection(tmp_path / "list.txt") == [1, 2, 10, 11]
    (tmp_path / "bad.json").write_text(json.dumps({"episodes": [1]}))
    with pytest.raises(ConfigError, match=r"without 'selected_episodes' \(keys: \['episodes'\]\)"):
        load_selection(tmp_path / "bad.json")
    (tmp_path / "bad.txt").write_text("1 two 3")
    with pytest.raises(ConfigError, match=r"'two' is not an episode index"):
        load_selection(tmp_path / "bad.txt")
    with pytest.raises(ConfigError, match=r"does not exist"):
        load_selection(tmp_path / "nope.json")
    assert training_episodes_arg([0, 4, 9]) == "--dataset.episodes=[0,4,9]"

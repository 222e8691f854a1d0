"""`sieve export` keeps the source's LeRobot version (v2.1 for GR00T and openpi), writes the
layout lerobot v2.1 reads, carries over the metadata files it does not interpret, and
recomputes the stats for the subset."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from factories import DEFAULT_CAMERA, expected_frame, make_dataset
from sieve.cli import main
from sieve.errors import DatasetFormatError
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot import layout
from sieve.io.lerobot._stats import aggregate_stats, numeric_stats
from sieve.io.lerobot.export import export_subset
from sieve.io.output_guard import MARKER
from sieve.io.rlds.writer import write_rlds

KEEP = [3, 1, 4]  # exported in ascending order: new 0, 1, 2 = original 1, 3, 4
MODALITY = b'{\n  "state": {"arm": {"start": 0, "end": 7}},\n  "video": {"main": {}}\n}\n'
#: the keys of meta/info.json lerobot v2.1 (LeRobotDatasetMetadata) reads
V21_INFO_KEYS = {
    "codebase_version",
    "robot_type",
    "total_episodes",
    "total_frames",
    "total_tasks",
    "total_videos",
    "total_chunks",
    "chunks_size",
    "fps",
    "splits",
    "data_path",
    "video_path",
    "features",
}
STAT_NAMES = {"min", "max", "mean", "std", "count"}


def _jsonl(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _with_extras(root: Path) -> Path:
    """GR00T's modality.json, a per-episode annotations file, a scores folder."""
    (root / "meta" / "modality.json").write_bytes(MODALITY)
    rows = [{"episode_index": e, "quality": 10 * e, "note": f"ep {e}"} for e in range(5)]
    (root / "meta" / "annotations.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (root / "scores").mkdir()
    (root / "scores" / "summary.csv").write_bytes(b"episode,score\n0,0.5\n1,0.7\n")
    return root


@pytest.fixture(scope="module")
def v21_source(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.mktemp("formats")
    root = make_dataset(base / "v21", version="v2.1", n_episodes=5, lengths=[12, 15, 9, 14, 11])
    return _with_extras(root)


def _assert_lerobot_v21_layout(root: Path) -> dict[str, Any]:
    """Check ``root`` against what lerobot v2.1 reads; return its info.json."""
    info = json.loads((root / layout.INFO_PATH).read_text())
    assert set(info) >= V21_INFO_KEYS
    assert info["codebase_version"] == "v2.1"
    assert info["data_path"] == layout.DATA_PATH_V2
    episodes = _jsonl(root / layout.EPISODES_JSONL)
    tasks = _jsonl(root / layout.TASKS_JSONL)
    n = info["total_episodes"]
    assert [e["episode_index"] for e in episodes] == list(range(n))
    assert all(isinstance(e["tasks"], list) and e["length"] > 0 for e in episodes)
    assert info["total_frames"] == sum(e["length"] for e in episodes)
    assert [t["task_index"] for t in tasks] == list(range(info["total_tasks"]))
    assert {t for e in episodes for t in e["tasks"]} == {t["task"] for t in tasks}
    assert info["splits"] == {"train": f"0:{n}"}
    assert info["total_chunks"] == 1
    assert info["chunks_size"] == layout.DEFAULT_CHUNK_SIZE
    cameras = [k for k, f in info["features"].items() if f["dtype"] == "video"]
    assert info["video_path"] == (layout.VIDEO_PATH_V2 if cameras else None)
    assert info["total_videos"] == n * len(cameras)
    for cam in cameras:
        video_info = info["features"][cam]["info"]
        assert video_info["video.fps"] == info["fps"]
        assert {"video.codec", "video.height", "video.width", "video.pix_fmt"} <= set(video_info)
    for name in layout.INDEX_COLUMNS:
        assert name in info["features"]
    first = 0
    for e in episodes:
        ep, length = e["episode_index"], e["length"]
        table = pq.read_table(root / info["data_path"].format(episode_chunk=0, episode_index=ep))
        assert set(table.column_names) == set(info["features"]) - set(cameras)
        assert table.schema.field("timestamp").type == pa.float32()
        assert table.column("episode_index").to_pylist() == [ep] * length
        assert table.column("frame_index").to_pylist() == list(range(length))
        assert table.column("index").to_pylist() == list(range(first, first + length))
        first += length
        for cam in cameras:
            assert (
                root / info["video_path"].format(episode_chunk=0, video_key=cam, episode_index=ep)
            ).is_file()
    stats_rows = _jsonl(root / layout.EPISODES_STATS_JSONL)
    assert [r["episode_index"] for r in stats_rows] == list(range(n))
    for row in stats_rows:
        assert set(row["stats"]) == set(info["features"])
        for feat, stats in row["stats"].items():
            assert set(stats) >= STAT_NAMES
            assert np.asarray(stats["count"]).shape == (1,)
            if feat in cameras:  # lerobot checks image stats are (3, 1, 1)
                assert np.asarray(stats["mean"]).shape == (3, 1, 1)
    assert set(json.loads((root / layout.STATS_PATH).read_text())) == set(info["features"])
    return info


def test_v21_source_gives_a_v21_subset_lerobot_reads(v21_source: Path, tmp_path: Path) -> None:
    out = tmp_path / "subset"
    result = export_subset(v21_source, KEEP, out)
    assert result.version == "v2.1"
    assert result.videos_copied == 3
    assert result.videos_reencoded == []
    info = _assert_lerobot_v21_layout(out)
    assert info["total_episodes"] == 3
    subset, source = open_dataset(out), open_dataset(v21_source)
    assert subset.version == "v2.1"
    for new, old in enumerate(sorted(KEEP)):
        a, b = subset.read_episode(new), source.read_episode(old)
        for column in ("observation.state", "action"):
            np.testing.assert_array_equal(a[column], b[column])
        length = source.episode_length(old)
        np.testing.assert_array_equal(
            subset.read_frames(new, DEFAULT_CAMERA, np.arange(length)),
            source.read_frames(old, DEFAULT_CAMERA, np.arange(length)),
        )
        assert subset.episode_task(new) == source.episode_task(old)
        # a v2.x source's own mp4 is copied byte for byte
        assert subset.video_path(new, DEFAULT_CAMERA).read_bytes() == (
            source.video_path(old, DEFAULT_CAMERA).read_bytes()
        )
    meta = json.loads((out / layout.SIEVE_EXPORT_PATH).read_text())
    assert meta["original_episode_index"] == [1, 3, 4]
    assert meta["version"] == "v2.1"
    assert meta["source_version"] == "v2.1"


def test_metadata_files_are_carried_over(v21_source: Path, tmp_path: Path) -> None:
    out = tmp_path / "subset"
    export_subset(v21_source, KEEP, out)
    assert (out / "meta" / "modality.json").read_bytes() == MODALITY
    assert (out / "scores" / "summary.csv").read_bytes() == (
        v21_source / "scores" / "summary.csv"
    ).read_bytes()
    # keyed by episode_index: cut to the exported episodes and renumbered
    assert _jsonl(out / "meta" / "annotations.jsonl") == [
        {"episode_index": 0, "quality": 10, "note": "ep 1"},
        {"episode_index": 1, "quality": 30, "note": "ep 3"},
        {"episode_index": 2, "quality": 40, "note": "ep 4"},
    ]
    meta = json.loads((out / layout.SIEVE_EXPORT_PATH).read_text())
    assert meta["carried_files"] == {
        "copied_as_is": ["meta/modality.json", "scores/summary.csv"],
        "subset_by_episode": ["meta/annotations.jsonl"],
        "not_copied": [],
    }
    # the marker lists every file written, the carried ones included
    marker = json.loads((out / MARKER).read_text())
    written = sorted(
        p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file() and p.name != MARKER
    )
    assert marker["entries"] == written
    assert "meta/modality.json" in written
    assert "scores/summary.csv" in written


def test_stats_are_those_of_the_subset(v21_source: Path, tmp_path: Path) -> None:
    out = tmp_path / "subset"
    export_subset(v21_source, KEEP, out)
    subset = open_dataset(out)
    rows = {r["episode_index"]: r["stats"] for r in _jsonl(out / layout.EPISODES_STATS_JSONL)}
    per_episode = []
    for ep in range(subset.num_episodes):
        data = subset.read_episode(ep)
        mine = {
            col: numeric_stats(np.asarray(data[col], dtype=np.float64).reshape(len(data[col]), -1))
            for col in ("observation.state", "action")
        }
        per_episode.append(mine)
        for col, stats in mine.items():
            for name, value in stats.items():
                np.testing.assert_allclose(rows[ep][col][name], value, rtol=1e-12, atol=1e-12)
        assert rows[ep][DEFAULT_CAMERA]["count"] == [subset.episode_length(ep)]
    dataset_stats = json.loads((out / layout.STATS_PATH).read_text())
    expected = aggregate_stats(per_episode)
    for col in ("observation.state", "action"):
        for name in ("min", "max", "mean", "std", "count"):
            np.testing.assert_allclose(dataset_stats[col][name], expected[col][name], rtol=1e-12)
    # not the source's stats (those cover all five episodes)
    source_stats = json.loads((v21_source / layout.STATS_PATH).read_text())
    assert source_stats["action"]["count"] != dataset_stats["action"]["count"]
    assert dataset_stats["action"]["count"] == [subset.num_frames]


def test_v3_source_to_v21_with_format(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    source_root = make_dataset(
        tmp_path / "v3", version="v3.0", n_episodes=5, lengths=[12, 15, 9, 14, 11],
        episodes_per_file=2,
    )  # fmt: skip
    (source_root / "meta" / "modality.json").write_bytes(MODALITY)
    selection = tmp_path / "keep.txt"
    selection.write_text(" ".join(map(str, KEEP)))
    out = tmp_path / "subset"
    argv = ["export", str(source_root), "--selection", str(selection), "--out", str(out),
            "--format", "lerobot-v2.1", "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "as LeRobot v2.1; videos: 3 copied, 0 re-encoded" in text
    assert "carried over, copied as is: meta/modality.json" in text
    _assert_lerobot_v21_layout(out)
    assert (out / "meta" / "modality.json").read_bytes() == MODALITY
    subset, source = open_dataset(out), open_dataset(source_root)
    for new, old in enumerate(sorted(KEEP)):
        length = source.episode_length(old)
        np.testing.assert_array_equal(
            subset.read_episode(new)["observation.state"],
            source.read_episode(old)["observation.state"],
        )
        # the episode's packets, cut out of the shared mp4: the same pixels
        np.testing.assert_array_equal(
            subset.read_frames(new, DEFAULT_CAMERA, np.arange(length)),
            source.read_frames(old, DEFAULT_CAMERA, np.arange(length)),
        )
    # and back: the default keeps v3.0 for a v3.0 source, modality.json carried too
    argv = ["export", str(source_root), "--selection", str(selection), "--out",
            str(tmp_path / "v3-subset"), "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    assert open_dataset(tmp_path / "v3-subset").version == "v3.0"
    assert (tmp_path / "v3-subset" / "meta" / "modality.json").read_bytes() == MODALITY


@pytest.mark.parametrize(("flag", "written"), [("lerobot", "v2.1"), ("lerobot-v3", "v3.0")])
def test_v20_source(tmp_path: Path, flag: str, written: str) -> None:
    """v2.0 is written as v2.1 (v2.0 plus per-episode stats) unless v3.0 is asked for."""
    root = make_dataset(tmp_path / "v20", version="v2.0", n_episodes=3, lengths=[10, 12, 8])
    selection = tmp_path / "keep.txt"
    selection.write_text("0 2")
    out = tmp_path / "subset"
    argv = ["export", str(root), "--selection", str(selection), "--out", str(out),
            "--format", flag, "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    assert open_dataset(out).version == written
    if written == "v2.1":
        _assert_lerobot_v21_layout(out)


def test_v21_reencoded_and_without_video(v21_source: Path, tmp_path: Path) -> None:
    result = export_subset(v21_source, [0, 2], tmp_path / "re", reencode=True)
    assert len(result.videos_reencoded) == 2
    assert result.videos_copied == 0
    _assert_lerobot_v21_layout(tmp_path / "re")
    subset, source = open_dataset(tmp_path / "re"), open_dataset(v21_source)
    frames = subset.read_frames(1, DEFAULT_CAMERA, np.arange(9)).astype(int)
    assert np.abs(frames - source.read_frames(2, DEFAULT_CAMERA, np.arange(9))).max() <= 8
    export_subset(v21_source, [0, 2], tmp_path / "numeric", no_video=True)
    info = _assert_lerobot_v21_layout(tmp_path / "numeric")
    assert info["total_videos"] == 0
    assert info["video_path"] is None
    assert not (tmp_path / "numeric" / "videos").exists()


def test_links_out_of_the_dataset_are_not_followed(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "ds", version="v2.1", n_episodes=3, with_video=False)
    secret = tmp_path / "secret.txt"
    secret.write_text("not part of the dataset")
    os.symlink(secret, root / "meta" / "outside.json")
    (tmp_path / "elsewhere").mkdir()
    os.symlink(tmp_path / "elsewhere", root / "meta" / "folder")
    (root / "meta" / "inside.json").write_text("{}")
    os.symlink("inside.json", root / "meta" / "alias.json")  # a link within the dataset
    result = export_subset(root, [0, 2], tmp_path / "subset")
    assert result.carried is not None
    assert result.carried.not_copied == [
        {"path": "meta/folder", "reason": "a linked folder"},
        {"path": "meta/outside.json", "reason": "a link out of the dataset"},
    ]
    assert result.carried.copied_as_is == ["meta/alias.json", "meta/inside.json"]
    assert not (tmp_path / "subset" / "meta" / "outside.json").exists()
    assert not (tmp_path / "subset" / "meta" / "folder").exists()
    alias = tmp_path / "subset" / "meta" / "alias.json"
    assert alias.read_text() == "{}"
    assert not alias.is_symlink()


def test_a_file_name_that_cannot_be_a_path_is_refused(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "ds", version="v2.1", n_episodes=2, with_video=False)
    (root / "meta" / "bad\x1bname.json").write_text("{}")
    with pytest.raises(DatasetFormatError, match="control character"):
        export_subset(root, [0], tmp_path / "subset")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # nothing left behind


def test_a_hub_snapshot_s_links_into_blobs_are_carried(tmp_path: Path) -> None:
    """A Hugging Face snapshot is a folder of links into its repository's blobs/."""
    repo = tmp_path / "hub" / "datasets--owner--toy"
    snapshot = repo / "snapshots" / "0123abcd"
    make_dataset(snapshot, version="v2.1", n_episodes=3, with_video=False)
    (repo / "blobs").mkdir()
    (repo / "blobs" / "5f2e").write_bytes(MODALITY)
    os.symlink("../../../blobs/5f2e", snapshot / "meta" / "modality.json")
    result = export_subset(snapshot, [1, 2], tmp_path / "subset")
    assert result.carried is not None
    assert result.carried.copied_as_is == ["meta/modality.json"]
    copied = tmp_path / "subset" / "meta" / "modality.json"
    assert copied.read_bytes() == MODALITY
    assert not copied.is_symlink()


def test_rlds_source(tmp_path: Path) -> None:
    """RLDS: v3.0 by default, v2.1 when asked; images encoded to one mp4 per episode."""
    rng = np.random.default_rng(3)
    episodes = []
    for i, n in enumerate([8, 10, 9]):
        frames = np.stack([expected_frame(i, t) for t in range(n)])
        steps = {
            "observation/state": rng.normal(size=(n, 3)).astype(np.float32),
            "action": rng.normal(size=(n, 2)).astype(np.float32),
            "observation/image_0": frames,
            "is_first": np.arange(n) == 0,
            "language_instruction": [f"task {i % 2}"] * n,
        }
        episodes.append({"steps": steps})
    feats = {
        "observation/state": ("float32", (3,)),
        "action": ("float32", (2,)),
        "observation/image_0": ("image", (32, 32, 3)),
        "is_first": ("bool", ()),
        "language_instruction": ("text", ()),
    }
    root = write_rlds(tmp_path / "rlds", "toy", {"train": episodes}, step_features=feats)
    default = export_subset(root, [0, 2], tmp_path / "v3")
    assert default.version == "v3.0"
    assert default.carried is None
    result = export_subset(root, [0, 2], tmp_path / "v21", version="v2.1")
    assert result.version == "v2.1"
    _assert_lerobot_v21_layout(tmp_path / "v21")
    subset, source = open_dataset(tmp_path / "v21"), open_dataset(root)
    camera = subset.cameras[0]
    for new, old in enumerate([0, 2]):
        a, b = subset.read_episode(new), source.read_episode(old)
        np.testing.assert_array_equal(a["action"], b["action"])
        n = source.episode_length(old)
        decoded = subset.read_frames(new, camera, np.arange(n)).astype(int)
        assert np.abs(decoded - source.read_frames(old, camera, np.arange(n))).max() <= 8


def test_a_parquet_keyed_by_episode_is_cut_and_renumbered(tmp_path: Path) -> None:
    """The embedded dataset's ``meta/sieve_labels.parquet`` (one row per episode) follows the
    episodes into the subset, renumbered, with its schema metadata (it used to be copied as
    is, still naming the source's episode indices)."""
    from sieve.io.embedded import default_dataset_path

    source = default_dataset_path()
    sel = tmp_path / "keep.txt"
    sel.write_text("3 7 41 59")
    out = tmp_path / "subset"
    argv = ["export", str(source), "--selection", str(sel), "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    before = pq.read_table(source / "meta" / "sieve_labels.parquet")
    after = pq.read_table(out / "meta" / "sieve_labels.parquet")
    assert after.column("episode_index").to_pylist() == [0, 1, 2, 3]
    rows = [before.column("episode_index").to_pylist().index(e) for e in (3, 7, 41, 59)]
    for name in before.column_names:
        if name != "episode_index":
            assert after.column(name).to_pylist() == before.take(rows).column(name).to_pylist()
    assert after.schema.metadata == before.schema.metadata
    carried = json.loads((out / "meta" / "sieve_export.json").read_text())["carried_files"]
    assert "meta/sieve_labels.parquet" in carried["subset_by_episode"]

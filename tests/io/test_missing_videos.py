"""Missing videos and sloppy video windows: export's up-front check, --skip-missing-video,
--no-video, a to_timestamp a frame off, inspect, select and the report's gallery."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from factories import DEFAULT_CAMERA, expected_frame, make_dataset
from sieve.cli import main
from sieve.errors import VideoError
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot import layout
from sieve.io.lerobot.export import export_subset

LENGTHS = [20, 22, 24, 26, 28, 30]
TO_TS = layout.video_column(DEFAULT_CAMERA, "to_timestamp")


def _with_missing(tmp_path: Path, version: str) -> tuple[Path, list[int]]:
    """Six episodes; v3.0 two per mp4 with file-001 (episodes 2, 3) deleted, v2.1 the mp4s
    of episodes 1 and 4 deleted. Returns the root and the episodes without video."""
    root = make_dataset(
        tmp_path / "ds",
        version=version,
        n_episodes=6,
        lengths=LENGTHS,
        episodes_per_file=2 if version == "v3.0" else None,
    )
    reader = open_dataset(root)
    gone = [2, 3] if version == "v3.0" else [1, 4]
    for ep in gone:
        reader.video_path(ep, DEFAULT_CAMERA).unlink(missing_ok=True)
    return root, gone


def _shift_to_timestamps(root: Path, frames: float, episodes: list[int] | None = None) -> None:
    """Move the episodes' to_timestamp by ``frames`` frame periods (fps 10) in meta/episodes."""
    for path in sorted((root / "meta" / "episodes").rglob("*.parquet")):
        table = pq.read_table(path)
        column = table.column(TO_TS)
        chosen = [
            episodes is None or int(e) in episodes
            for e in table.column("episode_index").to_pylist()
        ]
        shifted = pc.if_else(chosen, pc.add(column, frames / 10.0), column)
        table = table.set_column(table.column_names.index(TO_TS), TO_TS, shifted)
        pq.write_table(table, path)


def _assert_frames(reader, ep: int, original: int, length: int) -> None:  # type: ignore[no-untyped-def]
    frames = reader.read_frames(ep, DEFAULT_CAMERA, np.arange(length))
    assert frames.shape == (length, 32, 32, 3)
    for t in range(length):
        err = np.abs(frames[t].astype(int) - expected_frame(original, t)).max()
        assert err <= 8, (ep, t, err)


@pytest.mark.parametrize("version", ["v3.0", "v2.1"])
def test_export_lists_every_missing_video_at_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], version: str
) -> None:
    root, gone = _with_missing(tmp_path, version)
    sel = tmp_path / "sel.txt"
    sel.write_text("0 1 2 3 4 5")
    out = tmp_path / "subset"
    argv = ["export", str(root), "--selection", str(sel), "--out", str(out), "--no-progress"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1  # one line
    assert "video problems in 2 episode(s) (2 video(s))" in err
    for ep in gone:
        assert f"episode {ep} {DEFAULT_CAMERA}: " in err
        assert str(open_dataset(root).video_path(ep, DEFAULT_CAMERA).name) in err
    assert "(of 6 selected episodes)" in err
    assert "--skip-missing-video" in err
    assert "--no-video" in err
    assert not out.exists()


@pytest.mark.parametrize("version", ["v3.0", "v2.1"])
def test_skip_missing_video_exports_exactly_the_other_episodes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], version: str
) -> None:
    root, gone = _with_missing(tmp_path, version)
    before = sorted(p.relative_to(root) for p in root.rglob("*"))
    sel = tmp_path / "sel.txt"
    sel.write_text("0 1 2 3 4 5")
    out = tmp_path / "subset"
    argv = ["export", str(root), "--selection", str(sel), "--out", str(out), "--no-progress"]
    assert main([*argv, "--skip-missing-video"]) == 0
    text = capsys.readouterr().out
    kept = [e for e in range(6) if e not in gone]
    assert "left out 2 episode(s) whose videos cannot be read (--skip-missing-video):" in text
    assert ", ".join(str(e) for e in gone) in text
    assert f"--dataset.episodes=[{','.join(str(e) for e in kept)}]" in text
    meta = json.loads((out / layout.SIEVE_EXPORT_PATH).read_text())
    assert meta["original_episode_index"] == kept
    assert [s["episode"] for s in meta["skipped_episodes"]] == gone
    assert all("is missing" in s["reason"] for s in meta["skipped_episodes"])
    subset, source = open_dataset(out), open_dataset(root)
    assert subset.num_episodes == 4
    assert subset.cameras == [DEFAULT_CAMERA]
    for new, old in enumerate(kept):
        assert subset.episode_length(new) == LENGTHS[old]
        np.testing.assert_array_equal(
            subset.read_episode(new)["action"], source.read_episode(old)["action"]
        )
        _assert_frames(subset, new, old, LENGTHS[old])
    assert sorted(p.relative_to(root) for p in root.rglob("*")) == before  # input untouched


@pytest.mark.parametrize("version", ["v3.0", "v2.1"])
def test_no_video_writes_a_dataset_without_cameras(tmp_path: Path, version: str) -> None:
    root, _ = _with_missing(tmp_path, version)
    result = export_subset(root, [0, 2, 3, 5], tmp_path / "numeric", no_video=True)
    assert result.dropped_cameras == [DEFAULT_CAMERA]
    info = json.loads((tmp_path / "numeric" / layout.INFO_PATH).read_text())
    assert info["codebase_version"] == version  # the source's format
    assert not [k for k, f in info["features"].items() if f["dtype"] == "video"]
    assert not (tmp_path / "numeric" / "videos").exists()
    subset, source = open_dataset(tmp_path / "numeric"), open_dataset(root)
    assert subset.cameras == []
    assert subset.num_episodes == 4
    for new, old in enumerate([0, 2, 3, 5]):
        for col in ("observation.state", "action"):
            np.testing.assert_array_equal(
                subset.read_episode(new)[col], source.read_episode(old)[col]
            )
    meta = json.loads((tmp_path / "numeric" / layout.SIEVE_EXPORT_PATH).read_text())
    assert meta["dropped_cameras"] == [DEFAULT_CAMERA]
    assert meta["skipped_episodes"] == []


@pytest.mark.parametrize("shift", [-1.0, 1.0])
def test_a_window_one_frame_off_reads_and_exports(tmp_path: Path, shift: float) -> None:
    root = make_dataset(tmp_path / "ds", version="v3.0", n_episodes=4, lengths=LENGTHS[:4])
    _shift_to_timestamps(root, shift)
    reader = open_dataset(root)
    for ep in range(4):
        _assert_frames(reader, ep, ep, LENGTHS[ep])
    for reencode in (False, True):
        out = tmp_path / f"out-{reencode}"
        result = export_subset(root, [1, 3], out, reencode=reencode)
        assert result.videos_copied == (0 if reencode else 2)
        subset = open_dataset(out)
        for new, old in enumerate([1, 3]):
            _assert_frames(subset, new, old, LENGTHS[old])


def test_a_larger_window_mismatch_is_named_and_reencode_works_round_it(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "ds", version="v3.0", n_episodes=3, lengths=LENGTHS[:3])
    _shift_to_timestamps(root, -5.0, episodes=[1])
    reader = open_dataset(root)
    with pytest.raises(
        VideoError,
        match=r"episode 1, camera 'observation.images.main': meta/episodes says"
        r" videos/observation.images.main/to_timestamp 3.7000s, 17 frames after from_timestamp"
        r" 2.0000s at 10 fps, but the episode's length is 22 frames; fix to_timestamp, or"
        r" export with --reencode",
    ):
        reader.read_frames(1, DEFAULT_CAMERA, [0])
    with pytest.raises(VideoError, match=r"video problems in 1 episode.*--reencode"):
        export_subset(root, [0, 1, 2], tmp_path / "out")
    assert not (tmp_path / "out").exists()
    result = export_subset(root, [0, 1, 2], tmp_path / "out", reencode=True)
    assert result.num_episodes == 3
    subset = open_dataset(tmp_path / "out")
    for ep in range(3):
        _assert_frames(subset, ep, ep, LENGTHS[ep])
    assert not reader.decode_by_index  # the export put it back


def test_inspect_reports_missing_videos(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root, gone = _with_missing(tmp_path, "v2.1")
    assert main(["inspect", str(root)]) == 0
    line = [x for x in capsys.readouterr().out.splitlines() if x.startswith("videos")]
    assert len(line) == 1
    assert "2 episode(s) with video problems (2 videos): episode 1 " in line[0]
    assert "episode_000004.mp4 is missing" in line[0]
    assert main(["inspect", str(root), "--json"]) == 0
    videos = json.loads(capsys.readouterr().out)["video_problems"]
    assert videos["count"] == 2
    assert videos["missing_episodes"] == gone
    clean = make_dataset(tmp_path / "clean", version="v3.0", n_episodes=2)
    assert main(["inspect", str(clean)]) == 0
    assert "videos       ok (1 files, every header read)" in capsys.readouterr().out


def test_select_without_videos_says_so_once_and_the_gallery_sums_up(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    root = make_dataset(tmp_path / "ds", version="v2.1", n_episodes=8)
    reader = open_dataset(root)
    for ep in range(8):
        reader.video_path(ep, DEFAULT_CAMERA).unlink()
    run = tmp_path / "run"
    with caplog.at_level(logging.WARNING):
        assert main(["select", str(root), "--budget", "0.5", "--out", str(run)]) == 0
    said = [r.getMessage() for r in caplog.records if "missing video files" in r.getMessage()]
    assert len(said) == 1
    assert said[0].startswith("8 of 8 episodes have missing video files (8 files")
    assert len(json.loads((run / "selection.json").read_text())["selected_episodes"]) == 4
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        assert main(["report", str(run)]) == 0
    gallery = [r.getMessage() for r in caplog.records if r.name == "sieve.report.gallery"]
    assert len(gallery) == 1
    assert "cannot be read and are left out" in gallery[0]

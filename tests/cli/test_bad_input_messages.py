"""Each bad input named in the safety review gets one line that names the place and the fix."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from _safety import edit_vector_column, one_error
from encoder_helpers import save_tiny_vjepa2
from factories import DEFAULT_CAMERA, expected_frame, make_dataset
from sieve.cli import EXIT_INTERNAL, main
from sieve.features.table import SegmentFeatures
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot import layout
from sieve.io.lerobot.video import VideoFileEncoder
from sieve.stages.segmentation import read_segments


def _error(capsys: pytest.CaptureFixture[str], command: str) -> str:
    return one_error(capsys, command)


@pytest.fixture(scope="module")
def ds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("bad") / "ds"
    return make_dataset(root, version="v3.0", n_episodes=6, lengths=[20] * 6, seed=8)


@pytest.fixture(scope="module")
def emb(ds: Path) -> Path:
    out = ds.parent / "emb"
    assert main(["embed", str(ds), "--out", str(out), "--no-progress"]) == 0
    return out


def _write_features(
    path: Path, f: SegmentFeatures, *, shift: int = 0, drop: int | None = None
) -> Path:
    keep = np.ones(len(f.episode_index), dtype=bool) if drop is None else f.episode_index != drop
    SegmentFeatures(
        episode_index=f.episode_index[keep] + shift,
        segment_index=f.segment_index[keep],
        values=f.values[keep],
    ).to_parquet(path)
    return path


def test_features_are_checked_against_the_dataset(
    ds: Path, emb: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    good = SegmentFeatures.from_parquet(emb / "features.parquet")
    base = ["select", str(ds), "--budget", "3", "--k", "2", "--no-progress", "--features"]

    shifted = _write_features(tmp_path / "shifted.parquet", good, shift=100)
    assert main([*base, str(shifted), "--out", str(tmp_path / "a")]) == 1
    assert "hold episode(s) [100, 101, 102" in _error(capsys, "select")

    missing = _write_features(tmp_path / "missing.parquet", good, drop=4)
    assert main([*base, str(missing), "--out", str(tmp_path / "b")]) == 1
    line = _error(capsys, "select")
    assert "lack 1 episode(s)" in line
    assert "--exclude-episodes 4" in line
    # the advice works: the pool is the other five episodes
    argv = [*base, str(missing), "--exclude-episodes", "4", "--out", str(tmp_path / "b")]
    assert main(argv) == 0
    doc = json.loads((tmp_path / "b" / "selection.json").read_text())
    assert doc["num_episodes"] == 5
    assert 4 not in doc["selected_episodes"]
    assert doc["dataset"]["episodes_used"] == 5

    # features of another dataset (recorded fingerprint differs): refused, --force overrides
    other = make_dataset(tmp_path / "other", version="v3.0", n_episodes=6, lengths=[21] * 6, seed=9)
    assert (
        main(
            [
                *base[:1],
                str(other),
                *base[2:],
                str(emb / "features.parquet"),
                "--out",
                str(tmp_path / "c"),
            ]
        )
        == 1
    )
    assert "were computed on another dataset" in _error(capsys, "select")
    argv = [
        *base[:1],
        str(other),
        *base[2:],
        str(emb / "features.parquet"),
        "--out",
        str(tmp_path / "c"),
        "--force",
    ]
    assert main(argv) == 0


def test_selection_files_are_parsed_strictly(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sel = tmp_path / "sel.json"
    cases = {
        "[2, 3, 5, 1": "starts like JSON but is not valid JSON",
        "\x00\x01\x02binary": "is not a text file",
        "0\n1\ntwo\n": "'two' is not an episode index",
        "[1.5]": "1.5 is not an episode index",
        "": "lists no episodes",
    }
    for text, message in cases.items():
        sel.write_bytes(text.encode("latin-1"))
        assert main(["export", str(ds), "--selection", str(sel), "--out", str(tmp_path / "o")]) == 1
        assert message in _error(capsys, "export")
        assert not (tmp_path / "o").exists()

    # a selection.json made on another dataset: refused, --force exports it
    run = tmp_path / "run"
    other = make_dataset(tmp_path / "other", version="v3.0", n_episodes=6, lengths=[22] * 6, seed=2)
    assert (
        main(
            ["select", str(other), "--budget", "2", "--k", "2", "--out", str(run), "--no-progress"]
        )
        == 0
    )
    argv = [
        "export",
        str(ds),
        "--selection",
        str(run / "selection.json"),
        "--out",
        str(tmp_path / "o"),
    ]
    assert main(argv) == 1
    assert "was made on another dataset" in _error(capsys, "export")
    assert main([*argv, "--force", "--no-progress"]) == 0
    meta = json.loads((tmp_path / "o" / layout.SIEVE_EXPORT_PATH).read_text())
    assert meta["source"] == os.path.realpath(ds)  # absolute, wherever the command ran


def test_empty_and_nan_episodes_point_at_a_flag_that_exists(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = make_dataset(
        tmp_path / "ds", version="v2.1", n_episodes=5, lengths=[20] * 5, with_video=False
    )
    path = root / "data" / "chunk-000" / "episode_000003.parquet"
    edit_vector_column(
        path, "observation.state", lambda v: np.where(np.arange(v.size) == 5, np.nan, v)
    )
    out = tmp_path / "sel"
    argv = ["select", str(root), "--budget", "2", "--k", "2", "--out", str(out), "--no-progress"]
    assert main(argv) == 1
    line = _error(capsys, "select")
    assert "episode 3" in line
    assert "--exclude-episodes 3" in line
    assert main([*argv, "--exclude-episodes", "3"]) == 0
    assert 3 not in json.loads((out / "selection.json").read_text())["selected_episodes"]


def test_corrupt_data_pages_with_an_intact_footer(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = make_dataset(
        tmp_path / "ds", version="v2.1", n_episodes=3, lengths=[40] * 3, with_video=False
    )
    path = root / "data" / "chunk-000" / "episode_000001.parquet"
    column = pq.ParquetFile(path).metadata.row_group(0).column(1)
    data = bytearray(path.read_bytes())
    for k in range(column.data_page_offset + 20, column.data_page_offset + 60):
        data[k] ^= 0x5A  # a damaged page header; the footer still says where everything is
    path.write_bytes(bytes(data))
    assert main(["segment", str(root), "--out", str(tmp_path / "seg"), "--no-progress"]) == 1
    line = _error(capsys, "segment")
    assert "episode 1: data file" in line
    assert "--exclude-episodes 1" in line


def test_damaged_store_shards_are_recomputed_with_a_warning(
    ds: Path, emb: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    out = tmp_path / "emb"
    argv = ["embed", str(ds), "--out", str(out), "--shard-episodes", "2", "--no-progress"]
    assert main(argv) == 0
    empty, flipped = sorted((out / "embeddings").rglob("shard-*.parquet"))[1:]
    empty.write_bytes(b"")
    column = pq.ParquetFile(flipped).metadata.row_group(0).column(2)
    data = bytearray(flipped.read_bytes())
    data[column.data_page_offset + column.total_compressed_size // 2] ^= 0x01
    flipped.write_bytes(bytes(data))
    caplog.clear()
    with caplog.at_level("WARNING", logger="sieve"):
        assert main(argv) == 0  # no --force, no deleting by hand
    warned = sorted(r.getMessage() for r in caplog.records if r.name == "sieve.encoders.store")
    assert warned == sorted([
        f"embedding shard {empty.name} is damaged (empty (0 bytes)); recomputing its episodes"
        " (their list is unreadable too)",
        f"embedding shard {flipped.name} is damaged (CRC mismatch); recomputing its 2 episodes"
        " (4, 5)",
    ])  # fmt: skip
    again = SegmentFeatures.from_parquet(out / "features.parquet")
    clean = SegmentFeatures.from_parquet(emb / "features.parquet")
    np.testing.assert_array_equal(again.episode_index, clean.episode_index)
    np.testing.assert_array_equal(again.values, clean.values)
    assert main(argv) == 0  # the recomputed shards pass the check


def test_image_encoder_given_a_video_checkpoint(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ckpt = save_tiny_vjepa2(tmp_path / "vjepa2")
    argv = ["embed", str(ds), "--out", str(tmp_path / "o"), "--encoder", "image",
            "--encoder-path", str(ckpt), "--device", "cpu", "--no-progress"]  # fmt: skip
    assert main(argv) == 1
    assert "use --encoder vjepa2" in _error(capsys, "embed")


def test_export_of_mixed_codecs_suggests_reencode(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = make_dataset(tmp_path / "ds", version="v2.1", n_episodes=3, lengths=[12] * 3)
    video = root / layout.video_path_v2(1, DEFAULT_CAMERA, 1000)
    video.unlink()
    encoder = VideoFileEncoder(video, fps=10, width=32, height=32, vcodec="libsvtav1")
    encoder.add_frames(np.stack([expected_frame(1, t) for t in range(12)]))
    encoder.close()
    keep = tmp_path / "keep.txt"
    keep.write_text("0 1 2")
    argv = [
        "export",
        str(root),
        "--selection",
        str(keep),
        "--out",
        str(tmp_path / "o"),
        "--no-progress",
    ]
    # a LeRobot v3.0 camera holds one codec: converting the mix is refused
    assert main([*argv, "--format", "lerobot-v3"]) == 1
    line = _error(capsys, "export")
    assert "mixes video codecs: episode 0 is h264, episode 1 is av1" in line
    assert "--reencode" in line
    assert not (tmp_path / "o").exists()
    # kept as v2.1 (the default for a v2.1 source), each episode has its own mp4
    assert main(argv) == 0, capsys.readouterr().err
    # converted to v3.0 with --reencode: one codec
    assert main([*argv, "--format", "lerobot-v3", "--reencode", "--overwrite"]) == 0
    frames = open_dataset(tmp_path / "o").read_frames(1, DEFAULT_CAMERA, [0, 11])
    assert (
        np.abs(frames.astype(int) - np.stack([expected_frame(1, 0), expected_frame(1, 11)])).mean()
        < 8
    )


def test_debug_shows_the_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    argv = ["inspect", str(tmp_path / "nope")]
    assert main(argv) == 1
    assert "Traceback" not in capsys.readouterr().err
    assert main(["--debug", *argv]) == 1
    assert "Traceback" in capsys.readouterr().err
    monkeypatch.setenv("SIEVE_DEBUG", "1")
    assert main(argv) == 1
    assert "Traceback" in capsys.readouterr().err


def test_an_unexpected_error_is_one_line_with_its_own_exit_code(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import sieve.stages.segmentation

    def broken(*args: object, **kwargs: object) -> None:
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(sieve.stages.segmentation, "segment_dataset", broken)
    assert (
        main(["segment", str(ds), "--out", str(tmp_path / "o"), "--no-progress"]) == EXIT_INTERNAL
    )
    line = _error(capsys, "segment")
    assert "unexpected ZeroDivisionError: a bug" in line
    assert "--debug" in line


def test_skip_bad_leaves_out_unusable_episodes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = make_dataset(
        tmp_path / "ds", version="v2.1", n_episodes=6, lengths=[20] * 6, with_video=False
    )
    path = root / "data" / "chunk-000" / "episode_000002.parquet"
    edit_vector_column(path, "action", lambda v: np.where(np.arange(v.size) == 7, np.inf, v))
    (root / "data" / "chunk-000" / "episode_000004.parquet").write_bytes(b"PAR1 broken")

    for command, extra in (("segment", []), ("select", ["--budget", "2", "--k", "2"])):
        out = tmp_path / command
        argv = [command, str(root), "--out", str(out), "--no-progress", *extra]
        assert main(argv) == 1
        capsys.readouterr()
        assert main([*argv, "--skip-bad"]) == 0
        skipped = json.loads((out / "skipped.json").read_text())["skipped"]
        assert [row["episode_index"] for row in skipped] == [2, 4]
        assert "'action' holds NaN/inf (first at frame 1)" in skipped[0]["reason"]
        assert "cannot be read" in skipped[1]["reason"] or "not a readable" in skipped[1]["reason"]
    segments = read_segments(tmp_path / "segment" / "segments.parquet")
    assert sorted(set(segments.column("episode_index").to_pylist())) == [0, 1, 3, 5]
    doc = json.loads((tmp_path / "select" / "selection.json").read_text())
    assert set(doc["selected_episodes"]) <= {0, 1, 3, 5}
    assert doc["dataset"]["episodes_used"] == 4

"""`sieve embed` driven in-process: files written, reuse, --skip-bad, errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from encoder_helpers import (
    corrupt_episode_video,
    restore_episode_video,
    save_tiny_vit,
    save_tiny_vjepa2,
)
from factories import make_dataset
from sieve.cli import main
from sieve.features.table import SegmentFeatures
from sieve.stages.segmentation import read_segments


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save_tiny_vjepa2(tmp_path_factory.mktemp("vjepa2") / "tiny")


def test_embed_vjepa2_writes_features_store_and_reuses(tmp_path: Path, ckpt: Path, capsys) -> None:
    root = make_dataset(tmp_path / "ds", n_episodes=4)
    out = tmp_path / "run"
    args = [
        "embed",
        str(root),
        "--out",
        str(out),
        "--encoder",
        "vjepa2",
        "--encoder-path",
        str(ckpt),
        "--device",
        "cpu",
        "--encoder-batch-size",
        "4",
        "--no-progress",
    ]
    assert main(args) == 0
    line = capsys.readouterr().out
    assert "embedded 12 segments of 4 episodes with vjepa2 (dim 96)" in line
    assert "clips/s" in line
    assert "reused 0 episodes" in line
    feats = SegmentFeatures.from_parquet(out / "features.parquet")
    segs = read_segments(out / "segments.parquet")
    assert feats.values.shape == (segs.num_rows, 96)
    np.testing.assert_array_equal(feats.episode_index, segs.column("episode_index").to_numpy())
    summary = json.loads((out / "embed.json").read_text())
    assert summary["computed_segments"] == 12
    assert summary["settings"]["crop"] == 32
    assert json.loads((out / "skipped.json").read_text()) == {"skipped": []}
    assert len(list((out / "embeddings").glob("vjepa2-*/shard-*.parquet"))) == 1

    assert main(args) == 0
    assert "reused 4 episodes" in capsys.readouterr().out
    again = SegmentFeatures.from_parquet(out / "features.parquet")
    np.testing.assert_array_equal(again.values, feats.values)

    assert main([*args, "--force"]) == 0
    assert "computed 12" in capsys.readouterr().out


def test_embed_skip_bad_records_episode(tmp_path: Path, ckpt: Path, capsys) -> None:
    root = make_dataset(tmp_path / "ds", version="v2.1", n_episodes=3)
    original = corrupt_episode_video(root, 1)
    base = [
        "embed",
        str(root),
        "--encoder",
        "vjepa2",
        "--encoder-path",
        str(ckpt),
        "--device",
        "cpu",
        "--no-progress",
    ]
    assert main([*base, "--out", str(tmp_path / "a")]) == 1
    assert "episode 1" in capsys.readouterr().err
    assert not (tmp_path / "a" / "features.parquet").exists()

    assert main([*base, "--out", str(tmp_path / "b"), "--skip-bad"]) == 0
    assert "skipped 1 unreadable" in capsys.readouterr().out
    skipped = json.loads((tmp_path / "b" / "skipped.json").read_text())["skipped"]
    assert [s["episode_index"] for s in skipped] == [1]
    assert "episode 1" in skipped[0]["reason"]
    feats = SegmentFeatures.from_parquet(tmp_path / "b" / "features.parquet")
    assert sorted(set(feats.episode_index.tolist())) == [0, 2]

    # Skipped episodes are not cached: once the video is repaired, a rerun embeds just it.
    restore_episode_video(root, 1, original)
    assert main([*base, "--out", str(tmp_path / "b"), "--skip-bad"]) == 0
    line = capsys.readouterr().out
    assert "computed 3 in" in line
    assert "reused 2 episodes" in line
    assert json.loads((tmp_path / "b" / "skipped.json").read_text()) == {"skipped": []}
    feats = SegmentFeatures.from_parquet(tmp_path / "b" / "features.parquet")
    assert sorted(set(feats.episode_index.tolist())) == [0, 1, 2]


def test_embed_proprio_default_and_option_errors(tmp_path: Path, capsys) -> None:
    root = make_dataset(tmp_path / "ds", n_episodes=3, with_video=False)
    assert (
        main(["embed", str(root), "--out", str(tmp_path / "p"), "--min-hold", "3", "--no-progress"])
        == 0
    )
    assert "with proprio" in capsys.readouterr().out
    assert main(["embed", str(root), "--out", str(tmp_path / "q"), "--camera", "x"]) == 1
    assert "--encoder proprio does not take --camera" in capsys.readouterr().err
    assert main(["embed", str(root), "--out", str(tmp_path / "q"), "--encoder", "nope"]) == 1
    assert "unknown encoder 'nope'; available:" in capsys.readouterr().err
    assert (
        main(
            [
                "embed",
                str(root),
                "--out",
                str(tmp_path / "q"),
                "--encoder",
                "vjepa2",
                "--encoder-path",
                str(tmp_path),
            ]
        )
        == 1
    )
    assert "has no video streams; use --encoder proprio" in capsys.readouterr().err


def test_embed_image_encoder(tmp_path: Path, capsys) -> None:
    vit = save_tiny_vit(tmp_path / "vit")
    root = make_dataset(tmp_path / "ds", n_episodes=2)
    args = [
        "embed",
        str(root),
        "--out",
        str(tmp_path / "run"),
        "--encoder",
        "image",
        "--encoder-path",
        str(vit),
        "--camera",
        "main",
        "--no-progress",
    ]
    assert main(args) == 0
    assert "with image (dim 48)" in capsys.readouterr().out
    feats = SegmentFeatures.from_parquet(tmp_path / "run" / "features.parquet")
    assert feats.values.shape == (6, 48)
    assert main([*args[:-5], "--no-progress"]) == 1
    assert "--encoder-path: a transformers image backbone" in capsys.readouterr().err

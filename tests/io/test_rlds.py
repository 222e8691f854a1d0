"""RLDS / TFDS builder directories: the TFRecord reader, the dataset reader and the CLI.

The RLDS datasets here are written by :func:`sieve.io.rlds.writer.write_rlds`, SIEVE's own
writer of the TFDS layout (features.json, dataset_info.json, tfrecord shards of
tf.train.Example records), not by tensorflow-datasets, which CI does not install (about
600 MB). docs/rlds.md records the one-off check of the reader against tfds-written data.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from encoder_helpers import save_tiny_vit
from factories import make_dataset
from sieve.cli import main
from sieve.errors import ConfigError, DatasetFormatError, EpisodeDataError
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot.reader import LeRobotReader
from sieve.io.protocol import DatasetReader
from sieve.io.rlds import tfrecord
from sieve.io.rlds.reader import RLDSReader, find_builder_dir, is_rlds_dir, open_rlds
from sieve.io.rlds.writer import write_rlds
from sieve.stages.segmentation import SegmentationConfig, segment_dataset

STEP_FEATURES = {
    "observation/image_0": ("image", (32, 32, 3)),
    "observation/state": ("float32", (8,)),
    "action": ("float32", (4,)),
    "reward": ("float64", ()),
    "is_first": ("bool", ()),
    "is_last": ("bool", ()),
    "is_terminal": ("bool", ()),
    "language_instruction": ("text", ()),
}
META_FEATURES = {"file_path": ("text", ()), "episode_id": ("int32", ())}


def _episode(length: int, task: str, seed: int, image_size: int = 32) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    flags = np.zeros(length, dtype=bool)
    return {
        "steps": {
            "observation/image_0": rng.integers(0, 256, (length, image_size, image_size, 3)).astype(
                np.uint8
            ),
            "observation/state": rng.normal(size=(length, 8)).astype(np.float32),
            "action": rng.normal(size=(length, 4)).astype(np.float32),
            "reward": np.linspace(0, 1, length),
            "is_first": np.r_[True, flags[1:]],
            "is_last": np.r_[flags[1:], True],
            "is_terminal": np.r_[flags[1:], True],
            "language_instruction": [task] * length,
        },
        "metadata": {"file_path": f"/raw/ep{seed}.npy", "episode_id": seed},
    }


@pytest.fixture
def bridge_like(tmp_path: Path) -> tuple[Path, list[dict[str, Any]]]:
    episodes = [_episode(n, f"task {i % 2}", i) for i, n in enumerate([12, 20, 15, 9, 11])]
    root = write_rlds(
        tmp_path / "tfds",
        "bridge_like",
        {"train": episodes, "val": [_episode(7, "held out", 99)]},
        step_features=STEP_FEATURES,
        metadata_features=META_FEATURES,
        episodes_per_shard=2,
    )
    return root, episodes


# --- tfrecord ---------------------------------------------------------------------------


def test_crc32c_known_values() -> None:
    assert tfrecord.crc32c(b"123456789") == 0xE3069283  # the CRC-32C check value
    assert tfrecord._crc_py(b"123456789") == 0xE3069283
    assert tfrecord.crc32c(b"") == 0


def test_example_round_trip() -> None:
    feats = {
        "a": ("float", np.array([1.5, -2.25, 3e-8], dtype=np.float32)),
        "b": ("int64", np.array([0, 1, -1, 2**40, -(2**63), 2**63 - 1, 127, 128])),
        "c": ("bytes", [b"", b"x" * 300, "é".encode()]),
        "empty": ("float", np.zeros(0, dtype=np.float32)),
    }
    back = tfrecord.parse_example(tfrecord.encode_example(feats))
    assert np.array_equal(back["a"][1], feats["a"][1])
    assert back["a"][1].dtype == np.float32
    assert np.array_equal(back["b"][1], feats["b"][1])
    assert back["c"] == ("bytes", feats["c"][1])
    assert len(back["empty"][1]) == 0
    only = tfrecord.parse_example(tfrecord.encode_example(feats), {"a"})
    assert set(only) == {"a"}


def test_unpacked_repeated_values_are_read() -> None:
    """Parsers must accept non-packed repeated scalars (older writers)."""
    v = tfrecord._enc_varint
    floats = b"".join(bytes([0x0D]) + struct.pack("<f", x) for x in (1.0, 2.0))
    ints = b"".join(bytes([0x08]) + v(x) for x in (5, 300))
    feat_f = tfrecord._len_field(2, floats)
    feat_i = tfrecord._len_field(3, ints)
    entries = b"".join(
        tfrecord._len_field(1, tfrecord._len_field(1, k) + tfrecord._len_field(2, f))
        for k, f in ((b"f", feat_f), (b"i", feat_i))
    )
    back = tfrecord.parse_example(tfrecord._len_field(1, entries))
    assert back["f"][1].tolist() == [1.0, 2.0]
    assert back["i"][1].tolist() == [5, 300]


def test_corrupt_and_truncated_records(tmp_path: Path) -> None:
    path = tmp_path / "x.tfrecord"
    tfrecord.write_records(path, [b"hello world, a record", b"second"])
    assert [n for _, n in tfrecord.iter_record_offsets(path)] == [21, 6]
    raw = bytearray(path.read_bytes())
    bad = tmp_path / "bad"
    bad.write_bytes(bytes(raw[:-3]))
    with pytest.raises(DatasetFormatError, match=r"truncated|past the end"):
        list(tfrecord.iter_record_offsets(bad))
    raw[2] ^= 0xFF  # the length field
    bad.write_bytes(bytes(raw))
    with pytest.raises(DatasetFormatError, match="length CRC"):
        list(tfrecord.iter_record_offsets(bad))
    raw = bytearray(path.read_bytes())
    raw[14] ^= 0xFF  # inside the first record's data
    bad.write_bytes(bytes(raw))
    offset, size = next(tfrecord.iter_record_offsets(bad))
    if tfrecord.HAVE_FAST_CRC:
        with bad.open("rb") as fh, pytest.raises(DatasetFormatError, match="data CRC"):
            tfrecord.read_record(fh, offset, size, what="record 0")


# --- the reader -------------------------------------------------------------------------


def test_open_reads_the_tfds_layout(bridge_like: tuple[Path, list[dict[str, Any]]]) -> None:
    root, episodes = bridge_like
    assert is_rlds_dir(root)
    assert is_rlds_dir(root.parent)  # <name>/ holding the version
    assert find_builder_dir(root.parent) == root
    reader = open_dataset(root.parent)
    assert isinstance(reader, RLDSReader)
    assert isinstance(reader, DatasetReader)  # the interface the pipeline uses
    assert not isinstance(reader, LeRobotReader)  # composed, not inherited
    assert reader.num_episodes == 5
    assert reader.num_frames == sum(len(e["steps"]["action"]) for e in episodes)
    assert [reader.episode_length(e) for e in range(5)] == [12, 20, 15, 9, 11]
    assert reader.tasks == ["task 0", "task 1"]
    assert reader.episode_task(1) == "task 1"
    assert reader.cameras == ["observation.image_0"]
    assert set(reader.numeric_columns) == {
        "observation.state", "action", "reward", "is_first", "is_last", "is_terminal",
    }  # fmt: skip
    assert reader.features["reward"].dtype == "float64"
    assert reader.fps == 10.0  # not a known OXE dataset: the default
    assert reader.tfds_id(0) == "bridge_like-train.tfrecord-00000-of-00003__0"
    assert reader.tfds_id(3) == "bridge_like-train.tfrecord-00001-of-00003__1"
    assert reader.episode_metadata(2) == {
        "episode_metadata.file_path": "/raw/ep2.npy",
        "episode_metadata.episode_id": 2,
    }
    summary = reader.summary()
    assert summary["version"] == "rlds (bridge_like 1.0.0, split train)"
    reader.close()


def test_values_are_exact(bridge_like: tuple[Path, list[dict[str, Any]]]) -> None:
    root, episodes = bridge_like
    with open_rlds(root) as reader:
        for ep, src in enumerate(episodes):
            data = reader.read_episode(ep)
            steps = src["steps"]
            assert np.array_equal(data["observation.state"], steps["observation/state"])
            assert data["action"].dtype == np.float32
            assert np.array_equal(data["action"], steps["action"])
            # float64 features are stored as float32 (as TFDS does) and widened on reading
            assert data["reward"].dtype == np.float64
            assert np.array_equal(data["reward"], steps["reward"].astype(np.float32))
            assert data["is_first"].dtype == np.bool_
            assert data["is_first"].tolist() == steps["is_first"].tolist()
            idx = np.array([0, len(steps["action"]) - 1, 3])
            frames = reader.read_frames(ep, "observation.image_0", idx)
            assert np.array_equal(frames, steps["observation/image_0"][idx])  # PNG: lossless
        only = reader.read_episode(1, ["action"])
        assert list(only) == ["action"]


def test_split_and_errors(bridge_like: tuple[Path, list[dict[str, Any]]]) -> None:
    root, _ = bridge_like
    with open_dataset(root, split="val") as val:
        assert val.num_episodes == 1
        assert val.tasks == ["held out"]
        assert val.tfds_id(0) == "bridge_like-val.tfrecord-00000-of-00001__0"
    with pytest.raises(ConfigError, match="no split 'test'"):
        open_rlds(root, split="test")
    with open_rlds(root) as reader:
        with pytest.raises(EpisodeDataError, match="do not exist"):
            reader.read_episode(0, ["nope"])
        with pytest.raises(EpisodeDataError, match="camera"):
            reader.read_frames(0, "observation.image_9", [0])
        with pytest.raises(EpisodeDataError, match="outside"):
            reader.read_frames(0, "observation.image_0", [99])
        view = reader.restrict([1, 3])
        assert view.episode_indices.tolist() == [1, 3]
        assert view.fingerprint() == reader.fingerprint()
        assert view.tfds_id(3) == reader.tfds_id(3)
    shard = root / "bridge_like-train.tfrecord-00002-of-00003"
    shard.unlink()
    with pytest.raises(DatasetFormatError, match="missing"):
        open_rlds(root)


def test_shard_count_mismatch(bridge_like: tuple[Path, list[dict[str, Any]]]) -> None:
    root, _ = bridge_like
    info = json.loads((root / "dataset_info.json").read_text())
    info["splits"][0]["shardLengths"][0] = "3"
    (root / "dataset_info.json").write_text(json.dumps(info))
    with pytest.raises(DatasetFormatError, match="holds 2 records"):
        open_rlds(root)


def test_known_fps_and_oxe_gripper_conventions(tmp_path: Path) -> None:
    eps = [_episode(10, "put the spoon in the pot", 0)]
    root = write_rlds(tmp_path, "bridge", {"train": eps}, step_features={
        "observation/state": ("float32", (8,)), "action": ("float32", (7,)),
    } | {"observation/image_0": ("image", (32, 32, 3))})  # fmt: skip
    eps[0]["steps"]["action"] = np.zeros((10, 7), dtype=np.float32)
    root = write_rlds(tmp_path, "bridge", {"train": eps}, step_features={
        "observation/state": ("float32", (8,)), "action": ("float32", (7,)),
    })  # fmt: skip
    with open_rlds(root) as reader:
        assert reader.fps == 5.0
        det = reader.gripper_convention()
        assert det is not None
        assert str(det.spec) == "action[-1]"
        assert "1 = open" in det.reason
    steps = {"gripper_closed": np.zeros((10, 1), np.float32), "state": np.zeros((10, 3), "f4")}
    root = write_rlds(
        tmp_path,
        "fractal20220817_data",
        {"train": [{"steps": {f"observation/{k}": v for k, v in steps.items()}}]},
        step_features={"observation/gripper_closed": ("float32", (1,)),
                       "observation/state": ("float32", (3,))},
    )  # fmt: skip
    with open_rlds(root) as reader:
        assert reader.fps == 3.0
        det = reader.gripper_convention()
        assert det is not None
        assert str(det.spec) == "observation.gripper_closed"


# --- the same episodes as LeRobot and as RLDS -------------------------------------------


def _lerobot_to_rlds(src: Path, dst: Path) -> Path:
    """Write a LeRobot dataset's episodes as RLDS (frames as PNG, values as they are)."""
    reader = open_dataset(src)
    cam = reader.cameras[0]
    h, w, _ = reader.features[cam].shape
    episodes = []
    for ep in reader.episode_indices.tolist():
        data = reader.read_episode(ep, ["observation.state", "action"])
        n = reader.episode_length(ep)
        episodes.append(
            {
                "steps": {
                    "observation/state": data["observation.state"],
                    "action": data["action"],
                    "observation/image_0": reader.read_frames(ep, cam, np.arange(n)),
                    "is_first": np.arange(n) == 0,
                    "language_instruction": [reader.episode_task(ep)] * n,
                }
            }
        )
    feats = {
        "observation/state": ("float32", tuple(reader.features["observation.state"].shape)),
        "action": ("float32", tuple(reader.features["action"].shape)),
        "observation/image_0": ("image", (h, w, 3)),
        "is_first": ("bool", ()),
        "language_instruction": ("text", ()),
    }
    reader.close()
    return write_rlds(dst, "converted", {"train": episodes}, step_features=feats)


@pytest.fixture
def twin(tmp_path: Path) -> tuple[Path, Path]:
    lerobot = make_dataset(
        tmp_path / "lerobot", version="v3.0", n_episodes=6, lengths=[40, 36, 44, 38, 42, 40]
    )
    return lerobot, _lerobot_to_rlds(lerobot, tmp_path / "rlds")


def test_segmentation_equals_lerobot(twin: tuple[Path, Path]) -> None:
    lerobot, rlds = twin
    config = SegmentationConfig(gripper="action[-1]")
    with open_dataset(lerobot) as a, open_dataset(rlds) as b:
        assert b.tasks == a.tasks
        ta, tb = segment_dataset(a, config), segment_dataset(b, config)
    assert ta.num_rows > a.num_episodes  # the episodes are split
    for col in ("episode_index", "start", "end"):
        if col in ta.column_names:
            assert tb.column(col).to_pylist() == ta.column(col).to_pylist(), col


def test_cli_select_proprio_on_rlds(
    twin: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lerobot, rlds = twin
    runs = {}
    for name, ds in (("lerobot", lerobot), ("rlds", rlds.parent)):
        out = tmp_path / f"sel-{name}"
        argv = ["select", str(ds), "--budget", "3", "--gripper", "action[-1]", "--out", str(out)]
        assert main([*argv, "--no-progress", "--seed", "0"]) == 0
        runs[name] = json.loads((out / "selection.json").read_text())
    assert runs["rlds"]["selected_episodes"] == runs["lerobot"]["selected_episodes"]
    assert runs["rlds"]["dataset"]["split"] == "train"
    capsys.readouterr()
    assert main(["inspect", str(rlds), "--fps", "7"]) == 0
    out = capsys.readouterr().out
    assert "rlds (converted 1.0.0, split train)" in out
    assert "fps          7" in out
    assert main(["inspect", str(lerobot), "--fps", "7"]) != 0  # --fps is for RLDS only


def test_cli_select_image_encoder_and_export(
    twin: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _, rlds = twin
    vit = save_tiny_vit(tmp_path / "vit")
    out = tmp_path / "sel"
    argv = [
        "select", str(rlds), "--budget", "3", "--gripper", "action[-1]", "--out", str(out),
        "--encoder", "image", "--encoder-path", str(vit), "--device", "cpu", "--no-progress",
    ]  # fmt: skip
    assert main(argv) == 0
    sel = json.loads((out / "selection.json").read_text())
    chosen = sel["selected_episodes"]
    assert len(chosen) == 3
    # LeRobot v3.0 subset: images become video, values copied
    sub = tmp_path / "subset"
    argv = ["export", str(rlds), "--selection", str(out / "selection.json"), "--out", str(sub)]
    assert main([*argv, "--no-progress"]) == 0
    with open_dataset(sub) as exported, open_rlds(rlds) as source:
        assert exported.num_episodes == 3
        assert exported.cameras == ["observation.image_0"]
        for new, old in enumerate(sorted(chosen)):
            a = exported.read_episode(new, ["action"])["action"]
            assert np.array_equal(a, source.read_episode(old, ["action"])["action"])
            assert exported.episode_task(new) == source.episode_task(old)
        meta = json.loads((sub / "meta" / "sieve_export.json").read_text())
        assert meta["original_episode_index"] == sorted(chosen)
        assert meta["source_tfds_id"] == [source.tfds_id(e) for e in sorted(chosen)]
    # the tfds ids of the selection
    ids = tmp_path / "ids.txt"
    argv = ["export", str(rlds), "--selection", str(out / "selection.json"), "--out", str(ids)]
    assert main([*argv, "--format", "rlds-ids"]) == 0
    lines = [x for x in ids.read_text().splitlines() if x and not x.startswith("#")]
    assert lines == [f"converted-train.tfrecord-00000-of-00001__{e}" for e in sorted(chosen)]
    assert "builder_from_directory" in capsys.readouterr().out


def test_rlds_ids_refuses_lerobot(twin: tuple[Path, Path], tmp_path: Path) -> None:
    lerobot, _ = twin
    sel = tmp_path / "sel.txt"
    sel.write_text("0\n1\n")
    argv = ["export", str(lerobot), "--selection", str(sel), "--out", str(tmp_path / "ids.txt")]
    assert main([*argv, "--format", "rlds-ids"]) != 0


def test_episodes_parquet_of_rlds_run(twin: tuple[Path, Path], tmp_path: Path) -> None:
    _, rlds = twin
    out = tmp_path / "sel"
    argv = ["select", str(rlds), "--budget", "2", "--gripper", "action[-1]", "--out", str(out)]
    assert main([*argv, "--no-progress"]) == 0
    table = pq.read_table(out / "episodes.parquet")
    assert table.num_rows == 6

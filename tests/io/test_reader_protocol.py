"""One reader interface: the LeRobot and RLDS readers (and the kept-columns wrapper) are
:class:`DatasetReader` s, each around its own :class:`EpisodeTable`, with no inheritance
between them, and they answer the protocol's questions the same way where the formats
agree (restriction, fingerprint, missing episodes) and with the defined "not available"
answer where they do not (splits, TFDS ids, video packets)."""

from __future__ import annotations

import ast
import inspect
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import sieve
from factories import make_dataset
from sieve.errors import EpisodeDataError
from sieve.io.dispatch import open_dataset
from sieve.io.episodes import EpisodeTable
from sieve.io.kept_columns import KeptColumnsReader
from sieve.io.lerobot.reader import LeRobotReader
from sieve.io.protocol import DatasetReader, EpisodeReader
from sieve.io.rlds.reader import RLDSReader
from sieve.io.rlds.writer import write_rlds

_STEP_FEATURES = {
    "observation/image": ("image", (16, 16, 3)),
    "observation/state": ("float32", (3,)),
    "action": ("float32", (2,)),
    "language_instruction": ("text", ()),
}


def _rlds_episode(length: int, task: str, seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    return {
        "steps": {
            "observation/image": rng.integers(0, 256, (length, 16, 16, 3)).astype(np.uint8),
            "observation/state": rng.normal(size=(length, 3)).astype(np.float32),
            "action": rng.normal(size=(length, 2)).astype(np.float32),
            "language_instruction": [task] * length,
        }
    }


@pytest.fixture
def lerobot_root(tmp_path: Path) -> Path:
    return make_dataset(tmp_path / "lerobot", n_episodes=4, image_size=(16, 16), seed=3)


@pytest.fixture
def rlds_root(tmp_path: Path) -> Path:
    episodes = [_rlds_episode(n, f"task {i % 2}", i) for i, n in enumerate([6, 9, 7, 5])]
    return write_rlds(tmp_path / "tfds", "tiny", {"train": episodes}, step_features=_STEP_FEATURES)


def _protocol_members() -> tuple[dict[str, Any], set[str]]:
    """The protocol's methods and properties by name, and its plain data members."""
    members: dict[str, Any] = {}
    data: set[str] = set()
    for proto in (EpisodeReader, DatasetReader):
        for name, value in vars(proto).items():
            if name.startswith("_") and name not in ("__enter__", "__exit__"):
                continue
            if inspect.isfunction(value) or isinstance(value, property):
                members[name] = value
        data.update(vars(proto).get("__annotations__", {}))
    return members, data


def _check_members(reader: object) -> None:
    members, data = _protocol_members()
    cls = type(reader)
    for name, wanted in members.items():
        if isinstance(wanted, property):  # a property, or a plain attribute of the instance
            have = inspect.getattr_static(reader, name, None)
            assert have is not None or name in vars(reader), f"{cls.__name__} lacks {name}"
            assert not callable(getattr(reader, name)), f"{cls.__name__}.{name} is a method"
            continue
        have = inspect.getattr_static(cls, name, None)
        assert inspect.isfunction(have), f"{cls.__name__}.{name} is not a method"
        params = list(inspect.signature(have).parameters.values())
        expected = list(inspect.signature(wanted).parameters.values())
        assert [(p.name, p.kind) for p in params] == [(p.name, p.kind) for p in expected], (
            f"{cls.__name__}.{name} takes {[p.name for p in params]}"
        )
    for name in data:  # plain attributes: present on the instance and settable
        value = getattr(reader, name)
        setattr(reader, name, value)
        assert getattr(reader, name) == value


def test_both_readers_are_dataset_readers_by_composition(
    lerobot_root: Path, rlds_root: Path
) -> None:
    assert RLDSReader.__mro__ == (RLDSReader, object)
    assert LeRobotReader.__mro__ == (LeRobotReader, object)
    assert not issubclass(RLDSReader, LeRobotReader)
    assert not issubclass(LeRobotReader, RLDSReader)
    with open_dataset(lerobot_root) as lerobot, open_dataset(rlds_root) as rlds:
        assert type(lerobot) is LeRobotReader
        assert type(rlds) is RLDSReader
        kept = KeptColumnsReader(lerobot, ["action"])
        for reader in (lerobot, rlds, kept):
            assert isinstance(reader, DatasetReader)
            assert isinstance(reader, EpisodeReader)
            _check_members(reader)
        assert isinstance(lerobot.table, EpisodeTable)
        assert isinstance(rlds.table, EpisodeTable)
        assert lerobot.table is not rlds.table
        # the runtime check means something: the same reader short of one member is not one
        assert not isinstance(_copy_without(rlds, "restrict"), DatasetReader)
        assert isinstance(_copy_without(rlds, None), DatasetReader)


def _copy_without(reader: object, member: str | None) -> object:
    """An object with ``reader``'s state and its class's members less ``member``."""
    space = {
        k: v for k, v in vars(type(reader)).items() if k not in (member, "__dict__", "__weakref__")
    }
    copy = object.__new__(type("Copy", (), space))
    copy.__dict__.update(vars(reader))
    return copy


def _through_the_protocol(reader: DatasetReader) -> dict[str, Any]:
    """What a caller typed against the protocol sees (restriction, errors, frames)."""
    whole = reader.fingerprint()
    first, last = (int(e) for e in reader.episode_indices[[0, -1]])
    view = reader.restrict([last, first])
    again = view.reopen()
    for r in (view, again):
        assert r.episode_indices.tolist() == [first, last]
        assert r.restricted_from == reader.num_episodes
        assert r.fingerprint() == whole
        assert r.episode_task(last) == reader.episode_task(last)
        assert r.num_frames == reader.episode_length(first) + reader.episode_length(last)
    assert reader.restricted_from is None
    assert reader.summary()["fingerprint"] == whole
    missing = int(reader.episode_indices[-1]) + 5
    for ask in (reader.episode, reader.episode_length, reader.episode_metadata, view.episode):
        with pytest.raises(EpisodeDataError, match=f"episode {missing}"):
            ask(missing)
    with pytest.raises(EpisodeDataError, match="leaves no episode"):
        reader.restrict([])
    camera = reader.cameras[0]
    frames = reader.read_frames(first, camera, [0, 2])
    assert frames.dtype == np.uint8
    assert frames.shape[0] == 2
    assert frames.shape[-1] == 3
    assert reader.video_frame_count(first, camera) == reader.episode_length(first)
    assert reader.video_path(first, camera).is_file()
    return {
        "split": reader.split,
        "tfds_id": reader.tfds_id(first),
        "images": reader.frames_are_images,
        "packets": reader.video_packets(first, camera),
        "metadata": dict(reader.episode_metadata(first)),
        "tasks": [reader.episode_task(int(e)) for e in reader.episode_indices],
        "convention": reader.gripper_convention(),
        "holds": reader.holds(["action"]),
    }


def test_the_readers_answer_the_protocol(lerobot_root: Path, rlds_root: Path) -> None:
    with open_dataset(lerobot_root) as lerobot, open_dataset(rlds_root) as rlds:
        seen_lerobot = _through_the_protocol(lerobot)
        seen_rlds = _through_the_protocol(rlds)
    # LeRobot: mp4 packets to copy, no split, no TFDS id, no per-episode metadata
    assert seen_lerobot["split"] is None
    assert seen_lerobot["tfds_id"] is None
    assert seen_lerobot["images"] is False
    assert seen_lerobot["packets"] is not None
    assert seen_lerobot["metadata"] == {}
    assert seen_lerobot["convention"] is None
    # RLDS: frames are images (nothing to copy), the split read and the example's TFDS id
    assert seen_rlds["split"] == "train"
    assert isinstance(seen_rlds["tfds_id"], str)
    assert seen_rlds["tfds_id"]
    assert seen_rlds["images"] is True
    assert seen_rlds["packets"] is None
    assert seen_rlds["tasks"] == ["task 0", "task 1", "task 0", "task 1"]
    assert seen_lerobot["holds"] is False
    assert seen_rlds["holds"] is False


def test_the_kept_columns_wrapper_passes_provenance_to_the_reader(lerobot_root: Path) -> None:
    with open_dataset(lerobot_root) as inner:
        kept = KeptColumnsReader(inner, ["action"])
        kept.source_id = "owner/name@main"
        kept.skipped_bad = {1: "bad frames"}
        kept.read_workers = 0
        assert (inner.source_id, inner.skipped_bad, inner.read_workers) == (
            "owner/name@main",
            {1: "bad frames"},
            0,
        )
        assert kept.fingerprint() == inner.fingerprint()
        assert kept.restrict([0]).fingerprint() == inner.fingerprint()


_READERISH = re.compile(r"(^|\.)(\w*reader|inner|twin|dataset|source)$")


def _reader_probes(root: Path) -> list[str]:
    """``getattr`` / ``hasattr`` calls whose object is named like a reader."""
    found = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if (
                isinstance(node, ast.Call)
                and isinstance(node.func, ast.Name)
                and node.func.id in ("getattr", "hasattr")
                and node.args
                and _READERISH.search(ast.unparse(node.args[0]))
            ):
                found.append(f"{path.relative_to(root)}:{node.lineno} {ast.unparse(node)}")
    return found


def test_no_code_probes_a_reader_for_attributes(tmp_path: Path) -> None:
    assert _reader_probes(Path(sieve.__file__).parent) == []
    # the scan finds one where there is one
    (tmp_path / "probe.py").write_text(
        "def f(reader, data):\n"
        "    return getattr(reader, 'split', None), hasattr(data.reader, 'tfds_id')\n"
    )
    assert len(_reader_probes(tmp_path)) == 2

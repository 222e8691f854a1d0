"""The dataset's columns read once and kept for the later stages: the same blocks, the
same selections, the files read once."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from factories import make_dataset
from sieve.cli import main
from sieve.errors import ConfigError
from sieve.io.dispatch import open_dataset
from sieve.io.kept_columns import KeptColumnsReader
from sieve.io.lerobot.reader import LeRobotReader
from sieve.io.protocol import iter_blocks
from sieve.pipeline.config import SelectConfig
from sieve.pipeline.run import SHARED_READ_BYTES, select_from_dataset
from sieve.pipeline.variants import VARIANTS

COLUMNS = ["observation.state", "action"]


def _blocks(reader, columns, **kwargs):  # type: ignore[no-untyped-def]
    return [
        (b.episodes.tolist(), b.offsets.tolist(), {c: np.array(b.columns[c]) for c in b.columns})
        for b in iter_blocks(reader, columns, **kwargs)
    ]


def _same(a, b) -> None:  # type: ignore[no-untyped-def]
    assert [x[:2] for x in a] == [x[:2] for x in b]
    for (_, _, ca), (_, _, cb) in zip(a, b, strict=True):
        assert list(ca) == list(cb)
        for name in ca:
            np.testing.assert_array_equal(ca[name], cb[name])


class _Counting:
    """Counts the walks that reach the files."""

    def __init__(self, reader: LeRobotReader) -> None:
        self.reader = reader
        self.walks: list[tuple[str, ...]] = []

    def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
        return getattr(self.reader, name)

    def iter_blocks(self, columns, **kwargs):  # type: ignore[no-untyped-def]
        self.walks.append(tuple(columns))
        return self.reader.iter_blocks(columns, **kwargs)


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    return make_dataset(
        tmp_path / "ds", n_episodes=15, with_video=False, episodes_per_file=4, seed=5
    )


def test_later_walks_come_from_memory_with_the_blocks_the_files_give(dataset: Path) -> None:
    plain = open_dataset(dataset)
    files = _Counting(open_dataset(dataset))
    kept = KeptColumnsReader(files, COLUMNS)
    # the first walk asks for one column: it gets only that one, and both are kept
    first = _blocks(kept, ["action"], max_frames=60)
    _same(first, _blocks(plain, ["action"], max_frames=60))
    assert files.walks == [("action", "observation.state")]
    assert kept.kept_bytes == sum(
        a.nbytes for _, _, c in _blocks(plain, COLUMNS) for a in c.values()
    )
    again = _blocks(kept, COLUMNS, max_frames=60, episodes=plain.episode_indices.tolist())
    _same(again, _blocks(plain, COLUMNS, max_frames=60))
    assert len(files.walks) == 1
    assert kept.served == 1
    # another block size, a subset of episodes or another order: the kept rows cut into
    # the blocks the files give (the reader's block plan), without reading the files
    for size, episodes in ((90, None), (25, None), (1000, None), (60, [3, 1]), (40, [9, 2, 3])):
        _same(
            _blocks(kept, COLUMNS, max_frames=size, episodes=episodes),
            _blocks(plain, COLUMNS, max_frames=size, episodes=episodes),
        )
    assert len(files.walks) == 1
    assert kept.served == 6
    # a block of consecutive kept rows is a view of them; one across kept blocks a copy
    whole = next(iter(kept.iter_blocks(["action"], max_frames=10**6)))
    assert whole.episodes.size > len(kept._blocks[0].episodes)
    assert not whole.columns["action"].flags.writeable
    part = next(iter(kept.iter_blocks(["action"], max_frames=30)))
    assert np.shares_memory(part.columns["action"], kept._blocks[0].columns["action"])
    # kept arrays cannot be written into by a stage (the next stage would read the change)
    block = next(iter(kept.iter_blocks(["action"], max_frames=60)))
    with pytest.raises(ValueError, match="read-only"):
        block.columns["action"][0, 0] = 5.0
    kept.release()
    assert kept.kept_bytes == 0
    _same(_blocks(kept, ["action"], max_frames=60), first)
    assert len(files.walks) == 2


class _NoPlan:
    """A reader of files that cannot say its blocks without reading them."""

    def __init__(self, reader: LeRobotReader) -> None:
        self.reader = reader
        self.walks = 0
        self.episode_indices = reader.episode_indices
        self.numeric_columns = reader.numeric_columns
        self.features = reader.features
        self.num_frames = reader.num_frames

    def iter_blocks(self, columns, **kwargs):  # type: ignore[no-untyped-def]
        self.walks += 1
        return self.reader.iter_blocks(columns, **kwargs)

    def block_plan(self, episodes=None, max_frames=0):  # type: ignore[no-untyped-def]
        return None


def test_a_sample_walk_keeps_nothing_and_a_reader_without_a_plan_gets_its_own_blocks(
    dataset: Path,
) -> None:
    plain = open_dataset(dataset)
    files = _Counting(open_dataset(dataset))
    kept = KeptColumnsReader(files, COLUMNS)
    # a walk over some episodes (the end-effector detection's sample) is not kept
    sample = [4, 2, 7]
    _same(_blocks(kept, ["action"], episodes=sample), _blocks(plain, ["action"], episodes=sample))
    assert kept.kept_bytes == 0
    list(kept.iter_blocks(["action"], max_frames=60))  # the whole dataset: kept
    assert kept.holds(COLUMNS)
    assert len(files.walks) == 2
    # a reader without block_plan: only the first walk's blocks are served from memory
    bare = _NoPlan(open_dataset(dataset))
    kept = KeptColumnsReader(bare, COLUMNS)  # type: ignore[arg-type]
    list(kept.iter_blocks(["action"], max_frames=60))
    _same(_blocks(kept, COLUMNS, max_frames=60), _blocks(plain, COLUMNS, max_frames=60))
    assert bare.walks == 1
    _same(_blocks(kept, COLUMNS, max_frames=90), _blocks(plain, COLUMNS, max_frames=90))
    assert bare.walks == 2


def test_columns_too_large_for_the_memory_are_read_each_time(dataset: Path) -> None:
    plain = open_dataset(dataset)
    files = _Counting(open_dataset(dataset))
    # the metadata's estimate is over the limit: nothing is read twice, nothing kept
    small = KeptColumnsReader(files, COLUMNS, max_bytes=1000)
    assert small.kept_info["estimated_bytes"] > 1000
    assert small.kept_info["kept"] is False
    for _ in range(2):
        _same(_blocks(small, ["action"]), _blocks(plain, ["action"]))
    assert files.walks == [("action",), ("action",)]
    assert small.kept_bytes == 0
    # the estimate fits but the blocks do not (counted while reading): dropped, then read
    files.walks.clear()
    tight = KeptColumnsReader(files, COLUMNS, max_bytes=10**9)
    tight.max_bytes = 2000
    _same(_blocks(tight, COLUMNS), _blocks(plain, COLUMNS))
    _same(_blocks(tight, COLUMNS), _blocks(plain, COLUMNS))
    assert len(files.walks) == 2
    assert tight.kept_info["kept"] is False


def test_a_walk_stopped_early_keeps_nothing_and_the_next_one_keeps(dataset: Path) -> None:
    files = _Counting(open_dataset(dataset))
    kept = KeptColumnsReader(files, COLUMNS)
    walk = kept.iter_blocks(["action"], max_frames=40)
    next(walk)
    walk.close()
    assert kept.kept_bytes == 0
    assert not kept.holds(["action"])
    list(kept.iter_blocks(["action"], max_frames=40))
    assert kept.holds(COLUMNS)
    assert kept.kept_bytes > 0
    list(kept.iter_blocks(["observation.state"], max_frames=40))
    assert len(files.walks) == 2


def _count_file_walks(monkeypatch: pytest.MonkeyPatch) -> list[tuple[str, ...]]:
    walks: list[tuple[str, ...]] = []
    original = LeRobotReader.iter_blocks

    def counting(self, columns, **kwargs):  # type: ignore[no-untyped-def]
        walks.append(tuple(columns))
        return original(self, columns, **kwargs)

    monkeypatch.setattr(LeRobotReader, "iter_blocks", counting)
    return walks


@pytest.mark.parametrize("method", ["sieve", "sieve-plus"])
def test_the_selection_is_the_same_and_the_files_are_read_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, method: str
) -> None:
    root = make_dataset(
        tmp_path / "ds",
        n_episodes=36,
        with_video=False,
        episodes_per_file=5,
        seed=9,
        tasks=["pick the cube", "open the drawer", "push the button"],
    )
    walks = _count_file_walks(monkeypatch)
    config = (
        SelectConfig.from_options(**VARIANTS[method].options)
        if method != "sieve"
        else SelectConfig()
    )
    # the encoder keeps no raw features of its own: its fit and encoding each walk the data
    monkeypatch.setattr("sieve.encoders.proprio._CACHE_MAX_BYTES", 0)
    runs = {}
    for memory in (4.0, 0.0):
        walks.clear()
        runs[memory] = select_from_dataset(
            root, 0.5, config=config.with_options(column_memory_gb=memory)
        )
        runs[memory, "walks"] = list(walks)
    assert runs[4.0].selected.tolist() == runs[0.0].selected.tolist()
    kept_info = (runs[4.0].dataset or {}).get("kept_columns")
    # selection.json says what was kept: the state and action, from the segmentation's walk
    assert kept_info["kept"] is True
    assert kept_info["columns"] == ["observation.state", "action"]
    assert kept_info["kept_bytes"] > 0
    assert (runs[0.0].dataset or {}).get("kept_columns", {"kept": False})["kept"] is False
    assert runs[4.0].episodes.equals(runs[0.0].episodes)
    assert runs[4.0].segments.equals(runs[0.0].segments)
    # the segmentation's walk reads both columns and keeps them; the encoder's fit, its
    # encoding and the quality stage (one walk for its two passes) read them from memory
    assert runs[4.0, "walks"] == [("action", "observation.state")]
    if method == "sieve":  # segmentation, the encoder's fit, its encoding
        assert len(runs[0.0, "walks"]) == 3
        assert kept_info["max_bytes"] == SHARED_READ_BYTES  # the paper method's bound
    else:  # and the quality stage (its own copy of the actions for its second pass)
        assert len(runs[0.0, "walks"]) == 4


def test_the_paper_method_reads_a_dataset_over_the_shared_bound_twice(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = make_dataset(tmp_path / "ds", n_episodes=12, with_video=False, episodes_per_file=5)
    walks = _count_file_walks(monkeypatch)
    small = select_from_dataset(root, 0.5)
    assert len(walks) == 1
    walks.clear()
    monkeypatch.setattr("sieve.pipeline.run.SHARED_READ_BYTES", 1000)  # the columns take more
    large = select_from_dataset(root, 0.5)
    assert len(walks) == 2  # segmentation, then the encoder's fit (its raw features kept)
    assert (large.dataset or {})["kept_columns"]["kept"] is False
    assert large.selected.tolist() == small.selected.tolist()


def test_the_cli_flag_keeps_the_selection_and_refuses_a_negative_size(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def select(out: Path, memory: str) -> int:
        args = ["--out", str(out), "--method", "sieve-plus", "--column-memory", memory]
        return main(["select", str(dataset), "--budget", "0.5", "--k", "3", *args, "--no-cache"])

    chosen = []
    for memory in ("4", "0"):
        code = select(tmp_path / f"run{memory}", memory)
        assert code == 0, capsys.readouterr().err
        selection = json.loads((tmp_path / f"run{memory}" / "selection.json").read_text())
        chosen.append(selection["selected_episodes"])
    assert chosen[0] == chosen[1]
    assert len(chosen[0]) == 8
    code = select(tmp_path / "bad", "-1")
    assert code != 0
    assert "--column-memory" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="column_memory_gb"):
        SelectConfig.from_options(column_memory_gb=float("nan"))


def test_everything_else_is_the_wrapped_readers(dataset: Path) -> None:
    import copy

    plain = open_dataset(dataset)
    kept = KeptColumnsReader(plain, COLUMNS)
    assert kept.num_episodes == plain.num_episodes
    assert kept.read_episode(3, ["action"])["action"].shape == (
        plain.episode_length(3),
        plain.features["action"].shape[0],
    )
    twin = copy.copy(kept)  # no recursion through the attribute lookup
    assert twin.inner is plain


def test_two_walks_over_the_same_episodes_ask_the_reader_for_one_plan(dataset: Path) -> None:
    """A second pass over the same episodes with the same block size (the quality stage's,
    the encoder's) reuses the block plan of the first: the plan walks the metadata of every
    episode in Python (1.5 s at 1M episodes). Another order or block size gets its own."""
    plain = open_dataset(dataset)
    files = _Counting(open_dataset(dataset))
    plans: list[int] = []
    real = files.reader.block_plan

    def counted(episodes=None, max_frames=250_000):  # type: ignore[no-untyped-def]
        plans.append(max_frames)
        return real(episodes, max_frames)

    files.block_plan = counted  # type: ignore[attr-defined]
    kept = KeptColumnsReader(files, COLUMNS)
    list(kept.iter_blocks(["action"], max_frames=90))  # kept from this walk
    order = list(range(15))[::-1]
    for _ in range(3):
        _same(
            _blocks(kept, COLUMNS, episodes=order, max_frames=50),
            _blocks(plain, COLUMNS, episodes=order, max_frames=50),
        )
    assert plans == [50]
    _same(_blocks(kept, COLUMNS, max_frames=50), _blocks(plain, COLUMNS, max_frames=50))
    assert plans == [50, 50]
    blocks = list(kept.iter_blocks(["action"], max_frames=50))
    with pytest.raises(ValueError, match="read-only"):
        blocks[0].episodes[0] = 99  # the shared plan cannot be changed by a stage
    assert files.walks == [("action", "observation.state")]
    kept.release()
    list(kept.iter_blocks(["action"], max_frames=50))
    assert len(files.walks) == 2


def test_the_motion_encoding_of_auto_reads_the_kept_columns(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Where ``--proprio-features auto`` switches (primitives that follow recording
    sessions), its motion encoding walks the columns the segmentation kept, not the files;
    a copy over the bound is let go and the motion run reads the files, same selection."""
    from sieve.sim.session_offsets import write_session_pool

    pool = write_session_pool(tmp_path / "sessions", seed=0)
    walks = _count_file_walks(monkeypatch)
    # the encoder keeps no raw features of its own: its fit and encoding each walk the data
    monkeypatch.setattr("sieve.encoders.proprio._CACHE_MAX_BYTES", 0)
    kept = select_from_dataset(pool.root, 0.5)
    assert (kept.extra or {})["proprio_features"]["used"] == "motion"
    assert walks == [("action", "observation.state")]  # the segmentation's walk alone
    walks.clear()
    monkeypatch.setattr("sieve.pipeline.run.SHARED_READ_BYTES", 1000)  # the columns take more
    read = select_from_dataset(pool.root, 0.5)
    assert (read.extra or {})["proprio_features"]["used"] == "motion"
    # the segmentation, then the pose and the motion encoder's fit and encoding
    assert len(walks) == 5
    assert read.selected.tolist() == kept.selected.tolist()

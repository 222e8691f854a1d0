"""Blocks read by a background thread: same items, same order, errors in place."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from factories import make_dataset
from sieve.errors import DatasetFormatError
from sieve.io.dispatch import open_dataset
from sieve.io.protocol import iter_blocks
from sieve.io.read_ahead import read_ahead


def _numbers(n: int, log: list[str], fail_at: int | None = None) -> Iterator[int]:
    try:
        for i in range(n):
            if i == fail_at:
                raise ValueError(f"item {i} is bad")
            log.append(threading.current_thread().name)
            yield i
    finally:
        log.append("closed")


@pytest.mark.parametrize("depth", [0, 1, 3])
def test_items_arrive_in_order_from_the_thread(depth: int) -> None:
    log: list[str] = []
    assert list(read_ahead(_numbers(20, log), depth)) == list(range(20))
    made_by = set(log[:-1])
    assert made_by == ({"MainThread"} if depth == 0 else {"sieve-read-ahead"})
    assert log[-1] == "closed"


def test_an_error_arrives_after_the_items_before_it() -> None:
    got: list[int] = []

    def drain() -> None:
        for item in read_ahead(_numbers(10, [], fail_at=5), 2):
            got.append(item)

    with pytest.raises(ValueError, match="item 5 is bad"):
        drain()
    assert got == [0, 1, 2, 3, 4]


def test_stopping_early_stops_the_thread_and_closes_the_source() -> None:
    log: list[str] = []
    items = read_ahead(_numbers(1000, log), 2)
    assert [next(items) for _ in range(3)] == [0, 1, 2]
    items.close()
    assert log[-1] == "closed"
    assert len(log) - 1 <= 3 + 2 + 1  # at most depth (+ the one in hand) made ahead
    assert not any(t.name == "sieve-read-ahead" for t in threading.enumerate())


def _blocks(reader, columns, **kwargs):  # type: ignore[no-untyped-def]
    return [
        (b.episodes.tolist(), b.offsets.tolist(), {c: b.columns[c].copy() for c in columns})
        for b in iter_blocks(reader, columns, **kwargs)
    ]


@pytest.mark.parametrize("workers", [1, 2, 3])
@pytest.mark.parametrize("one_group", [False, True])
def test_reader_blocks_are_the_same_with_and_without_reading_ahead(
    tmp_path: Path, one_group: bool, workers: int
) -> None:
    root = make_dataset(
        tmp_path / "ds", n_episodes=14, with_video=False, episodes_per_file=5, seed=3
    )
    if one_group:
        for path in (root / "data").rglob("*.parquet"):
            table = pq.read_table(path)
            pq.write_table(table, path, row_group_size=table.num_rows)
    columns = ["observation.state", "action"]
    reader = open_dataset(root)
    reader.read_workers = 0
    here = _blocks(reader, columns, max_frames=70)
    reader = open_dataset(root)
    reader.read_workers = workers
    ahead = _blocks(reader, columns, max_frames=70, episodes=reader.episode_indices.tolist())
    assert len(here) > 4
    assert [b[:2] for b in ahead] == [b[:2] for b in here]
    for (_, _, a), (_, _, b) in zip(ahead, here, strict=True):
        for c in columns:
            np.testing.assert_array_equal(a[c], b[c])
    assert reader._pf is None  # the thread used its own open files


@pytest.mark.parametrize("workers", [1, 2])
def test_a_corrupt_file_is_named_when_read_ahead(tmp_path: Path, workers: int) -> None:
    root = make_dataset(
        tmp_path / "ds", n_episodes=10, with_video=False, episodes_per_file=5, seed=1
    )
    files = sorted((root / "data").rglob("*.parquet"))
    assert len(files) == 2
    files[1].write_bytes(b"PAR1 this is not a parquet file PAR1")
    reader = open_dataset(root)
    reader.read_workers = workers
    seen: list[int] = []

    def drain() -> None:
        for block in iter_blocks(reader, ["action"]):
            seen.extend(block.episodes.tolist())

    with pytest.raises(DatasetFormatError, match=str(files[1].name)):
        drain()
    assert seen == [0, 1, 2, 3, 4]


def test_files_larger_than_a_few_blocks_are_read_by_one_thread(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Several threads each hold a whole file: where a file holds more than FILE_UNIT_BLOCKS
    blocks, one thread reads ahead instead (memory stays a few blocks), the same blocks."""
    from sieve.io.lerobot import reader as reader_module

    root = make_dataset(tmp_path / "ds", n_episodes=12, with_video=False, seed=2)
    columns = ["action"]
    serial = open_dataset(root)
    serial.read_workers = 0
    want = _blocks(serial, columns, max_frames=40)

    def no_threads(*args, **kwargs):  # type: ignore[no-untyped-def]
        raise AssertionError("a file of more than FILE_UNIT_BLOCKS blocks went to threads")

    monkeypatch.setattr(reader_module, "map_ahead", no_threads)
    reader = open_dataset(root)
    reader.read_workers = 3
    assert reader._largest_file_rows() > reader_module.FILE_UNIT_BLOCKS * 40
    got = _blocks(reader, columns, max_frames=40)
    assert [b[:2] for b in got] == [b[:2] for b in want]
    for (_, _, a), (_, _, b) in zip(got, want, strict=True):
        np.testing.assert_array_equal(a["action"], b["action"])

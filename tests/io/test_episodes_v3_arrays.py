"""The v3.0 episode metadata built from its columns as arrays gives the row loop's
episodes (same values, same order, shared strings and tuples); any table it does not take
goes to the row loop, whose errors name what is wrong."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pytest

from factories import make_dataset
from sieve.errors import DatasetFormatError
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot import layout
from sieve.io.lerobot import metadata as meta

_TPL = (layout.DATA_PATH_V3, layout.VIDEO_PATH_V3)
_CAMS = ["observation.images.top", "observation.images.wrist"]


def _table(n: int = 9, *, tasks: list | None = None, cameras: list[str] = _CAMS) -> pa.Table:
    order = [4, 0, 7, 1, 8, 2, 5, 3, 6][:n]  # not sorted
    lengths = [5 + (e % 4) for e in order]
    first = [sum(lengths[:i]) + 3 for i in range(n)]
    cols: dict[str, pa.Array] = {
        "episode_index": pa.array(order, pa.int64()),
        "length": pa.array(lengths, pa.int32()),
        "tasks": pa.array(tasks or [[f"task {e % 3}"] for e in order], pa.list_(pa.string())),
        "data/chunk_index": pa.array([e // 5 for e in order], pa.int64()),
        "data/file_index": pa.array([e % 2 for e in order], pa.int16()),
        "dataset_from_index": pa.array(first, pa.int64()),
        "dataset_to_index": pa.array(
            [a + m for a, m in zip(first, lengths, strict=True)], pa.int64()
        ),
    }
    for k, cam in enumerate(cameras):
        cols[layout.video_column(cam, "chunk_index")] = pa.array([0] * n, pa.int64())
        cols[layout.video_column(cam, "file_index")] = pa.array([e % 3 for e in order])
        cols[layout.video_column(cam, "from_timestamp")] = pa.array(
            [0.1 * e + k for e in order], pa.float32()
        )
        cols[layout.video_column(cam, "to_timestamp")] = pa.array([e + 2 for e in order])
    return pa.table(cols)


def _both(table: pa.Table, cameras: list[str]) -> tuple[object, dict]:
    needed = [c for c in table.column_names]
    arrays = meta._episodes_v3_arrays(table, cameras, *_TPL)
    rows = meta._episodes_v3_rows(Path("meta/episodes"), table, needed, cameras, *_TPL)
    return arrays, rows


@pytest.mark.parametrize("cameras", [[], _CAMS])
@pytest.mark.parametrize(
    "tasks",
    [
        None,  # one task an episode: the dictionary path
        [["a", "b"], None, [], ["a", "b"], ["c"], ["a"], ["c"], ["b", "a"], ["a", "b"]],
    ],
)
def test_the_arrays_give_the_rows_episodes(cameras: list[str], tasks: list | None) -> None:
    table = _table(tasks=tasks, cameras=cameras)
    if not cameras:
        table = table.select([c for c in table.column_names if "images" not in c])
    arrays, rows = _both(table, cameras)
    assert arrays is not None
    assert list(arrays.items()) == list(rows.items())
    # the values shared between episodes are shared as the loop shares them
    by_path = {e.data_path: id(e.data_path) for e in arrays.values()}
    assert all(id(e.data_path) == by_path[e.data_path] for e in arrays.values())
    by_tasks = {e.tasks: id(e.tasks) for e in arrays.values()}
    assert all(id(e.tasks) == by_tasks[e.tasks] for e in arrays.values())


def _replace(table: pa.Table, name: str, values: pa.Array) -> pa.Table:
    return table.set_column(table.schema.get_field_index(name), name, values)


@pytest.mark.parametrize(
    ("name", "values", "message"),
    [
        ("episode_index", pa.array([4, 0, 7, 1, 8, 2, 5, 3, 4]), "episode 4 is listed twice"),
        ("length", pa.array([5, 6, -1, 5, 6, 7, 8, 5, 6]), "episode 7 has length -1"),
        ("length", pa.array([5.0] * 9), None),  # floats: the loop reads them
        ("dataset_to_index", pa.array([0] * 9, pa.int64()), "episode 4 has length"),
        ("episode_index", pa.array([4, 0, None, 1, 8, 2, 5, 3, 6]), "cannot be read"),
        ("tasks", pa.array([["a", None]] * 9, pa.list_(pa.string())), None),
        ("tasks", pa.array(["a"] * 9), None),
    ],
)
def test_other_tables_go_to_the_row_loop(name: str, values: pa.Array, message: str | None) -> None:
    table = _replace(_table(cameras=[]), name, values)
    table = table.select([c for c in table.column_names if "images" not in c])
    assert meta._episodes_v3_arrays(table, [], *_TPL) is None
    if message is None:
        meta._episodes_v3_rows(Path("m"), table, table.column_names, [], *_TPL)
        return
    with pytest.raises(DatasetFormatError, match=message), meta.reading(Path("m")):
        meta._episodes_v3_rows(Path("m"), table, table.column_names, [], *_TPL)


def test_a_dataset_on_disk_reads_the_same(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = make_dataset(tmp_path / "ds", n_episodes=6, episodes_per_file=4)
    fast = open_dataset(root)
    monkeypatch.setattr(meta, "_episodes_v3_arrays", lambda *args: None)
    slow = open_dataset(root)
    assert list(fast.table.episodes.items()) == list(slow.table.episodes.items())
    assert fast.fingerprint() == slow.fingerprint()


def test_the_fingerprint_is_built_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    reader = open_dataset(make_dataset(tmp_path / "ds", n_episodes=3, with_video=False))
    built = []
    payload = type(reader)._fingerprint_payload

    def counted(self):  # type: ignore[no-untyped-def]
        built.append(1)
        return payload(self)

    monkeypatch.setattr(type(reader), "_fingerprint_payload", counted)
    first = reader.fingerprint()
    assert reader.fingerprint() == first
    assert len(built) == 1
    assert first == open_dataset(tmp_path / "ds").fingerprint()

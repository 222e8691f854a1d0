"""Episodes with several tasks: the export keeps every task of an episode and the task of
every frame, renumbered into the subset's task table (v3.0 and v2.1, either way round).

The sources are written by the factories and then given several tasks per episode the way
lerobot stores them: the per-frame ``task_index`` changes inside an episode, the episode's
``tasks`` list (``meta/episodes`` in v3.0, ``meta/episodes.jsonl`` in v2.1) names them, and
the task table (``meta/tasks.parquet`` / ``meta/tasks.jsonl``) holds their texts.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from factories import make_dataset
from sieve.errors import EpisodeDataError
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot import layout
from sieve.io.lerobot.export import export_subset
from sieve.io.lerobot.writer import LeRobotV3Writer, tasks_table

LENGTHS = [20, 24, 22, 26]
TASKS = [
    "pick up the cube",  # 0
    "open the drawer",  # 1: episode 1 only, which is not exported
    "place it in the bowl",  # 2
    "close the drawer",  # 3
    "wipe the table",  # 4
]
#: per source episode, (first frame, task index) of each stretch of frames
STRETCHES = {
    0: [(0, 0), (10, 2)],
    1: [(0, 1)],
    2: [(0, 3), (8, 2), (16, 3)],
    3: [(0, 4), (13, 0)],
}
KEEP = [0, 2, 3]
#: the subset's tasks: in the order the kept episodes name them
SUBSET_TASKS = ["pick up the cube", "place it in the bowl", "close the drawer", "wipe the table"]


def _frame_tasks(ep: int) -> np.ndarray:
    """Episode ``ep``'s per-frame task index in the source."""
    out = np.empty(LENGTHS[ep], dtype=np.int64)
    for k, (start, task) in enumerate(STRETCHES[ep]):
        stop = STRETCHES[ep][k + 1][0] if k + 1 < len(STRETCHES[ep]) else LENGTHS[ep]
        out[start:stop] = task
    return out


def _episode_task_texts(ep: int) -> list[str]:
    return [TASKS[t] for t in dict.fromkeys(task for _, task in STRETCHES[ep])]


def _with_task_column(table: pa.Table) -> pa.Table:
    """``table``'s task_index replaced by the stretches' (rows found by episode and frame)."""
    eps = table.column("episode_index").to_numpy()
    frames = table.column("frame_index").to_numpy()
    values = np.array([_frame_tasks(int(e))[int(f)] for e, f in zip(eps, frames, strict=True)])
    where = table.column_names.index("task_index")
    return table.set_column(where, "task_index", pa.array(values, pa.int64()))


def _multi_task_source(root: Path, version: str) -> Path:
    make_dataset(root, version=version, n_episodes=4, lengths=LENGTHS, seed=3, with_video=False)
    if version == "v3.0":
        for path in sorted((root / "data").rglob("*.parquet")):
            pq.write_table(_with_task_column(pq.read_table(path)), path)
        for path in sorted((root / layout.EPISODES_DIR_V3).rglob("*.parquet")):
            table = pq.read_table(path)
            lists = [_episode_task_texts(int(e)) for e in table.column("episode_index").to_pylist()]
            where = table.column_names.index("tasks")
            table = table.set_column(where, "tasks", pa.array(lists, pa.list_(pa.string())))
            pq.write_table(table, path)
        pq.write_table(tasks_table(TASKS), root / layout.TASKS_PARQUET)
    else:
        for path in sorted((root / "data").rglob("*.parquet")):
            pq.write_table(_with_task_column(pq.read_table(path)), path)
        rows = [
            {"episode_index": ep, "tasks": _episode_task_texts(ep), "length": LENGTHS[ep]}
            for ep in range(4)
        ]
        (root / layout.EPISODES_JSONL).write_text("".join(json.dumps(r) + "\n" for r in rows))
        tasks = [{"task_index": i, "task": t} for i, t in enumerate(TASKS)]
        (root / layout.TASKS_JSONL).write_text("".join(json.dumps(r) + "\n" for r in tasks))
    return root


def _jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def _frame_texts(reader, ep: int) -> list[str]:  # type: ignore[no-untyped-def]
    return [reader.tasks[i] for i in reader.read_episode(ep, ["task_index"])["task_index"]]


@pytest.mark.parametrize(
    ("source", "target"),
    [("v3.0", "v3.0"), ("v2.1", "v2.1"), ("v3.0", "v2.1"), ("v2.1", "v3.0")],
)
def test_every_task_of_an_episode_is_kept(tmp_path: Path, source: str, target: str) -> None:
    src_root = _multi_task_source(tmp_path / "src", source)
    src = open_dataset(src_root)
    assert _frame_texts(src, 2)[7:9] == ["close the drawer", "place it in the bowl"]
    export_subset(src, KEEP, tmp_path / "out", version=target)
    out = open_dataset(tmp_path / "out")
    assert out.version == target
    assert out.tasks == SUBSET_TASKS  # task 1 belongs to episode 1 alone
    for new, old in enumerate(KEEP):
        assert list(out.episode(new).tasks) == _episode_task_texts(old)
        assert _frame_texts(out, new) == _frame_texts(src, old)
        indices = out.read_episode(new, ["task_index"])["task_index"]
        expected = [SUBSET_TASKS.index(TASKS[t]) for t in _frame_tasks(old)]
        np.testing.assert_array_equal(indices, expected)
    if target == "v2.1":
        tasks = _jsonl(tmp_path / "out" / layout.TASKS_JSONL)
        assert tasks == [{"task_index": i, "task": t} for i, t in enumerate(SUBSET_TASKS)]
        stats = _jsonl(tmp_path / "out" / layout.EPISODES_STATS_JSONL)
        task_stats = stats[1]["stats"]["task_index"]  # source episode 2: tasks 3 and 2
        assert (task_stats["min"], task_stats["max"]) == ([1], [2])
        info = json.loads((tmp_path / "out" / layout.INFO_PATH).read_text())
        assert info["total_tasks"] == len(SUBSET_TASKS)
    else:
        table = pq.read_table(tmp_path / "out" / layout.TASKS_PARQUET)
        assert table.column("task").to_pylist() == SUBSET_TASKS
        assert table.column("task_index").to_pylist() == list(range(len(SUBSET_TASKS)))


def test_a_frame_task_missing_from_the_task_table_is_named(tmp_path: Path) -> None:
    root = _multi_task_source(tmp_path / "src", "v2.1")
    tasks = [{"task_index": i, "task": t} for i, t in enumerate(TASKS[:4])]  # no task 4
    (root / layout.TASKS_JSONL).write_text("".join(json.dumps(r) + "\n" for r in tasks))
    with pytest.raises(EpisodeDataError, match=r"episode 3: task_index 4 at frame 0 is not in"):
        export_subset(root, KEEP, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_the_writer_takes_several_tasks_and_checks_the_frame_tasks(tmp_path: Path) -> None:
    feats = {"observation.state": {"dtype": "float32", "shape": [2], "names": None}}
    data = {"observation.state": np.zeros((6, 2), np.float32)}
    with LeRobotV3Writer(tmp_path / "ds", fps=10, features=feats) as writer:
        writer.add_episode(data, task="a")
        writer.add_episode(data, task=["b", "a"], frame_tasks=np.array([0, 0, 1, 1, 0, 0]))
    reader = open_dataset(tmp_path / "ds")
    assert reader.tasks == ["a", "b"]
    assert list(reader.episode(1).tasks) == ["b", "a"]
    assert reader.read_episode(1, ["task_index"])["task_index"].tolist() == [1, 1, 0, 0, 1, 1]
    with LeRobotV3Writer(tmp_path / "bad", fps=10, features=feats) as writer:
        with pytest.raises(EpisodeDataError, match=r"episode 0: frame_tasks has 5 values"):
            writer.add_episode(data, task=["a"], frame_tasks=np.zeros(5, np.int64))
        with pytest.raises(EpisodeDataError, match=r"episode 0: frame_tasks holds 2 at frame 3"):
            writer.add_episode(data, task=["a", "b"], frame_tasks=np.array([0, 0, 1, 2, 0, 0]))
        writer.add_episode(data, task="a")

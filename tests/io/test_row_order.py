"""Data files whose rows are stored in another order than frame order.

LeRobot's format does not say that a data parquet lists its rows by episode and frame. A
file rewritten by a tool that shuffles or re-sorts rows must read as the original: every
episode's rows in frame_index order, so that `sieve select` picks the same episodes and
`sieve export` writes the same bytes. An episode whose frame_index values are not 0..T-1
each once cannot be put in order and is refused with one line naming it.
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

import sieve
from _safety import error_lines
from factories import make_dataset
from sieve.cli import main
from sieve.errors import EpisodeDataError
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot import layout

COLUMNS = ["observation.state", "action", "frame_index", "episode_index", "index"]


def _data_files(root: Path) -> list[Path]:
    return sorted((root / "data").rglob("*.parquet"))


def _copy_tree(src: Path, dst: Path) -> Path:
    for path in sorted(src.rglob("*")):
        if path.is_file():
            target = dst / path.relative_to(src)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(path.read_bytes())
    return dst


def _shuffle_within_episodes(path: Path, rng: np.random.Generator) -> None:
    """Rows of every episode in a random order; the episodes stay where they were, a row
    group each (as lerobot writes them)."""
    table = pq.read_table(path)
    episodes = table.column("episode_index").to_numpy()
    with pq.ParquetWriter(path, table.schema) as writer:
        for ep in np.unique(episodes):
            rows = np.flatnonzero(episodes == ep)
            writer.write_table(table.take(rng.permutation(rows)))


def _reverse_episodes(path: Path, rng: np.random.Generator) -> None:
    """The episodes of the file in reverse order, a row group each, their rows in order
    (every row group still holds one episode, but not the one its row range says)."""
    table = pq.read_table(path)
    episodes = table.column("episode_index").to_numpy()
    with pq.ParquetWriter(path, table.schema) as writer:
        for ep in np.unique(episodes)[::-1]:
            writer.write_table(table.filter(episodes == ep))


def _shuffle_whole_file(path: Path, rng: np.random.Generator) -> None:
    """Every row of the file in a random order (one row group)."""
    table = pq.read_table(path)
    pq.write_table(table.take(rng.permutation(table.num_rows)), path)


def _permuted(tmp_path: Path, root: Path, how: str) -> Path:
    """A copy of ``root`` whose data files hold the same rows in another order."""
    copy = _copy_tree(root, tmp_path / f"{root.name}-{how}")
    rng = np.random.default_rng(7)
    shuffle = {
        "whole-file": _shuffle_whole_file,
        "episodes-reversed": _reverse_episodes,
        "within-episodes": _shuffle_within_episodes,
    }[how]
    moved = []
    for path in _data_files(copy):
        before = pq.read_table(path)
        shuffle(path, rng)
        after = pq.read_table(path)
        assert after.num_rows == before.num_rows
        assert after.sort_by("index").equals(before.sort_by("index"))  # the same rows
        moved.append(not after.column("index").equals(before.column("index")))
    assert sum(moved) >= len(moved) - 1  # in another order (a file of one episode may not)
    return copy


def _digests(root: Path) -> dict[str, str]:
    """Every file of an export: path -> sha256; ``sieve_export.json`` without the source
    path (the only thing that differs between two sources)."""
    out = {}
    for path in sorted(root.rglob("*")):
        if not path.is_file():
            continue
        rel = path.relative_to(root).as_posix()
        content = path.read_bytes()
        if rel == layout.SIEVE_EXPORT_PATH:
            meta = json.loads(content)
            meta.pop("source")
            content = json.dumps(meta, sort_keys=True).encode()
        out[rel] = hashlib.sha256(content).hexdigest()
    return out


def _export(
    root: Path, out: Path, episodes: list[int], capsys: pytest.CaptureFixture[str]
) -> tuple[int, list[str]]:
    """`sieve export` of ``episodes``: the exit code and the error lines."""
    selection = out.parent / f"{out.name}-selection.txt"
    selection.write_text(" ".join(map(str, episodes)) + "\n")
    code = main(["export", str(root), "--selection", str(selection), "--out", str(out),
                 "--no-progress"])  # fmt: skip
    return code, error_lines(capsys.readouterr().err, "export")


def _all_blocks(root: Path, workers: int, columns: list[str]) -> dict[int, dict[str, np.ndarray]]:
    reader = open_dataset(root)
    reader.read_workers = workers
    out = {}
    for block in reader.iter_blocks(columns, max_frames=100):
        for k, ep in enumerate(block.episodes.tolist()):
            lo, hi = int(block.offsets[k]), int(block.offsets[k + 1])
            out[ep] = {c: block.columns[c][lo:hi] for c in columns}
    return out


def _assert_same_episodes(
    got: dict[int, dict[str, np.ndarray]], expected: dict[int, dict[str, np.ndarray]]
) -> None:
    assert sorted(got) == sorted(expected)
    for ep, columns in got.items():
        for name, values in columns.items():
            np.testing.assert_array_equal(values, expected[ep][name], err_msg=f"{ep} {name}")


CASES = [
    ("v3.0", "within-episodes"),
    ("v3.0", "whole-file"),
    ("v3.0", "episodes-reversed"),
    ("v2.1", "within-episodes"),
]


@pytest.fixture(scope="module")
def sources(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The originals, numeric only (for reads and selections) and with video (exports)."""
    base = tmp_path_factory.mktemp("row-order")
    out = {}
    for version in ("v3.0", "v2.1"):
        spread = {"episodes_per_file": 5} if version == "v3.0" else {}
        out[version] = make_dataset(
            base / f"{version}-numeric", version=version, n_episodes=12, with_video=False,
            seed=4, **spread,
        )  # fmt: skip
        out[f"{version}-video"] = make_dataset(
            base / f"{version}-video", version=version, n_episodes=6, seed=5,
            lengths=[12, 15, 9, 14, 11, 13], **spread,
        )  # fmt: skip
    return out


@pytest.mark.parametrize(("version", "how"), CASES)
def test_reads_give_every_episode_in_frame_order(
    tmp_path: Path, sources: dict[str, Path], version: str, how: str
) -> None:
    root = sources[version]
    shuffled = _permuted(tmp_path, root, how)
    expected = {ep: cols for ep, cols in open_dataset(root).iter_episodes(COLUMNS)}
    for ep, cols in open_dataset(shuffled).iter_episodes(COLUMNS):
        np.testing.assert_array_equal(cols["frame_index"], np.arange(len(cols["frame_index"])))
        for column in COLUMNS:
            np.testing.assert_array_equal(cols[column], expected[ep][column])
    for workers in (0, 1, 2):  # in the caller's thread, one reading ahead, one per file
        # with episode_index asked for, and without (then it may come from the footer)
        for columns in (COLUMNS, ["observation.state", "action"]):
            _assert_same_episodes(_all_blocks(shuffled, workers, columns), expected)


def test_a_file_not_grouped_by_episode_is_regrouped_with_one_warning_per_file(
    tmp_path: Path, sources: dict[str, Path], caplog: pytest.LogCaptureFixture
) -> None:
    shuffled = _permuted(tmp_path, sources["v3.0"], "whole-file")
    reader = open_dataset(shuffled)
    reader.read_workers = 0
    with caplog.at_level(logging.WARNING, logger="sieve.io.lerobot.reader"):
        blocks = list(reader.iter_blocks(["action"]))
    assert sum(len(b.episodes) for b in blocks) == 12
    warnings = [r.getMessage() for r in caplog.records if "not grouped by episode" in r.message]
    assert len(warnings) == len(_data_files(shuffled)) == 3
    assert all("rewrite it sorted by episode_index, frame_index" in w for w in warnings)


@pytest.mark.parametrize(("version", "how"), CASES)
def test_select_picks_the_same_episodes(
    tmp_path: Path, sources: dict[str, Path], version: str, how: str
) -> None:
    root = sources[version]
    shuffled = _permuted(tmp_path, root, how)
    original = sieve.select(root, 0.5, method="sieve", seed=1)
    permuted = sieve.select(shuffled, 0.5, method="sieve", seed=1)
    assert permuted.selected == original.selected
    assert permuted.run.segments.equals(original.run.segments)
    assert permuted.run.episodes.equals(original.run.episodes)


@pytest.mark.parametrize(("version", "how"), CASES)
def test_export_writes_the_same_bytes(
    tmp_path: Path,
    sources: dict[str, Path],
    capsys: pytest.CaptureFixture[str],
    version: str,
    how: str,
) -> None:
    root = sources[f"{version}-video"]
    shuffled = _permuted(tmp_path, root, how)
    keep = [0, 2, 3, 5]
    assert _export(root, tmp_path / "from-original", keep, capsys) == (0, [])
    assert _export(shuffled, tmp_path / "from-shuffled", keep, capsys) == (0, [])
    expected = _digests(tmp_path / "from-original")
    assert any(rel.startswith("data/") for rel in expected)
    assert _digests(tmp_path / "from-shuffled") == expected


def _edit_frames(path: Path, episode: int, edit: str) -> None:
    """Give one episode of a data file a repeated frame (``"duplicate"``: frame 1 twice, no
    frame 2) or a frame number past its end (``"past-end"``)."""
    table = pq.read_table(path)
    frames = table.column("frame_index").to_numpy().copy()
    rows = np.flatnonzero(table.column("episode_index").to_numpy() == episode)
    if edit == "duplicate":
        frames[rows[2]] = 1
    else:
        frames[rows[-1]] = len(rows) + 3
    column = table.column_names.index("frame_index")
    pq.write_table(table.set_column(column, "frame_index", pa.array(frames)), path)


@pytest.mark.parametrize(
    ("version", "edit", "problem"),
    [
        ("v3.0", "duplicate", r"frame\(s\) \[1\] appear more than once; frame\(s\) \[2\] are"),
        ("v2.1", "past-end", r"frame\(s\) \[\d+\] are missing; value\(s\) \[\d+\] are outside"),
    ],
)
def test_frames_that_cannot_be_ordered_are_refused(
    tmp_path: Path,
    sources: dict[str, Path],
    capsys: pytest.CaptureFixture[str],
    version: str,
    edit: str,
    problem: str,
) -> None:
    root = _copy_tree(sources[version], tmp_path / "ds")
    path = (
        _data_files(root)[0]
        if version == "v3.0"
        else root / layout.data_path_v2(3, layout.DEFAULT_CHUNK_SIZE)
    )
    _edit_frames(path, 3, edit)
    rel = path.relative_to(root).as_posix()
    with pytest.raises(EpisodeDataError, match=rf"^episode 3 \({rel}\): frame_index .*{problem}"):
        open_dataset(root).read_episode(3, ["action"])
    reader = open_dataset(root)
    with pytest.raises(EpisodeDataError, match=r"^episode 3 .*--exclude-episodes 3$"):
        list(reader.iter_blocks(["action"]))

    assert main(["select", str(root), "--budget", "0.5", "--out", str(tmp_path / "run"),
                 "--no-progress"]) == 1  # fmt: skip
    lines = error_lines(capsys.readouterr().err, "select")
    assert len(lines) == 1
    assert f"episode 3 ({rel}): frame_index should hold each of 0.." in lines[0]
    code, lines = _export(root, tmp_path / "subset", [1, 3], capsys)
    assert code == 1
    assert len(lines) == 1
    assert f"episode 3 ({rel}): frame_index should hold each of 0.." in lines[0]
    assert not (tmp_path / "subset").exists()
    # the other episodes read as before
    assert _export(root, tmp_path / "others", [1, 4], capsys) == (0, [])

"""The LeRobot reader on real v2.0 / v2.1 / v3.0 datasets written to tmp_path."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from factories import DEFAULT_CAMERA, closed_mask, expected_frame, make_dataset
from sieve.errors import DatasetFormatError, EpisodeDataError, VideoError
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot import layout
from sieve.io.lerobot.video import VideoFileEncoder

VERSIONS = ["v2.0", "v2.1", "v3.0"]
LENGTHS = [30, 36, 42, 20]


@pytest.fixture(scope="module")
def datasets(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("reader")
    out = {}
    for v in VERSIONS:
        # v3.0 with 2 episodes per file: episodes 2-3 live in the second parquet/mp4
        out[v] = make_dataset(
            base / v, version=v, n_episodes=4, lengths=LENGTHS, seed=3, episodes_per_file=2
        )
    return out


def _nearest_frame(img: np.ndarray, ep: int, length: int) -> int:
    errs = [np.abs(img.astype(int) - expected_frame(ep, t)).mean() for t in range(length)]
    return int(np.argmin(errs))


@pytest.mark.parametrize("version", VERSIONS)
def test_metadata(datasets: dict[str, Path], version: str) -> None:
    r = open_dataset(datasets[version])
    assert r.version == version
    assert r.fps == 10.0
    assert r.robot_type == "test_arm"
    assert r.num_episodes == 4
    assert r.num_frames == sum(LENGTHS)
    assert r.episode_indices.tolist() == [0, 1, 2, 3]
    assert [r.episode_length(e) for e in range(4)] == LENGTHS
    assert r.tasks == ["pick up the cube", "open the drawer"]
    assert [r.episode_task(e) for e in range(4)] == ["pick up the cube", "open the drawer"] * 2
    assert r.cameras == [DEFAULT_CAMERA]
    assert r.numeric_columns == ["observation.state", "action"]
    assert r.features["observation.state"].shape == (8,)
    assert r.features[DEFAULT_CAMERA].shape == (32, 32, 3)
    s = r.summary()
    json.dumps(s)  # JSON-able
    assert s["episodes"] == 4
    assert s["frames"] == sum(LENGTHS)
    assert s["version"] == version
    assert s["features"]["action"] == {
        "dtype": "float32",
        "shape": [4],
        "names": r.features["action"].names,
    }


def test_same_data_in_every_version(datasets: dict[str, Path]) -> None:
    readers = {v: open_dataset(p) for v, p in datasets.items()}
    for ep in range(4):
        ref = readers["v3.0"].read_episode(ep)
        for v in ("v2.0", "v2.1"):
            got = readers[v].read_episode(ep)
            assert got.keys() == ref.keys()
            for k in ref:
                np.testing.assert_array_equal(got[k], ref[k])
        assert ref["observation.state"].shape == (LENGTHS[ep], 8)
        assert ref["action"].dtype == np.float32
        closed = closed_mask(None, ep, LENGTHS[ep])
        np.testing.assert_array_equal(ref["action"][:, -1], np.where(closed, 1.0, -1.0))
        np.testing.assert_array_equal(ref["observation.state"][:, -1], np.where(closed, 0.0, 1.0))
    # fingerprints are stable and tell datasets apart
    assert readers["v3.0"].fingerprint() == open_dataset(datasets["v3.0"]).fingerprint()
    assert readers["v3.0"].fingerprint() != readers["v2.1"].fingerprint()


@pytest.mark.parametrize("version", VERSIONS)
def test_index_columns_and_iteration(datasets: dict[str, Path], version: str) -> None:
    r = open_dataset(datasets[version])
    start = 0
    seen = []
    for ep, cols in r.iter_episodes(columns=["frame_index", "index", "episode_index", "timestamp"]):
        n = LENGTHS[ep]
        np.testing.assert_array_equal(cols["frame_index"], np.arange(n))
        np.testing.assert_array_equal(cols["index"], np.arange(start, start + n))
        np.testing.assert_array_equal(cols["episode_index"], np.full(n, ep))
        np.testing.assert_allclose(cols["timestamp"], np.arange(n) / 10.0, atol=1e-6)
        start += n
        seen.append(ep)
    assert seen == [0, 1, 2, 3]
    assert [ep for ep, _ in r.iter_episodes(episodes=[3, 1])] == [3, 1]


@pytest.mark.parametrize("version", VERSIONS)
def test_read_frames_at_episode_relative_indices(datasets: dict[str, Path], version: str) -> None:
    r = open_dataset(datasets[version])
    for ep in (0, 2, 3):  # ep 2 starts its file, ep 3 sits after it inside the shared v3 mp4
        n = LENGTHS[ep]
        idx = [n - 1, 0, 7, 7, n // 2]
        frames = r.read_frames(ep, DEFAULT_CAMERA, idx)
        assert frames.shape == (5, 32, 32, 3)
        assert frames.dtype == np.uint8
        assert [_nearest_frame(f, ep, n) for f in frames] == idx
        assert np.abs(frames[1].astype(int) - expected_frame(ep, 0)).max() <= 8
        assert r.video_frame_count(ep, DEFAULT_CAMERA) == n
    all_frames = r.read_frames(1, DEFAULT_CAMERA, np.arange(LENGTHS[1]))
    assert [_nearest_frame(f, 1, LENGTHS[1]) for f in all_frames] == list(range(LENGTHS[1]))
    r.close()


def test_v3_reads_only_the_episode_row_groups(datasets: dict[str, Path]) -> None:
    root = datasets["v3.0"]
    pf = pq.ParquetFile(root / "data/chunk-000/file-001.parquet")
    assert pf.metadata.num_row_groups == 2  # one row group per episode
    r = open_dataset(root)
    info = r.episode(3)
    assert info.data_path == "data/chunk-000/file-001.parquet"
    assert (info.row_start, info.row_stop) == (LENGTHS[2], LENGTHS[2] + LENGTHS[3])
    assert info.videos[DEFAULT_CAMERA].from_timestamp == pytest.approx(LENGTHS[2] / 10.0)


# --- bad input -----------------------------------------------------------------------------


def test_missing_info_json(tmp_path: Path) -> None:
    with pytest.raises(
        DatasetFormatError, match=r"meta/info.json is missing: .* not a LeRobot dataset root"
    ):
        open_dataset(tmp_path)


def test_unknown_version(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "ds", version="v2.1", n_episodes=1, with_video=False)
    info = json.loads((root / layout.INFO_PATH).read_text())
    info["codebase_version"] = "v1.6"
    (root / layout.INFO_PATH).write_text(json.dumps(info))
    with pytest.raises(
        DatasetFormatError,
        match=r"codebase_version 'v1.6' is not supported; SIEVE reads v2.0, v2.1, v3.0",
    ):
        open_dataset(root)


def test_corrupt_info_json(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "ds", version="v3.0", n_episodes=1, with_video=False)
    (root / layout.INFO_PATH).write_text("{not json")
    with pytest.raises(DatasetFormatError, match=r"info.json is not valid JSON"):
        open_dataset(root)


def test_unknown_episode_and_camera_and_index(datasets: dict[str, Path]) -> None:
    r = open_dataset(datasets["v3.0"])
    with pytest.raises(
        EpisodeDataError, match=r"episode 99 does not exist .* 4 episodes, indices 0..3"
    ):
        r.read_episode(99)
    with pytest.raises(
        EpisodeDataError,
        match=r"camera 'wrist' does not exist .* cameras are \['observation.images.main'\]",
    ):
        r.read_frames(0, "wrist", [0])
    with pytest.raises(
        EpisodeDataError, match=r"episode 0: frame indices \[30\] are outside 0..29"
    ):
        r.read_frames(0, DEFAULT_CAMERA, [0, 30])


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_missing_column_lists_the_existing_ones(datasets: dict[str, Path], version: str) -> None:
    r = open_dataset(datasets[version])
    with pytest.raises(
        EpisodeDataError,
        match=r"episode 1: column\(s\) \['gripper'\] do not exist .* numeric columns are"
        r" \['observation.state', 'action', 'timestamp'",
    ):
        r.read_episode(1, ["action", "gripper"])


def test_empty_episode(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "ds", version="v2.1", n_episodes=3, with_video=False)
    rows = [json.loads(line) for line in (root / layout.EPISODES_JSONL).read_text().splitlines()]
    rows[1]["length"] = 0
    (root / layout.EPISODES_JSONL).write_text("".join(json.dumps(r) + "\n" for r in rows))
    r = open_dataset(root)
    r.read_episode(0)
    with pytest.raises(EpisodeDataError, match=r"episode 1 is empty \(length 0"):
        r.read_episode(1)


def test_v3_parquet_rows_disagree_with_metadata(tmp_path: Path) -> None:
    root = make_dataset(
        tmp_path / "ds", version="v3.0", n_episodes=2, lengths=[10, 12], with_video=False
    )
    path = root / layout.episodes_path_v3(0, 0)
    t = pq.read_table(path)
    lengths = t.column("length").to_pylist()
    lengths[1] = 15
    t = t.set_column(t.column_names.index("length"), "length", pa.array(lengths, pa.int64()))
    pq.write_table(t, path)
    with pytest.raises(
        EpisodeDataError, match=r"episode 1 .*parquet holds 12 rows, the episode metadata says 15"
    ):
        open_dataset(root).read_episode(1)


def test_video_frame_count_disagrees_v2(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "ds", version="v2.1", n_episodes=3, lengths=[20, 20, 20])
    vpath = root / layout.video_path_v2(2, DEFAULT_CAMERA, 1000)
    enc = VideoFileEncoder(vpath, fps=10, width=32, height=32)
    enc.add_frames(np.stack([expected_frame(2, t) for t in range(12)]))
    enc.close()
    r = open_dataset(root)
    r.read_frames(1, DEFAULT_CAMERA, [3])
    with pytest.raises(
        VideoError,
        match=r"episode 2, camera 'observation.images.main': the video .*episode_000002.mp4"
        r" has 12 frames but the episode has 20 rows",
    ):
        r.read_frames(2, DEFAULT_CAMERA, [3])


def test_video_frame_count_disagrees_v3(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "ds", version="v3.0", n_episodes=2, lengths=[20, 20])
    vpath = root / layout.video_path_v3(DEFAULT_CAMERA, 0, 0)
    enc = VideoFileEncoder(vpath, fps=10, width=32, height=32)  # second episode cut short
    enc.add_frames(np.stack([expected_frame(0, t) for t in range(20)]))
    enc.add_frames(np.stack([expected_frame(1, t) for t in range(14)]))
    enc.close()
    r = open_dataset(root)
    np.testing.assert_array_equal(r.read_frames(0, DEFAULT_CAMERA, [0]).shape, (1, 32, 32, 3))
    with pytest.raises(
        VideoError,
        match=r"episode 1, camera .*file-000.mp4 ends at 3.4000s, before the episode's frame 19"
        r" at 3.9000s \(14 of its 20 frames are there\)",
    ):
        r.read_frames(1, DEFAULT_CAMERA, [0])


@pytest.mark.parametrize("version", ["v2.0", "v3.0"])
def test_corrupt_and_missing_mp4(tmp_path: Path, version: str) -> None:
    root = make_dataset(tmp_path / "ds", version=version, n_episodes=1, lengths=[10])
    r = open_dataset(root)
    vpath = r.video_path(0, DEFAULT_CAMERA)
    vpath.write_bytes(b"\x00\x00\x00\x18ftypisom" + b"garbage" * 50)
    with pytest.raises(VideoError, match=r"video file .*\.mp4 cannot be opened .*corrupt"):
        r.read_frames(0, DEFAULT_CAMERA, [0])
    vpath.unlink()
    with pytest.raises(VideoError, match=r"video file .*\.mp4 is missing"):
        open_dataset(root).read_frames(0, DEFAULT_CAMERA, [0])


LEROBOT_FIXTURE = Path(__file__).parent.parent / "data" / "lerobot061_v30"


def test_reads_a_dataset_written_by_lerobot_itself() -> None:
    """tests/data/lerobot061_v30 was written by lerobot 0.6.1 (see make_lerobot061_v30.py)."""
    r = open_dataset(LEROBOT_FIXTURE)
    assert (r.version, r.fps, r.num_episodes, r.num_frames) == ("v3.0", 10.0, 4, 90)
    assert r.tasks == ["reach", "push"]
    assert [r.episode_task(e) for e in range(4)] == ["reach", "push", "reach", "push"]
    assert r.info["features"][DEFAULT_CAMERA]["info"]["video.codec"] == "av1"
    rng = np.random.default_rng(0)
    for ep in range(4):
        n = 15 + 5 * ep
        want = [(rng.normal(size=6), rng.normal(size=4)) for _ in range(n)]
        cols = r.read_episode(ep)
        np.testing.assert_array_equal(
            cols["observation.state"], np.stack([s for s, _ in want]).astype(np.float32)
        )
        np.testing.assert_array_equal(
            cols["action"], np.stack([a for _, a in want]).astype(np.float32)
        )
        frames = r.read_frames(ep, DEFAULT_CAMERA, np.arange(n))
        grey = np.array([(40 + 6 * t + 23 * ep) % 200 for t in range(n)])
        assert np.abs(frames.mean(axis=(1, 2, 3)) - grey).max() < 2.0


def test_large_row_groups_read_the_same_in_any_order(tmp_path: Path) -> None:
    """A file rewritten with one row group for all episodes (pandas, conversion scripts)
    reads exactly as the row-group-per-episode file, in order and at random (the decoded
    group is reused between consecutive reads, never for another file or column set)."""
    a = make_dataset(tmp_path / "a", version="v3.0", n_episodes=7, with_video=False)
    b = tmp_path / "b"
    shutil.copytree(a, b)
    for path in (b / "data").rglob("*.parquet"):
        table = pq.read_table(path)
        pq.write_table(table, path, row_group_size=table.num_rows)
    ra, rb = open_dataset(a), open_dataset(b)
    order = [3, 3, 0, 6, 1, 5, 2, 4, 6]
    for ep in order:
        for cols in (None, ["action"]):
            got, want = rb.read_episode(ep, cols), ra.read_episode(ep, cols)
            assert sorted(got) == sorted(want)
            for name in want:
                np.testing.assert_array_equal(got[name], want[name])


def test_blocks_of_one_large_row_group_decode_it_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Blocks smaller than a file's one row group (the row group of a rewritten file holds
    every episode) reuse the decoded group: one decode per pass, the same arrays as reading
    each episode, and the group is let go when the pass ends."""
    from sieve.io.protocol import iter_blocks

    root = make_dataset(tmp_path / "ds", version="v3.0", n_episodes=12, with_video=False)
    for path in (root / "data").rglob("*.parquet"):
        table = pq.read_table(path)
        pq.write_table(table, path, row_group_size=table.num_rows)
    reader = open_dataset(root)
    decodes = []
    original = pq.ParquetFile.read_row_groups

    def counting(self, groups, *args, **kwargs):  # type: ignore[no-untyped-def]
        decodes.append(tuple(groups))
        return original(self, groups, *args, **kwargs)

    monkeypatch.setattr(pq.ParquetFile, "read_row_groups", counting)
    blocks = list(iter_blocks(reader, ["action", "observation.state"], max_frames=60))
    assert len(blocks) >= 4
    assert decodes == [(0,)]
    assert reader._groups_cache is None
    position = 0
    for block in blocks:
        for j, ep in enumerate(block.episodes.tolist()):
            assert ep == position
            want = open_dataset(root).read_episode(ep, ["action", "observation.state"])
            for name in want:
                np.testing.assert_array_equal(block.episode(j)[name], want[name])
            position += 1
    assert position == 12


@pytest.mark.parametrize("workers", [0, 2])
def test_v2_blocks_span_many_files_with_the_arrays_of_each_episode(
    tmp_path: Path, workers: int
) -> None:
    """LeRobot v2.x keeps a file per episode: a block gathers many files and decodes them in
    one pyarrow scan; the arrays are those of reading each episode."""
    from sieve.io.protocol import iter_blocks

    root = make_dataset(tmp_path / "ds", version="v2.1", n_episodes=23, with_video=False)
    reader = open_dataset(root)
    reader.read_workers = workers
    columns = ["action", "observation.state"]
    blocks = list(iter_blocks(reader, columns, max_frames=150))
    assert 3 <= len(blocks) <= 8
    assert max(b.episodes.size for b in blocks) >= 4  # several files per block
    single = open_dataset(root)
    assert [e for b in blocks for e in b.episodes.tolist()] == list(range(23))
    for block in blocks:
        for j, ep in enumerate(block.episodes.tolist()):
            want = single.read_episode(ep, columns)
            for name in columns:
                np.testing.assert_array_equal(block.episode(j)[name], want[name])


def test_a_corrupt_v2_file_is_named_by_its_episode_in_a_block(tmp_path: Path) -> None:
    from sieve.io.protocol import iter_blocks

    root = make_dataset(tmp_path / "ds", version="v2.1", n_episodes=9, with_video=False)
    reader = open_dataset(root)
    bad = root / reader.episode(5).data_path
    bad.write_bytes(b"PAR1 not a parquet file PAR1")
    seen: list[int] = []

    def drain() -> None:
        for block in iter_blocks(reader, ["action"]):
            seen.extend(block.episodes.tolist())

    with pytest.raises(DatasetFormatError, match=r"episode_000005\.parquet"):
        drain()
    assert seen == []  # the block holding episode 5 (all nine) is not handed out


class _Footer:
    """A data file's parsed footer that records which of its members were asked for."""

    def __init__(self, meta: pq.FileMetaData, asked: list[str]) -> None:
        self._meta = meta
        self._asked = asked

    def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
        self._asked.append(name)
        return getattr(self._meta, name)


def test_block_reads_of_a_group_per_episode_never_build_the_footers_schema(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """pyarrow keeps a file's parsed footer in memory for the life of the process once
    ``FileMetaData.schema`` has been built (about 150 MB for a file of 25,000 row groups:
    at a million episodes the segmentation held 40 of them); the reader finds the
    episode_index column's statistics without it."""
    root = make_dataset(tmp_path / "ds", n_episodes=6, with_video=False, episodes_per_file=3)
    asked: list[str] = []
    plain = pq.ParquetFile

    class Recording(plain):  # type: ignore[misc, valid-type]
        @property
        def metadata(self) -> _Footer:
            return _Footer(super().metadata, asked)

    monkeypatch.setattr(pq, "ParquetFile", Recording)
    reader = open_dataset(root)
    reader.read_workers = 0
    blocks = list(reader.iter_blocks(["action"], max_frames=10**6))
    owners = reader._owners
    assert len(blocks) == 2  # one block per file
    assert sorted(owners) == ["data/chunk-000/file-000.parquet", "data/chunk-000/file-001.parquet"]
    for rel, groups in owners.items():  # each row group's episode, from the statistics
        assert groups is not None
        assert groups.tolist() == [e for e in range(6) if reader.episode(e).data_path == rel]
    assert "row_group" in asked
    assert "schema" not in asked
    for block in blocks:
        for i, ep in enumerate(block.episodes.tolist()):
            np.testing.assert_array_equal(
                block.episode(i)["action"], reader.read_episode(ep, ["action"])["action"]
            )


def test_v21_blocks_decode_each_file_without_a_dataset_scan(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A block of a file per episode is read file by file in the reading thread (about half
    the CPU of a pyarrow dataset scan); files whose types differ from the first file's are
    still read by the scan, which casts them to the first file's types, as before."""
    import sieve.io.lerobot.reader as reader_module

    root = make_dataset(tmp_path / "v21", version="v2.1", n_episodes=5, with_video=False)
    scans: list[int] = []
    scan = reader_module.pa_dataset.dataset

    def counting(paths, **kwargs):  # type: ignore[no-untyped-def]
        scans.append(len(paths))
        return scan(paths, **kwargs)

    monkeypatch.setattr(reader_module.pa_dataset, "dataset", counting)
    columns = ["observation.state", "action"]

    def blocks() -> list:  # type: ignore[type-arg]
        reader = open_dataset(root)
        reader.read_workers = 0
        return list(reader.iter_blocks(columns, max_frames=10**6))

    (block,) = blocks()
    assert scans == []
    single = open_dataset(root)
    for i, ep in enumerate(block.episodes.tolist()):
        for c in columns:
            np.testing.assert_array_equal(block.episode(i)[c], single.read_episode(ep, [c])[c])
    # one file's action written as float64: the scan reads the block, with float32 actions
    path = root / single.episode(3).data_path
    table = pq.read_table(path)
    at = table.schema.get_field_index("action")
    wide = pa.list_(pa.float64(), table.schema.field("action").type.list_size)
    pq.write_table(table.set_column(at, "action", table.column("action").cast(wide)), path)
    (mixed,) = blocks()
    assert scans == [5]
    assert mixed.columns["action"].dtype == np.float32
    np.testing.assert_array_equal(mixed.columns["action"], block.columns["action"])

"""Names from a dataset that become paths stay inside the dataset (or inside ``--out``).

A camera key, a ``data_path``/``video_path`` template, a chunk or file index, an RLDS shard
template or a repo id's revision comes from the dataset, which may be hostile: each test
writes a real dataset, plants such a name in its metadata, and checks that every command
refuses it with one error line naming the key, and that nothing outside ``--out`` (or the
input) was written.
"""

from __future__ import annotations

import json
import os
import random
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from _safety import error_lines, tree_digest
from factories import DEFAULT_CAMERA, make_dataset
from sieve.cli import main
from sieve.errors import ConfigError, DatasetFormatError
from sieve.io.hub import parse_repo_id
from sieve.io.lerobot.metadata import load_metadata
from sieve.io.lerobot.writer import LeRobotV3Writer
from sieve.io.names import bad_component, check_template, trial_fields
from sieve.io.rlds.reader import open_rlds
from sieve.io.rlds.writer import write_rlds

HOSTILE_KEYS = [
    "../../x",
    "../x",
    "..",
    ".",
    "/abs/x",
    "a/../../b",
    "cams\\..\\..\\x",
    "cam\x00era",
    "cam\x1b]0;pwned\x07",
    "k" * 300,
    "",
]


def _rename_camera_v3(root: Path, old: str, new: str) -> None:
    """Rename a camera in info.json and in the v3.0 episodes table (as a hostile download)."""
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["features"] = {(new if k == old else k): v for k, v in info["features"].items()}
    info_path.write_text(json.dumps(info))
    for path in (root / "meta" / "episodes").rglob("*.parquet"):
        table = pq.read_table(path)
        names = [
            c.replace(f"videos/{old}/", f"videos/{new}/", 1) if c.startswith("videos/") else c
            for c in table.column_names
        ]
        pq.write_table(table.rename_columns(names), path)


def _edit_info(root: Path, **fields: object) -> None:
    path = root / "meta" / "info.json"
    info = json.loads(path.read_text())
    info.update(fields)
    path.write_text(json.dumps(info))


def _outside(digest: dict[str, str], *outs: str) -> dict[str, str]:
    """``digest`` without the entries of the ``--out`` folders."""
    return {
        k: v for k, v in digest.items() if not any(k == o or k.startswith(o + "/") for o in outs)
    }


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    capsys.readouterr()
    code = main(argv)
    return code, capsys.readouterr().err


@pytest.fixture(scope="module")
def video_ds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_dataset(
        tmp_path_factory.mktemp("hostile") / "ds", version="v3.0", n_episodes=4,
        lengths=[20, 22, 24, 26], image_size=(16, 16),
    )  # fmt: skip


@pytest.mark.parametrize("key", HOSTILE_KEYS, ids=lambda k: repr(k)[:24])
def test_a_camera_key_that_is_not_a_plain_name_is_refused_by_every_command(
    key: str, video_ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    world = tmp_path / "w"
    ds = world / "a" / "b" / "ds"
    shutil.copytree(video_ds, ds)
    _rename_camera_v3(ds, DEFAULT_CAMERA, key)
    # where "../../x" would land, from the dataset and from the export's --out
    (world / "a" / "x").mkdir(parents=True)
    (world / "a" / "x" / "thesis.txt").write_text("mine\n")
    (world / "x").mkdir()
    before = tree_digest(world)
    sel = world / "sel.txt"
    commands = [
        ["inspect", str(ds)],
        ["select", str(ds), "--budget", "0.5", "--out", str(world / "a" / "b" / "run")],
        ["export", str(ds), "--selection", str(sel), "--out", str(world / "a" / "b" / "sub")],
    ]
    for argv in commands:
        sel.write_text("0 1\n")
        code, err = _run([*argv, "--no-progress"] if argv[0] != "inspect" else argv, capsys)
        sel.unlink()
        assert code == 1, err
        (line,) = error_lines(err, argv[0])
        assert "camera key" in line, line
        assert "info.json" in line, line
        assert "\x1b" not in line
        assert "\x00" not in line
        # nothing written outside --out (at most its own marker), the input unchanged
        assert _outside(tree_digest(world), "a/b/run", "a/b/sub") == before


@pytest.mark.parametrize(
    ("version", "field", "template"),
    [
        ("v3.0", "data_path", "../elsewhere/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"),
        ("v3.0", "data_path", "/tmp/sieve-hostile/{chunk_index}-{file_index}.parquet"),
        ("v3.0", "data_path", "data/{chunk_index.__class__}/{file_index}.parquet"),
        ("v3.0", "data_path", "data/{chunk_index!r}/{file_index}.parquet"),
        ("v3.0", "data_path", "data/{chunk_index:>999999999d}.parquet"),
        ("v3.0", "data_path", "data/{episode_index}.parquet"),
        ("v3.0", "video_path", "videos/../../{video_key}/{chunk_index}/{file_index}.mp4"),
        ("v3.0", "video_path", "videos/{video_key:>40}/{chunk_index}/{file_index}.mp4"),
        ("v2.1", "data_path", "../../data/chunk-{episode_chunk:03d}/episode_{episode_index}.pq"),
        ("v2.1", "data_path", "C:/data/episode_{episode_index:06d}.parquet"),
        ("v2.1", "data_path", "data/{episode_index[0]}.parquet"),
        ("v2.1", "data_path", "data/\x00{episode_index}.parquet"),
        ("v2.1", "data_path", "data/episode_{episode_index:06d"),
        ("v2.1", "data_path", 7),
    ],
)
def test_a_path_template_that_leaves_the_dataset_or_runs_code_is_refused(
    version: str,
    field: str,
    template: object,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    ds = make_dataset(tmp_path / "in" / "ds", version=version, n_episodes=3, with_video=False)
    if field == "video_path":
        shutil.rmtree(ds)
        ds = make_dataset(tmp_path / "in" / "ds", version=version, n_episodes=3,
                          image_size=(16, 16))  # fmt: skip
    _edit_info(ds, **{field: template})
    with pytest.raises(DatasetFormatError, match=field) as info:
        load_metadata(ds)
    assert "info.json" in str(info.value)
    before = tree_digest(tmp_path)
    code, err = _run(
        ["select", str(ds), "--budget", "0.5", "--out", str(tmp_path / "run"), "--no-progress"],
        capsys,
    )
    assert code == 1, err
    assert field in error_lines(err, "select")[0], err
    assert _outside(tree_digest(tmp_path), "run") == before


@pytest.mark.parametrize(
    ("version", "template"),
    [
        ("v2.1", "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"),
        ("v2.1", "data/chunk-{episode_chunk}/episode_{episode_index}.parquet"),
        ("v3.0", "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"),
    ],
)
def test_real_lerobot_templates_are_still_read(version: str, template: str, tmp_path: Path) -> None:
    ds = make_dataset(tmp_path / "ds", version=version, n_episodes=3, with_video=False)
    before = load_metadata(ds)
    info = json.loads((ds / "meta" / "info.json").read_text())
    if info.get("data_path") != template:  # a spelling of the same files without widths
        for ep in before.episodes.values():
            kw = {"episode_chunk": ep.index // 1000, "episode_index": ep.index}
            if version == "v3.0":
                continue
            new = ds / template.format(**kw)
            new.parent.mkdir(parents=True, exist_ok=True)
            shutil.move(ds / ep.data_path, new)
        _edit_info(ds, data_path=template)
    meta = load_metadata(ds)
    assert sorted(meta.episodes) == sorted(before.episodes)
    for ep in meta.episodes.values():
        assert (ds / ep.data_path).is_file()


@pytest.mark.parametrize("value", [-1, 10**12])
def test_a_chunk_index_out_of_range_is_refused(
    value: int, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ds = make_dataset(tmp_path / "ds", version="v3.0", n_episodes=3, with_video=False)
    (path,) = (ds / "meta" / "episodes").rglob("*.parquet")
    table = pq.read_table(path)
    col = table.column_names.index("data/chunk_index")
    values = np.array(table.column(col).to_pylist(), dtype=np.int64)
    values[1] = value
    pq.write_table(table.set_column(col, "data/chunk_index", pa.array(values)), path)
    with pytest.raises(DatasetFormatError, match=r"episode 1 has data/chunk_index"):
        load_metadata(ds)
    code, err = _run(["inspect", str(ds)], capsys)
    assert code == 1
    assert "data/chunk_index" in err


@pytest.mark.parametrize("value", [0, -3, 2.5, "1000", True])
def test_a_bad_chunks_size_is_refused_not_guessed(
    value: object, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ds = make_dataset(tmp_path / "ds", version="v2.1", n_episodes=3, with_video=False)
    _edit_info(ds, chunks_size=value)
    code, err = _run(["inspect", str(ds)], capsys)
    assert code == 1, err  # these used to be read as 1000, as a chunk of 2, of -3, of 1
    assert "chunks_size" in error_lines(err, "inspect")[0]


@pytest.mark.parametrize("key", ["..", "../x", "a/b", "c\x00"])
def test_the_writer_refuses_a_camera_key_that_is_not_a_plain_name(key: str, tmp_path: Path) -> None:
    out = tmp_path / "o" / "p" / "subset"
    feats = {key: {"dtype": "video", "shape": [16, 16, 3]},
             "action": {"dtype": "float32", "shape": [2]}}  # fmt: skip
    with pytest.raises(DatasetFormatError, match="camera key"):
        LeRobotV3Writer(out, fps=10, features=feats)
    assert not any(tmp_path.rglob("*"))


def test_an_rlds_shard_template_that_leaves_the_builder_is_refused(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    episode = {"steps": {"action": rng.normal(size=(6, 2)).astype(np.float32)}}
    builder = write_rlds(tmp_path / "tfds", "toy", {"train": [episode]},
                         step_features={"action": ("float32", (2,))})  # fmt: skip
    assert open_rlds(builder).num_episodes == 1
    info_path = builder / "dataset_info.json"
    info = json.loads(info_path.read_text())
    info["splits"][0]["filepathTemplate"] = "../../{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}"
    info_path.write_text(json.dumps(info))
    with pytest.raises(DatasetFormatError, match="shard file name"):
        open_rlds(builder)


@pytest.mark.parametrize("text", ["o/n@../../x", "o/n@refs/../../x", "o/n@/etc", "o/n@a//b"])
def test_a_revision_that_climbs_out_of_the_cache_is_refused(
    text: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(ConfigError, match="revision"):
        parse_repo_id(text)
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.chdir(tmp_path)
    code, err = _run(["inspect", text], capsys)
    assert code == 1
    assert "revision" in err


# --- the rule itself, on generated names --------------------------------------------------

_PIECES = ["..", ".", "/", "\\", "\x00", "\x1b", "\u202e", "\x85", "a", "é", "日", "-", " ",
           "{", "}", ":", "~", "C:", "\n", "%2e"]  # fmt: skip


@settings(max_examples=500, deadline=None)
@given(st.lists(st.sampled_from(_PIECES), min_size=0, max_size=12), st.integers(0, 300))
def test_an_accepted_component_is_one_plain_file_name(pieces: list[str], pad: int) -> None:
    name = "".join(pieces) + "x" * pad
    if bad_component(name) is not None:
        return
    assert os.path.dirname(os.path.normpath(os.path.join("root", name))) == "root"
    assert name not in (".", "..")
    assert "/" not in name
    assert "\\" not in name
    assert not any(ord(c) < 32 or 127 <= ord(c) < 160 for c in name)
    assert len(name.encode()) <= 255


_TEMPLATE_PIECES = ["data/", "videos/", "{video_key}/", "../", "/", "{chunk_index:03d}",
                    "{file_index}", "{episode_index}", "{chunk_index.real}", "{0}", "{}",
                    "chunk-", "file-", ".parquet", "{{", "}}", "\x00", "\\", "~/"]  # fmt: skip


@settings(max_examples=500, deadline=None)
@given(st.lists(st.sampled_from(_TEMPLATE_PIECES), min_size=1, max_size=8),
       st.integers(0, 10**9 - 1), st.integers(0, 10**9 - 1))  # fmt: skip
def test_an_accepted_template_stays_inside_the_dataset_for_any_indices(
    pieces: list[str], chunk: int, file: int
) -> None:
    template = "".join(pieces)
    fields = trial_fields("video_key", integers=("chunk_index", "file_index"))
    try:
        check_template(template, fields, "data_path", "info.json")
    except DatasetFormatError:
        return
    key = random.Random(chunk).choice(["observation.images.top", "cam-1", "日本"])
    path = template.format(video_key=key, chunk_index=chunk, file_index=file)
    norm = os.path.normpath(os.path.join("root", path))
    assert norm.startswith("root" + os.sep), template
    assert not os.path.isabs(path), template
    assert "\x00" not in path
    assert "\\" not in path

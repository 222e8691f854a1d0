"""No writing command may damage its input: --out at the source, its parent, a child of
it, inside its meta/, or an existing file is refused before any work, and the source stays
byte-identical. ``--overwrite`` only replaces what SIEVE itself wrote."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path

import pytest

from _safety import error_lines, leftovers, tree_digest
from factories import make_dataset
from sieve.cli import main
from sieve.io.atomic import TEMP_SENTINEL
from sieve.io.dispatch import open_dataset
from sieve.io.output_guard import MARKER, marker_content


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A v3.0 dataset inside a parent folder with an unrelated file, plus inputs made once."""
    base = tmp_path_factory.mktemp("guards")
    parent = base / "data"
    src = make_dataset(parent / "ds", version="v3.0", n_episodes=6, lengths=[20] * 6, seed=3)
    (parent / "notes.txt").write_text("the user's own file\n")
    sel = base / "keep.txt"
    sel.write_text("0 2 4\n")
    run = base / "run"
    assert (
        main(
            ["select", str(src), "--budget", "0.5", "--k", "2", "--out", str(run), "--no-progress"]
        )
        == 0
    )
    return {"base": base, "parent": parent, "src": src, "sel": sel, "run": run}


def _commands(w: dict[str, Path], out: Path) -> dict[str, list[str]]:
    src = str(w["src"])
    return {
        "segment": ["segment", src, "--out", str(out), "--no-progress"],
        "embed": ["embed", src, "--out", str(out), "--no-progress"],
        "select": [
            "select",
            src,
            "--budget",
            "0.5",
            "--k",
            "2",
            "--out",
            str(out),
            "--no-progress",
        ],
        "export": ["export", src, "--selection", str(w["sel"]), "--out", str(out), "--no-progress"],
        "export --overwrite": [
            "export",
            src,
            "--selection",
            str(w["sel"]),
            "--out",
            str(out),
            "--overwrite",
            "--no-progress",
        ],
    }


PLACES = {
    "the source": lambda w: w["src"],
    "its parent": lambda w: w["parent"],
    "a new child": lambda w: w["src"] / "subset",
    "its meta/": lambda w: w["src"] / "meta",
    "an existing file": lambda w: w["parent"] / "notes.txt",
}


@pytest.mark.parametrize("place", list(PLACES))
@pytest.mark.parametrize("command", ["segment", "embed", "select", "export", "export --overwrite"])
def test_writing_command_refuses_output_at_the_source(
    world: dict[str, Path], command: str, place: str, capsys: pytest.CaptureFixture[str]
) -> None:
    before = tree_digest(world["parent"])
    out = PLACES[place](world)
    argv = _commands(world, out)[command]
    capsys.readouterr()
    assert main(argv) == 1
    err = capsys.readouterr().err
    lines = error_lines(err, argv[0])
    assert len(lines) == 1, err
    assert "Traceback" not in err
    expected = {
        "the source": "is the input dataset itself",
        "its parent": "contains the input dataset",
        "a new child": "is inside the input dataset",
        "its meta/": "is inside the input dataset",
        "an existing file": "is an existing file",
    }[place]
    assert expected in lines[0]
    assert tree_digest(world["parent"]) == before  # nothing written, nothing removed
    assert not (world["src"] / "subset").exists()


def test_report_refuses_to_write_into_the_dataset(
    world: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    before = tree_digest(world["parent"])
    for out, message in [
        (world["src"] / "report.html", "is inside the input dataset"),
        (world["src"], "is a directory"),
        (world["run"] / "selection.json", "would overwrite the input file"),
    ]:
        argv = ["report", str(world["run"]), "--out", str(out)]
        assert main(argv) == 1
        lines = error_lines(capsys.readouterr().err, "report")
        assert len(lines) == 1, lines
        assert message in lines[0]
    assert tree_digest(world["parent"]) == before


def test_select_never_overwrites_its_own_inputs(
    world: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    emb = tmp_path / "emb"
    assert main(["embed", str(world["src"]), "--out", str(emb), "--no-progress"]) == 0
    before = tree_digest(emb)
    argv = [
        "select", str(world["src"]), "--features", str(emb / "features.parquet"),
        "--segments", str(emb / "segments.parquet"), "--budget", "0.5", "--k", "2",
        "--out", str(emb), "--no-progress",
    ]  # fmt: skip
    capsys.readouterr()
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "would overwrite the input file" in err or "holds the output of `sieve embed`" in err
    assert tree_digest(emb) == before


def test_output_that_is_another_dataset_is_refused(
    world: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    other = make_dataset(tmp_path / "other", version="v2.1", n_episodes=2, with_video=False)
    (other / MARKER).unlink(missing_ok=True)  # a dataset SIEVE did not write
    before = tree_digest(other)
    argv = ["segment", str(world["src"]), "--out", str(other), "--no-progress"]
    assert main(argv) == 1
    assert "is the LeRobot dataset" in capsys.readouterr().err
    assert tree_digest(other) == before


def test_overwrite_replaces_only_sieve_output(
    world: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    foreign = tmp_path / "photos"
    foreign.mkdir()
    (foreign / "holiday.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    before = tree_digest(foreign)
    argv = _commands(world, foreign)["export --overwrite"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "was not written by SIEVE" in err
    assert "--overwrite only replaces" in err
    assert tree_digest(foreign) == before

    # the selection file lives in the folder --overwrite would replace: refused
    runsel = tmp_path / "sel"
    runsel.mkdir()
    (runsel / MARKER).write_text("{}")
    (runsel / "keep.json").write_text("[1, 3]")
    argv = ["export", str(world["src"]), "--selection", str(runsel / "keep.json"),
            "--out", str(runsel), "--overwrite"]  # fmt: skip
    assert main(argv) == 1
    assert "contains the input file" in capsys.readouterr().err
    assert (runsel / "keep.json").read_text() == "[1, 3]"

    # SIEVE's own export is replaced, and the new one has normal permissions
    out = tmp_path / "subset"
    assert main(_commands(world, out)["export"]) == 0
    assert (out / MARKER).is_file()
    assert main(_commands(world, out)["export --overwrite"]) == 0
    assert open_dataset(out).num_episodes == 3
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(out.stat().st_mode) == 0o777 & ~umask
    assert leftovers(tmp_path) == []


def test_next_run_removes_what_a_killed_run_left(
    world: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "subset"
    # what a killed export leaves beside its output (a dead pid, SIEVE's sentinel inside)
    dead = 2**22 + 12345  # above the default pid_max: no such process
    partial = tmp_path / f".subset.tmp-{dead}-abcd1234"
    (partial / "data").mkdir(parents=True)
    (partial / "data" / "file-000.parquet").write_bytes(b"half a file")
    (partial / TEMP_SENTINEL).write_bytes(b"")
    # names that look like temporaries but are the user's: all kept
    lookalike = tmp_path / f".subset.tmp-{dead}-zzzz9999"  # no sentinel inside
    (lookalike / "thesis").mkdir(parents=True)
    legacy = tmp_path / ".subset.tmp-q1w2e3r4"  # the short form older versions used
    legacy.mkdir()
    unrelated = tmp_path / ".subsetting-notes.tmp-x"
    unrelated.write_text("mine")
    # killed between creating its folder and writing the sentinel: an empty folder
    empty = tmp_path / f".subset.tmp-{dead}-emptyfld"
    empty.mkdir()
    # killed after the marker and before the rename: a complete dataset, no sentinel
    finished = tmp_path / f".subset.tmp-{dead}-finished"
    (finished / "meta").mkdir(parents=True)
    (finished / "meta" / "info.json").write_text("{}")
    (finished / MARKER).write_text(marker_content("export", ["meta/info.json"]))
    assert main(_commands(world, out)["export"]) == 0
    assert not partial.exists()
    assert not empty.exists()
    assert not finished.exists()
    assert lookalike.is_dir()
    assert legacy.is_dir()
    assert unrelated.exists()

    run = tmp_path / "run"
    argv = ["select", str(world["src"]), "--budget", "3", "--k", "2", "--out", str(run),
            "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    stale = run / f".sieve.tmp-{dead}-zzzzzzzz"  # write_selection's staging folder
    stale.mkdir()
    (stale / TEMP_SENTINEL).write_bytes(b"")
    (run / f".selection.json.tmp-{dead}-abcdefgh").write_text("{")
    user = {
        ".thesis.old-2024": "dir",
        ".draft.tmp-12345678": "file",
        ".notes.old-backup01": "file",
        f".thesis.tmp-{dead}-abcdefgh": "file",  # full form, but not a name SIEVE wrote
    }
    for name, kind in user.items():
        if kind == "dir":
            (run / name).mkdir()
            (run / name / "chapter1.txt").write_text("mine")
        else:
            (run / name).write_text("mine")
    argv[argv.index("3")] = "2"
    assert main(argv) == 0
    assert not stale.exists()
    assert not (run / f".selection.json.tmp-{dead}-abcdefgh").exists()
    for name in user:
        assert (run / name).exists(), name
    assert json.loads((run / "selection.json").read_text())["budget_episodes"] == 2


def test_a_missing_dataset_path_says_it_does_not_exist(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["inspect", str(tmp_path / "nope")]) == 1
    err = capsys.readouterr().err
    assert f"dataset {tmp_path / 'nope'} does not exist" in err


def test_read_only_output_is_a_one_line_error(
    world: dict[str, Path],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    # A read-only file system, simulated (tests run as root, where permissions do not bite):
    # creating anything under `locked` fails the way it does on a read-only mount.
    import errno
    import tempfile

    locked = tmp_path / "locked"
    locked.mkdir()
    real_mkdir, real_mkdtemp = Path.mkdir, tempfile.mkdtemp

    def mkdir(self: Path, *args: object, **kwargs: object) -> None:
        if locked in self.parents:
            raise OSError(errno.EROFS, "Read-only file system", str(self))
        real_mkdir(self, *args, **kwargs)  # type: ignore[arg-type]

    def mkdtemp(*args: object, dir: str | None = None, **kwargs: object) -> str:
        if dir is not None and (Path(dir) == locked or locked in Path(dir).parents):
            raise OSError(errno.EROFS, "Read-only file system", str(dir))
        return real_mkdtemp(*args, dir=dir, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(Path, "mkdir", mkdir)
    monkeypatch.setattr(tempfile, "mkdtemp", mkdtemp)
    before = tree_digest(world["parent"])
    for argv in (
        ["segment", str(world["src"]), "--out", str(locked / "seg"), "--no-progress"],
        ["select", str(world["src"]), "--budget", "2", "--k", "2", "--out", str(locked / "s")],
        _commands(world, locked / "subset")["export"],
    ):
        assert main(argv) == 1
        err = capsys.readouterr().err
        lines = error_lines(err, argv[0])
        assert len(lines) == 1, err
        assert "Read-only file system" in lines[0]
        assert "writable" in lines[0]
        assert "Traceback" not in err
    assert tree_digest(world["parent"]) == before


def test_an_overwrite_stopped_while_it_removes_the_old_export_is_cleaned_up(
    world: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SIGTERM while `export --overwrite` removes the dataset it moved aside: whatever order
    the removal took, the folder it leaves must still show it is SIEVE's, so that the next
    run removes it (its sentinel goes last)."""
    import shutil

    from sieve.io.atomic import parse_temp_name

    out = tmp_path / "subset"
    argv = _commands(world, out)["export --overwrite"]
    assert main(argv) == 0
    real_rmtree = shutil.rmtree

    def interrupted(path: str | os.PathLike[str], *args: object, **kwargs: object) -> None:
        """Removes the evidence and half the files first (one order a removal may take),
        then the signal arrives."""
        path = Path(path)
        inside_old = any(
            (info := parse_temp_name(p.name)) is not None and info[1] == "old"
            for p in (path, *path.parents)
        )
        if not inside_old:
            real_rmtree(path, *args, **kwargs)  # type: ignore[arg-type]
            return
        files = sorted(p for p in path.rglob("*") if p.is_file())
        first = [p for p in files if p.name in (TEMP_SENTINEL, MARKER)]
        for p in first + files[: len(files) // 2]:
            p.unlink(missing_ok=True)
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(shutil, "rmtree", interrupted)
        assert main(argv) == 130  # "interrupted"
    aside = [p for p in tmp_path.iterdir() if p.name.startswith(".subset.old-")]
    assert aside, "the simulated signal did not hit the removal"
    # the next run is another process: the one that left it is gone
    dead = 2**22 + 4242
    for p in aside:
        p.rename(p.with_name(p.name.replace(f"-{os.getpid()}-", f"-{dead}-")))
    assert main(argv) == 0
    assert leftovers(tmp_path) == []
    with open_dataset(out) as reader:
        assert reader.num_episodes == 3

"""Errors that name the real cause and the fix: an input that cannot be read, a K that
does not fit a tiny dataset, and a budget of 1 (a count, not everything)."""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path

import pytest

from _safety import one_error
from factories import make_dataset
from sieve.cli import _one_line, main


def _error(capsys: pytest.CaptureFixture[str], command: str) -> str:
    return one_error(capsys, command)


@pytest.fixture(scope="module")
def ds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("clear") / "ds"
    return make_dataset(root, version="v3.0", n_episodes=4, lengths=[30] * 4, with_video=False)


def _refuse_reading(monkeypatch: pytest.MonkeyPatch, target: Path) -> None:
    """Reading ``target`` fails as it does for a file with mode 000 (the tests may run as
    root, whom permissions do not stop)."""
    real_read_text, real_read_bytes, real_open = Path.read_text, Path.read_bytes, Path.open

    def denied(path: Path) -> None:
        if Path(path).absolute() == target.absolute():
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path))

    def read_text(self: Path, *args: object, **kwargs: object) -> str:
        denied(self)
        return real_read_text(self, *args, **kwargs)  # type: ignore[arg-type]

    def read_bytes(self: Path) -> bytes:
        denied(self)
        return real_read_bytes(self)

    def open_(self: Path, *args: object, **kwargs: object):  # type: ignore[no-untyped-def]
        denied(self)
        return real_open(self, *args, **kwargs)  # type: ignore[call-overload]

    monkeypatch.setattr(Path, "read_text", read_text)
    monkeypatch.setattr(Path, "read_bytes", read_bytes)
    monkeypatch.setattr(Path, "open", open_)


@pytest.mark.parametrize("command", ["inspect", "select"])
def test_an_unreadable_info_json_is_named_as_an_input(
    ds: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    command: str,
) -> None:
    info = ds / "meta" / "info.json"
    _refuse_reading(monkeypatch, info)
    argv = [command, str(ds)]
    if command == "select":
        argv += ["--budget", "0.5", "--out", str(tmp_path / "sel"), "--no-progress"]
    assert main(argv) == 1
    line = _error(capsys, command)
    assert f"cannot read {info}: Permission denied" in line
    assert "SIEVE reads it as an input" in line
    assert "chmod u+r" in line
    assert "--out" not in line
    assert "writable" not in line


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads a file of mode 000; the test above")
def test_an_info_json_of_mode_000(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:  # pragma: no cover - runs where the tests are not root
    root = make_dataset(tmp_path / "ds", n_episodes=2, with_video=False)
    info = root / "meta" / "info.json"
    info.chmod(0)
    try:
        assert main(["inspect", str(root)]) == 1
    finally:
        info.chmod(0o644)
    line = _error(capsys, "inspect")
    assert f"cannot read {info}" in line
    assert "--out" not in line


def test_os_errors_are_told_apart_by_where_they_happen(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    inside = out / "selection.json"
    line = _one_line(
        "select",
        PermissionError(errno.EACCES, "Permission denied", str(inside)),
        debug=False,
        out=[out, None],
    )
    assert f"cannot write {inside}: Permission denied; choose an --out on a writable" in line
    read_only = OSError(errno.EROFS, "Read-only file system", str(tmp_path / "elsewhere"))
    assert "choose an --out on a writable" in _one_line("select", read_only, debug=False)
    folder = tmp_path / "info.json"
    folder.mkdir()
    line = _one_line(
        "inspect", IsADirectoryError(errno.EISDIR, "Is a directory", str(folder)), debug=False
    )
    assert f"cannot read {folder}: Is a directory; SIEVE reads it as an input" in line
    gone = tmp_path / "gone.parquet"
    line = _one_line(
        "inspect", FileNotFoundError(errno.ENOENT, "No such file or directory", str(gone)),
        debug=False,
    )  # fmt: skip
    assert f"cannot open {gone}: No such file or directory; check the path" in line


def test_a_dataset_with_one_episode_names_the_k_flag(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = make_dataset(tmp_path / "one", n_episodes=1, lengths=[12], with_video=False)
    out = tmp_path / "sel"
    assert main(["select", str(root), "--budget", "1", "--out", str(out), "--no-progress"]) == 1
    line = _error(capsys, "select")
    assert "larger than the number of segments (1)" in line
    assert "--k 1" in line
    argv = ["select", str(root), "--budget", "1", "--k", "1", "--out", str(out), "--no-progress"]
    assert main(argv) == 0  # the flag the message names works


def test_a_k_range_beyond_the_segments_names_the_flags(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["select", str(ds), "--budget", "0.5", "--k-range", "2:500",
            "--out", str(tmp_path / "sel"), "--no-progress"]  # fmt: skip
    assert main(argv) == 1
    line = _error(capsys, "select")
    assert "K=500 is larger than the number of segments (12)" in line
    assert "--k-range 2:12 or --k 12" in line


def test_budget_1_is_a_count_and_says_so(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    base = ["select", str(ds), "--method", "random", "--no-progress", "--out"]
    with caplog.at_level("WARNING", logger="sieve"):
        assert main([*base, str(tmp_path / "one"), "--budget", "1"]) == 0
    out = capsys.readouterr().out
    assert "4 -> 1 (budget 1, a count: 1 episode; write 1.0 to keep all 4)" in out
    assert "--budget 1 is a count: keeping 1 episode; write --budget 1.0" in caplog.text
    kept = json.loads((tmp_path / "one" / "selection.json").read_text())["selected_episodes"]
    assert len(kept) == 1

    caplog.clear()
    with caplog.at_level("WARNING", logger="sieve"):
        assert main([*base, str(tmp_path / "all"), "--budget", "1.0"]) == 0
    assert "4 -> 4 (budget 1.0, a fraction: all 4 episodes)" in capsys.readouterr().out
    assert "is a count" not in caplog.text

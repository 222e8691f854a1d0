"""One run at a time in a run folder: a command holds the lock of its --out while it writes.

A second process is refused with one line that names the holder; the lock of a process
that is gone is taken over; two `sieve select` started together into one --out never both
fail and never leave a damaged folder."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from _safety import error_lines, leftovers, tree_digest
from factories import make_dataset
from sieve.cli import main
from sieve.io.output_guard import LOCK

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}

HOLD = """
import sys
from sieve.io.output_guard import lock_run_dir
lock_run_dir(sys.argv[1], sys.argv[2])
print("locked", flush=True)
sys.stdin.read()
"""


@pytest.fixture(scope="module")
def ds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("locks") / "ds", version="v3.0", n_episodes=12,
                        lengths=[20] * 12, with_video=False, seed=2)  # fmt: skip


def _select(ds: Path, out: Path, budget: str = "0.5") -> list[str]:
    return ["select", str(ds), "--budget", budget, "--k", "2", "--out", str(out),
            "--no-progress"]  # fmt: skip


def _whole_run(out: Path) -> None:
    """The folder holds one complete selection, nothing half-written, no lock."""
    kept = sorted(json.loads((out / "selection.json").read_text())["selected_episodes"])
    table = pq.read_table(out / "episodes.parquet", columns=["episode_index", "selected"])
    pairs = zip(table.column("episode_index").to_pylist(), table.column("selected").to_pylist(),
                strict=True)  # fmt: skip
    assert sorted(e for e, s in pairs if s) == kept
    assert leftovers(out) == []
    assert not (out / LOCK).exists()


def _spawn(argv: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "sieve", *argv], env=ENV, text=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip


def _holder(out: Path, command: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(out), command], env=ENV, text=True,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE)  # fmt: skip
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_a_second_run_into_a_folder_in_use_is_refused(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    assert main(_select(ds, out)) == 0
    holder = _holder(out, "select")
    try:
        before = tree_digest(out)
        capsys.readouterr()
        for argv in (_select(ds, out, "3"), ["report", str(out)]):
            assert main(argv) == 1, argv
            lines = error_lines(capsys.readouterr().err, argv[0])
            assert len(lines) == 1, lines
            flag = "--out" if argv[0] == "select" else "RUN_DIR"
            assert lines[0].endswith(
                f"{flag} {out} is in use by PID {holder.pid} (sieve select); wait for it or"
                f" choose another {flag}"
            ), lines[0]
        assert tree_digest(out) == before  # nothing touched, the holder's lock included
    finally:
        holder.communicate("")
    assert main(_select(ds, out, "3")) == 0  # free again
    _whole_run(out)
    assert len(json.loads((out / "selection.json").read_text())["selected_episodes"]) == 3


def test_the_lock_of_a_process_that_is_gone_is_taken_over(ds: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main(_select(ds, out)) == 0
    holder = _holder(out, "select")
    holder.kill()  # kill -9: its lock file stays, its lock does not
    holder.communicate()
    assert (out / LOCK).is_file()
    assert main(_select(ds, out, "4")) == 0
    _whole_run(out)


def test_a_users_file_named_like_the_lock_is_not_touched(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    assert main(_select(ds, out)) == 0
    (out / LOCK).write_text("my notes\n")
    capsys.readouterr()
    assert main(_select(ds, out)) == 1
    lines = error_lines(capsys.readouterr().err, "select")
    assert len(lines) == 1 and "not written by SIEVE" in lines[0], lines  # noqa: PT018
    assert (out / LOCK).read_text() == "my notes\n"


@pytest.mark.parametrize("fresh", [True, False], ids=["new-folder", "rerun"])
def test_two_selects_started_together_never_both_fail(
    ds: Path, tmp_path: Path, fresh: bool
) -> None:
    for attempt in range(3):
        out = tmp_path / f"run{attempt}"
        if not fresh:
            assert main(_select(ds, out, "0.25")) == 0
        argvs = [_select(ds, out, "0.5"), _select(ds, out, "0.75")]
        procs = [_spawn(argv) for argv in argvs]
        results = [(p.wait(), p.communicate()[1]) for p in procs]
        codes = sorted(code for code, _ in results)
        assert codes in ([0, 0], [0, 1]), results
        for code, err in results:
            if code == 1:
                lines = error_lines(err, "select")
                assert len(lines) == 1, err
                assert f"--out {out} is in use by PID" in lines[0], lines
                assert "(sieve select); wait for it or choose another --out" in lines[0]
        _whole_run(out)
        assert main(_select(ds, out, "0.5")) == 0  # and the folder takes another run
        _whole_run(out)

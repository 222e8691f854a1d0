"""A run folder is consistent at every instant: `sieve select --report` rerun over an earlier
run, stopped by SIGTERM, SIGKILL or a full disk at seeded moments, leaves the whole old
run, the whole new run, or no selection (and no report) at all; never a report beside a
selection.json that it does not describe, and never a selection.json beside another run's
tables.

The two runs keep different numbers of episodes, so any mix of their files shows.
"""

from __future__ import annotations

import base64
import errno
import gzip
import json
import os
import pathlib
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from _safety import error_lines, leftovers
from factories import make_dataset
from sieve.cli import main

SEED = 36
OLD_BUDGET, NEW_BUDGET = "6", "14"


def _argv(ds: Path, out: Path, budget: str) -> list[str]:
    return ["select", str(ds), "--budget", budget, "--k", "3", "--out", str(out), "--report",
            "--no-progress"]  # fmt: skip


def _report_kept(path: Path) -> list[int]:
    """The kept episodes as the report's embedded episode table has them."""
    text = path.read_text(encoding="utf-8")
    blob = re.search(r'id="episode-data">([^<]*)</script>', text)
    assert blob is not None, "a report without its episode table"
    payload = json.loads(gzip.decompress(base64.b64decode(blob.group(1))))
    data = payload["data"]
    return sorted(int(e) for e, s in zip(data["episode_index"], data["selected"], strict=True) if s)


def _state(out: Path) -> str:
    """``old``, ``new`` or ``none``: which run the folder holds (asserting it is one)."""
    sel, report = out / "selection.json", out / "report.html"
    if not sel.exists():
        assert not report.exists(), "a report.html without the selection.json it describes"
        return "none"
    doc = json.loads(sel.read_text(encoding="utf-8"))
    kept = sorted(doc["selected_episodes"])
    table = pq.read_table(out / "episodes.parquet", columns=["episode_index", "selected"])
    flags = table.column("selected").to_pylist()
    from_table = sorted(e for e, s in zip(table.column("episode_index").to_pylist(), flags,
                                          strict=True) if s)  # fmt: skip
    assert from_table == kept, "episodes.parquet of another run beside selection.json"
    which = {int(OLD_BUDGET): "old", int(NEW_BUDGET): "new"}[len(kept)]
    if report.exists():
        assert _report_kept(report) == kept, f"the {which} selection.json beside another report"
        return which
    # only the new run can be between its selection.json and its report
    assert which == "new", "the old run lost its report"
    return "new, no report yet"


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    base = tmp_path_factory.mktemp("consistency")
    ds = make_dataset(base / "ds", version="v3.0", n_episodes=24, lengths=[24] * 24,
                      with_video=False, seed=5)  # fmt: skip
    old = base / "old-run"
    assert main(_argv(ds, old, OLD_BUDGET)) == 0
    assert _state(old) == "old"
    new = base / "new-run"
    shutil.copytree(old, new, symlinks=True)
    assert main(_argv(ds, new, NEW_BUDGET)) == 0
    assert _state(new) == "new"
    return {"ds": ds, "old": old, "new_selection": (new / "selection.json").read_bytes()}


def _fresh_copy(world: dict[str, Any], out: Path) -> Path:
    shutil.copytree(world["old"], out, symlinks=True)
    return out


# -- signals ----------------------------------------------------------------------------------


def _spawn(ds: Path, out: Path) -> subprocess.Popen[str]:
    """The rerun, with its stage lines (``[  1.2s] write``) on stderr."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    argv = [a for a in _argv(ds, out, NEW_BUDGET) if a != "--no-progress"]
    return subprocess.Popen([sys.executable, "-m", "sieve", *argv], env=env, text=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip


def _reached(proc: subprocess.Popen[str], stage: str) -> bool:
    """Read the stage lines until ``stage`` starts (False: the process ended first)."""
    assert proc.stderr is not None
    lines = iter(proc.stderr.readline, "")
    return any(line.rstrip().endswith(f"] {stage}") for line in lines)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["TERM", "KILL"])
def test_a_rerun_stopped_by_a_signal_leaves_one_whole_run(
    world: dict[str, Any], tmp_path: Path, sig: signal.Signals
) -> None:
    proc = _spawn(world["ds"], _fresh_copy(world, tmp_path / "ref"))
    assert _reached(proc, "write")
    t0 = time.perf_counter()
    proc.communicate()
    assert proc.returncode == 0
    tail = time.perf_counter() - t0  # writing the selection, then the report
    rng = np.random.default_rng([SEED, int(sig)])
    seen: dict[str, int] = {}
    for k in range(8):
        out = _fresh_copy(world, tmp_path / f"k{k}")
        # from a millisecond (still computing) to the end of the report, evenly in log time
        delay = float(10 ** rng.uniform(-3.0, 0.0)) * tail
        proc = _spawn(world["ds"], out)
        assert _reached(proc, "write")
        time.sleep(delay)
        proc.send_signal(sig)
        proc.communicate()
        state = _state(out)
        seen[state] = seen.get(state, 0) + 1
        if sig == signal.SIGTERM:
            assert leftovers(out) == [], (delay, leftovers(out))
        assert main(_argv(world["ds"], out, NEW_BUDGET)) == 0  # the rerun takes it over
        assert _state(out) == "new"
        assert (out / "selection.json").read_bytes() == world["new_selection"]
        assert leftovers(out) == []
        assert not (out / ".sieve-lock").exists()
    print(f"\n{sig.name} during a select --report rerun: {seen} (writing took {tail:.2f} s)")
    assert len(seen) >= 2  # the kills fell at different moments of the writing


# -- a full disk ------------------------------------------------------------------------------


class _Disk:
    """Counts the calls that write or rename a file; the ``fail_at``-th one raises ENOSPC."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, fail_at: int | None) -> None:
        self.calls = 0
        self.fail_at = fail_at
        calls = [(os, "replace"), (os, "rename"), (pq, "write_table"),
                 (pathlib.Path, "write_bytes"), (pathlib.Path, "write_text")]  # fmt: skip
        for owner, name in calls:
            monkeypatch.setattr(owner, name, self._wrap(getattr(owner, name)))

    def _wrap(self, real: Callable[..., Any]) -> Callable[..., Any]:
        def call(*args: Any, **kwargs: Any) -> Any:
            self.calls += 1
            if self.calls == self.fail_at:
                raise OSError(errno.ENOSPC, "No space left on device")
            return real(*args, **kwargs)

        return call


def test_a_rerun_on_a_full_disk_leaves_one_whole_run(
    world: dict[str, Any],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    counting = _fresh_copy(world, tmp_path / "count")
    with monkeypatch.context() as patch:
        disk = _Disk(patch, None)
        assert main(_argv(world["ds"], counting, NEW_BUDGET)) == 0
    total = disk.calls
    assert total >= 5
    rng = np.random.default_rng(SEED)
    points = sorted(set(rng.choice(np.arange(1, total + 1), size=min(total, 14), replace=False)))
    seen: dict[str, int] = {}
    for n in points:
        out = _fresh_copy(world, tmp_path / f"full{n}")
        capsys.readouterr()
        with monkeypatch.context() as patch:
            _Disk(patch, int(n))
            code = main(_argv(world["ds"], out, NEW_BUDGET))
        lines = error_lines(capsys.readouterr().err, "select")
        assert code == 1, (n, lines)
        assert len(lines) == 1, (n, lines)
        assert "disk is full" in lines[0], (n, lines)
        state = _state(out)
        seen[state] = seen.get(state, 0) + 1
        assert leftovers(out) == [], (n, leftovers(out))
        assert main(_argv(world["ds"], out, NEW_BUDGET)) == 0, n  # not locked out
        assert (out / "selection.json").read_bytes() == world["new_selection"]
    print(f"\nENOSPC at {len(points)} of {total} writes: {seen}")
    assert seen.get("none", 0) + seen.get("old", 0) >= 2

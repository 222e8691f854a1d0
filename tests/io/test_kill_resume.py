"""kill -9 at seeded points of `sieve select`, `sieve embed` and `sieve export`, then a rerun.

After every kill: the source is byte-identical, and whatever final output exists is
complete (equal to an uninterrupted run's). After the rerun: the result equals the
uninterrupted run's and no temporary is left anywhere.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from _safety import leftovers, tree_digest
from factories import make_dataset
from sieve.features.table import SegmentFeatures

SEED = 91
KILLS = {"select": 8, "embed": 7, "export": 7}


def _argv(command: str, src: Path, out: Path, keep: Path) -> list[str]:
    base = [sys.executable, "-m", "sieve"]
    if command == "select":
        return [*base, "select", str(src), "--budget", "0.5", "--out", str(out), "--no-progress"]
    if command == "embed":
        return [
            *base,
            "embed",
            str(src),
            "--out",
            str(out),
            "--shard-episodes",
            "3",
            "--no-progress",
        ]
    return [
        *base, "export", str(src), "--selection", str(keep), "--out", str(out),
        "--overwrite", "--no-progress",
    ]  # fmt: skip


def _result(command: str, out: Path) -> object:
    """What must be identical between an interrupted-then-rerun and a clean run."""
    if command == "select":
        return (out / "selection.json").read_bytes(), (out / "episodes.parquet").read_bytes()
    if command == "embed":
        f = SegmentFeatures.from_parquet(out / "features.parquet")
        return f.episode_index.tolist(), f.segment_index.tolist(), f.values.tobytes()
    return tree_digest(out)


def _complete_or_absent(command: str, out: Path, reference: object) -> str | None:
    """After a kill: a final output on disk must be a whole one."""
    final = {"select": out / "selection.json", "embed": out / "features.parquet", "export": out}
    if final[command].exists() and _result(command, out) != reference:
        return f"a {final[command].name} that does not match a complete run"
    return None


def _wait_started(command: str, proc: subprocess.Popen[bytes], out: Path) -> float:
    """Wait until the command has started writing its output; return that moment."""
    deadline = time.perf_counter() + 120
    while time.perf_counter() < deadline and proc.poll() is None:
        if command == "export":
            if any(p.name.startswith(f".{out.name}.tmp-") for p in out.parent.glob(".*")):
                break
        elif (out / ".sieve-output.json").exists():
            break
        time.sleep(0.002)
    return time.perf_counter()


@pytest.fixture(scope="module")
def source(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("kill")
    src = make_dataset(
        base / "data" / "ds", version="v3.0", n_episodes=80, lengths=[30] * 80, seed=4
    )
    keep = base / "keep.txt"
    keep.write_text(" ".join(str(e) for e in range(0, 80, 2)))
    return {"src": src, "keep": keep, "base": base}


@pytest.mark.parametrize("command", list(KILLS))
def test_kill_then_rerun_gives_the_same_result(
    command: str, source: dict[str, Path], tmp_path: Path
) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
    src, keep = source["src"], source["keep"]
    before = tree_digest(src.parent)

    ref_out = tmp_path / "reference" / "out"
    proc = subprocess.Popen(
        _argv(command, src, ref_out, keep),
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    started = _wait_started(command, proc, ref_out)
    assert proc.wait() == 0
    wall = time.perf_counter() - started  # the working part, after start-up and checks
    reference = _result(command, ref_out)

    rng = np.random.default_rng([SEED, len(command)])
    counts = {"kills": 0, "killed_mid_run": 0, "killed_while_writing": 0, "reruns_identical": 0}
    problems: list[str] = []
    for k in range(KILLS[command]):
        work = tmp_path / f"k{k}"
        out = work / "out"
        # a kill point anywhere in the working part of the run (once it is past start-up
        # and has begun to write), scaled to how long an uninterrupted run worked
        delay = float(rng.uniform(0.0, 1.0)) * wall
        proc = subprocess.Popen(
            _argv(command, src, out, keep),
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        _wait_started(command, proc, out)
        time.sleep(delay)
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            counts["killed_mid_run"] += 1
        proc.wait()
        counts["kills"] += 1
        if work.exists() and (leftovers(work) or any(work.rglob("*.parquet"))):
            counts["killed_while_writing"] += 1
        if tree_digest(src.parent) != before:
            problems.append(f"kill {k} at {delay:.2f}s changed the source")
        bad = _complete_or_absent(command, out, reference)
        if bad:
            problems.append(f"kill {k} at {delay:.2f}s left {bad}")
        rerun = subprocess.run(
            _argv(command, src, out, keep), env=env, capture_output=True, text=True
        )
        if rerun.returncode != 0:
            problems.append(f"kill {k}: rerun failed: {rerun.stderr.strip()[-300:]}")
            continue
        if _result(command, out) != reference:
            problems.append(f"kill {k} at {delay:.2f}s: the rerun differs from a clean run")
        else:
            counts["reruns_identical"] += 1
        left = leftovers(work)
        if left:
            problems.append(f"kill {k} at {delay:.2f}s: leftovers after the rerun: {left}")
    print(f"\nkill -9 {command}: {counts} (uninterrupted run {wall:.2f} s)")
    assert not problems, "\n".join(problems)
    assert counts["killed_mid_run"] >= KILLS[command] // 2  # most kills hit a running process
    assert counts["killed_while_writing"] >= 2  # and some hit it while it was writing
    assert tree_digest(src.parent) == before

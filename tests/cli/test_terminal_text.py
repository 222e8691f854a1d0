"""Dataset text that holds terminal control sequences reaches the terminal escaped.

A task string, a feature name or a value quoted in an error may hold ESC sequences, OSC
titles, C1 controls, carriage returns, backspaces or bidi overrides; each command's stdout
and stderr must hold none of them, only their visible escapes.
"""

from __future__ import annotations

import io
import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from factories import make_dataset
from sieve._text import printable
from sieve.cli import main
from sieve.cli._term import SafeStream, progress_bar

HOSTILE_TASK = "pick\x1b]0;owned\x07 up\x1b[2J\r\x08\u202eevil\x9b31m\x00\x7f"
OTHER_TASK = "place\x1b[31m red\u2066x\u2069"
HOSTILE_FEATURE = "observation.state\x1b[2J\u202e"
HOSTILE_NAME = "joint\x1b]0;title\x07_0"
HOSTILE_GRIPPER = "gripper\x1b[8m"

_BIDI = {0x061C, 0x200E, 0x200F, *range(0x202A, 0x202F), *range(0x2066, 0x206A)}


def _controls(text: str) -> list[str]:
    """The characters of ``text`` a terminal would act on (newline and tab allowed)."""
    bad = []
    for ch in text:
        code = ord(ch)
        c0 = code < 0x20 and ch not in "\n\t"
        if c0 or code == 0x7F or 0x80 <= code < 0xA0 or code in _BIDI:
            bad.append(ch)
    return bad


def _rename_feature(root: Path, old: str, new: str) -> None:
    """Rename a feature in meta/info.json and in every data file (names too)."""
    info_path = root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["features"] = {(new if k == old else k): v for k, v in info["features"].items()}
    info["features"][new]["names"][0] = HOSTILE_NAME
    info["features"]["action"]["names"][-1] = HOSTILE_GRIPPER  # quoted by a log line
    info["robot_type"] = "arm\x1b[?1049h"
    info_path.write_text(json.dumps(info))
    for path in (root / "data").rglob("*.parquet"):
        table = pq.read_table(path)
        renamed = [new if c == old else c for c in table.column_names]
        pq.write_table(table.rename_columns(renamed), path)


@pytest.fixture(scope="module")
def hostile(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = make_dataset(
        tmp_path_factory.mktemp("term") / "ds",
        version="v3.0",
        n_episodes=4,
        lengths=[30] * 4,
        tasks=[HOSTILE_TASK, OTHER_TASK],
        with_video=False,
    )
    _rename_feature(root, "observation.state", HOSTILE_FEATURE)
    return root


def _sieve(*args: str) -> subprocess.CompletedProcess[bytes]:
    env = {**os.environ, "PYTHONIOENCODING": "utf-8"}
    return subprocess.run(
        [sys.executable, "-m", "sieve", *args], capture_output=True, env=env, timeout=300
    )


def _assert_clean(proc: subprocess.CompletedProcess[bytes]) -> tuple[str, str]:
    out, err = proc.stdout.decode("utf-8"), proc.stderr.decode("utf-8")
    assert _controls(out) == [], out
    assert _controls(err) == [], err
    return out, err


def test_inspect_prints_task_and_feature_text_escaped(hostile: Path) -> None:
    proc = _sieve("inspect", str(hostile))
    assert proc.returncode == 0, proc.stderr
    out, _ = _assert_clean(proc)
    assert r"pick\x1b]0;owned\x07 up\x1b[2J\r\x08\u202eevil\x9b31m\x00\x7f" in out
    assert r"place\x1b[31m red\u2066x\u2069" in out
    assert r"observation.state\x1b[2J\u202e" in out
    assert r"joint\x1b]0;title\x07_0" in out
    assert r"arm\x1b[?1049h" in out
    # every table row is still one line: the feature row holds its name, dtype and names
    row = next(line for line in out.splitlines() if "observation.state" in line)
    assert "float32" in row
    assert "joint_1" in row


def test_inspect_json_stays_parseable_and_escaped(hostile: Path) -> None:
    proc = _sieve("inspect", str(hostile), "--json")
    out, _ = _assert_clean(proc)
    assert json.loads(out)["tasks"] == [HOSTILE_TASK, OTHER_TASK]


def test_select_output_and_log_lines_are_escaped(hostile: Path, tmp_path: Path) -> None:
    proc = _sieve(
        "select", str(hostile), "--budget", "2", "--out", str(tmp_path / "sel"),
        "--method", "sieve-plus", "--state", HOSTILE_FEATURE, "--no-progress",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    out, err = _assert_clean(proc)
    assert "sieve select: wrote" in out
    assert r"(feature names contain 'gripper': 'gripper\x1b[8m')" in err
    # a log line that quotes a feature name as it is (not its repr)
    assert r"INFO sieve.io.kept_columns: kept observation.state\x1b[2J\u202e, action" in err


def test_error_quoting_dataset_names_is_one_escaped_line(hostile: Path, tmp_path: Path) -> None:
    proc = _sieve("select", str(hostile), "--budget", "2", "--out", str(tmp_path / "sel"),
                  "--gripper", "nope[0]", "--no-progress")  # fmt: skip
    assert proc.returncode == 1
    _, err = _assert_clean(proc)
    line = err.strip().splitlines()[-1]
    assert line.startswith("sieve select: error: gripper column 'nope' does not exist")
    assert r"observation.state\x1b[2J\u202e" in line


def test_a_task_with_control_codes_in_an_error_message(tmp_path: Path) -> None:
    """A SieveError text and a usage error pass the same filter (in process, via main)."""
    argv = ["select", str(tmp_path / "no\x1b[2Jsuch"), "--budget", "0.5", "--out",
            str(tmp_path / "o"), "--no-progress"]  # fmt: skip
    err = io.StringIO()
    old = sys.stderr
    sys.stderr = err
    try:
        assert main(argv) == 1
    finally:
        sys.stderr = old
    text = err.getvalue()
    assert _controls(text) == [], text
    assert r"no\x1b[2Jsuch" in text


def test_log_lines_and_warnings_through_the_cli_streams(tmp_path: Path) -> None:
    raw = io.StringIO()
    stream = SafeStream(raw)
    handler = logging.StreamHandler(stream)
    from sieve.cli._term import SafeFormatter

    handler.setFormatter(SafeFormatter("%(levelname)s %(message)s"))
    log = logging.getLogger("sieve.test_terminal_text")
    log.addHandler(handler)
    try:
        log.warning("task %r\nnext", HOSTILE_TASK)
    finally:
        log.removeHandler(handler)
    text = raw.getvalue()
    assert _controls(text) == [], text
    assert r"\x1b]0;owned\x07" in text
    assert "next" in text
    assert text.splitlines()[0].startswith("WARNING task")  # the message stays on one line


def test_warnings_printed_to_stderr_are_escaped() -> None:
    code = (
        "import warnings\n"
        "from sieve.cli._term import safe_output\n"
        "with safe_output():\n"
        "    warnings.warn('feature \\x1b[2J\\u202e')\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120)
    err = proc.stderr.decode()
    assert _controls(err) == [], err
    assert r"UserWarning: feature \x1b[2J\u202e" in err


def test_progress_bar_escapes_its_description() -> None:
    raw = io.StringIO()
    bar = progress_bar(total=2, desc="task \x1b]0;t\x07\u202e", file=raw, mininterval=0)
    bar.set_postfix(task="a\x1b[2Jb")
    bar.update(1)
    bar.close()
    drawn = raw.getvalue()
    # tqdm's own carriage returns redraw the bar; nothing from the text reaches the terminal
    assert _controls(drawn.replace("\r", "")) == [], drawn
    assert r"task \x1b]0;t\x07\u202e" in drawn
    assert r"a\x1b[2Jb" in drawn


def test_printable_escapes_each_kind_once() -> None:
    assert printable("a\x1bb") == r"a\x1bb"
    assert printable("\x9b\x85\u202e\u2067\u200f") == r"\x9b\x85\u202e\u2067\u200f"
    assert printable("line\nnext\tcol") == "line\nnext\tcol"
    assert printable("line\nnext", newlines=False) == r"line\nnext"
    assert printable("bad\udcff name") == r"bad\udcff name"
    assert printable(printable(HOSTILE_TASK)) == printable(HOSTILE_TASK)
    assert printable("größe 中文 ✓") == "größe 中文 ✓"

"""Property test: a hostile dataset or run folder cannot reach outside SIEVE's outputs.

Each case copies a small world (a LeRobot v3.0 dataset with video, a v2.1 dataset, a
user's files beside them and where ``../../x`` would land), plants hostile strings in one
dataset's metadata and data (task text, camera keys, feature keys and per-dimension names,
``robot_type``, path templates, chunk indices, rows out of order), then runs a seeded
random sequence of ``inspect``, ``segment``, ``select`` (with and without ``--report``),
``export`` and ``report``; between commands it may also plant hostile strings in a run
folder it wrote (an ``episodes.parquet`` column name, ``selection.json``'s method and
dataset fields). Afterwards:

- every command exited 0 or 1 (one error line, never a traceback);
- nothing outside the commands' ``--out`` folders changed, the inputs included;
- no raw control character (C0 but newline and tab, DEL, C1, bidi controls) reached
  standard output or standard error;
- every report.html holds a Content-Security-Policy, runs only the page's own scripts,
  and has no element or attribute the hostile strings could have made.

CI runs ``SIEVE_HOSTILE_CASES`` cases (default 100); ``make test-foreign`` runs 500.
"""

from __future__ import annotations

import hashlib
import json
import os
import random
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from _safety import error_lines
from factories import DEFAULT_CAMERA, make_dataset
from sieve.cli import main

CASES = int(os.environ.get("SIEVE_HOSTILE_CASES", "100"))

#: strings a hostile dataset would plant: markup, script, terminal escapes, paths, formats
HOSTILE = [
    '<img src=x onerror="window.__pwn=1">',
    "</script><script>window.__pwn=1</script>",
    '"><svg onload="window.__pwn=1">',
    "<!--",
    "javascript:window.__pwn=1",
    "\x1b]0;PWNED\x07",
    "\x1b[2J\x1b[H",
    "\x9b31m",
    "\u202eevil\u2066",
    "a\rb\x08\x08",
    "nul\x00byte",
    "../../x",
    "/etc/passwd",
    "{episode_index.__class__}",
    "%s%n",
    "日本語のタスク",
    "x" * 3000,
]
# what the terminal must never receive raw: C0 but \n and \t, DEL, C1, bidi controls
_RAW = re.compile("[\x00-\x08\x0b-\x1f\x7f-\x9f\u200e\u200f\u202a-\u202e\u2066-\u2069]")


def _hostile(rng: random.Random) -> str:
    return "".join(rng.sample(HOSTILE, rng.randint(1, 2)))


# --- the world --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("hostile") / "world"
    for name, version, video in (("ds3", "v3.0", True), ("ds2", "v2.1", False)):
        make_dataset(root / "in" / name, version=version, n_episodes=4, lengths=[20, 22, 24, 26],
                     image_size=(16, 16), with_video=video)  # fmt: skip
        (root / "in" / name / ".sieve-output.json").unlink(missing_ok=True)  # a download
    (root / "thesis.txt").write_text("my thesis\n")
    (root / "x").mkdir()
    (root / "x" / "mine.txt").write_text("mine\n")
    (root / "userdir").mkdir()
    (root / "userdir" / "keep.txt").write_text("keep\n")
    return root


def snapshot(root: Path, skip: list[Path]) -> dict[str, str]:
    """Every file and link under ``root`` outside ``skip`` (path -> hash or link text)."""
    out: dict[str, str] = {}
    for folder, dirs, files in os.walk(root):
        dirs[:] = [d for d in dirs if Path(folder, d) not in skip]
        for name in files:
            path = Path(folder) / name
            rel = path.relative_to(root).as_posix()
            out[rel] = (
                "link " + os.readlink(path)
                if path.is_symlink()
                else hashlib.sha256(path.read_bytes()).hexdigest()
            )
    return out


# --- hostile edits of a dataset ---------------------------------------------------------


def _info(ds: Path) -> dict[str, Any]:
    return json.loads((ds / "meta" / "info.json").read_text())


def _write_info(ds: Path, info: dict[str, Any]) -> None:
    (ds / "meta" / "info.json").write_text(json.dumps(info))


def _v3_episode_files(ds: Path) -> list[Path]:
    return sorted((ds / "meta" / "episodes").rglob("*.parquet"))


def _tasks(rng: random.Random, ds: Path) -> None:
    """Every task string replaced by a hostile one (the same everywhere it is named)."""
    if (ds / "meta" / "tasks.parquet").is_file():
        table = pq.read_table(ds / "meta" / "tasks.parquet")
        new = {t: _hostile(rng) + str(i) for i, t in enumerate(table.column("task").to_pylist())}
        col = table.column_names.index("task")
        table = table.set_column(col, "task", pa.array([new[t] for t in new]))
        pq.write_table(table, ds / "meta" / "tasks.parquet")
        for path in _v3_episode_files(ds):
            eps = pq.read_table(path)
            col = eps.column_names.index("tasks")
            lists = [[new[t] for t in ts] for ts in eps.column("tasks").to_pylist()]
            pq.write_table(eps.set_column(col, "tasks", pa.array(lists)), path)
        return
    rows = [json.loads(line) for line in (ds / "meta" / "tasks.jsonl").read_text().splitlines()]
    new = {r["task"]: _hostile(rng) + str(i) for i, r in enumerate(rows)}
    (ds / "meta" / "tasks.jsonl").write_text(
        "".join(json.dumps({**r, "task": new[r["task"]]}) + "\n" for r in rows)
    )
    path = ds / "meta" / "episodes.jsonl"
    eps = [json.loads(line) for line in path.read_text().splitlines()]
    path.write_text(
        "".join(json.dumps({**e, "tasks": [new[t] for t in e["tasks"]]}) + "\n" for e in eps)
    )


def _camera_key(rng: random.Random, ds: Path) -> None:
    info = _info(ds)
    if DEFAULT_CAMERA not in info["features"]:
        _robot_type(rng, ds)
        return
    key = rng.choice(["../../x", "../x/cam", _hostile(rng)])
    info["features"] = {(key if k == DEFAULT_CAMERA else k): v for k, v in info["features"].items()}
    _write_info(ds, info)
    for path in _v3_episode_files(ds):
        table = pq.read_table(path)
        names = [c.replace(DEFAULT_CAMERA, key, 1) for c in table.column_names]
        pq.write_table(table.rename_columns(names), path)


def _feature_key(rng: random.Random, ds: Path) -> None:
    """``action`` renamed to a hostile key, in info.json and in every data file."""
    key = _hostile(rng)
    info = _info(ds)
    info["features"] = {(key if k == "action" else k): v for k, v in info["features"].items()}
    _write_info(ds, info)
    for path in sorted((ds / "data").rglob("*.parquet")):
        table = pq.read_table(path)
        pq.write_table(
            table.rename_columns([key if c == "action" else c for c in table.column_names]), path
        )


def _dimension_names(rng: random.Random, ds: Path) -> None:
    info = _info(ds)
    for spec in info["features"].values():
        if spec["dtype"] == "float32" and spec.get("names"):
            spec["names"] = [_hostile(rng) if rng.random() < 0.5 else n for n in spec["names"]]
    _write_info(ds, info)


def _robot_type(rng: random.Random, ds: Path) -> None:
    info = _info(ds)
    info["robot_type"] = _hostile(rng)
    _write_info(ds, info)


def _template(rng: random.Random, ds: Path) -> None:
    info = _info(ds)
    field = rng.choice(["data_path", "video_path"])
    info[field] = rng.choice(
        ["../../x/{episode_index}.parquet", "/tmp/{chunk_index}/{file_index}.mp4",
         "data/{chunk_index.__class__.__name__}.parquet", _hostile(rng)]
    )  # fmt: skip
    _write_info(ds, info)


def _chunk_index(rng: random.Random, ds: Path) -> None:
    files = _v3_episode_files(ds)
    if not files:
        _robot_type(rng, ds)
        return
    table = pq.read_table(files[0])
    col = table.column_names.index("data/chunk_index")
    values = np.array(table.column(col).to_pylist(), dtype=np.int64)
    values[rng.randrange(len(values))] = rng.choice([-1, -(2**40), 2**40])
    pq.write_table(table.set_column(col, "data/chunk_index", pa.array(values)), files[0])


def _shuffled_rows(rng: random.Random, ds: Path) -> None:
    for path in sorted((ds / "data").rglob("*.parquet")):
        table = pq.read_table(path)
        order = list(range(table.num_rows))
        rng.shuffle(order)
        pq.write_table(table.take(pa.array(order)), path)


EDITS = [_tasks, _tasks, _camera_key, _feature_key, _dimension_names, _robot_type, _template,
         _chunk_index, _shuffled_rows]  # fmt: skip


def _hostile_run_folder(rng: random.Random, run: Path) -> None:
    """Hostile strings in a run folder a colleague shared: a column name, selection fields."""
    path = run / "episodes.parquet"
    if path.is_file() and rng.random() < 0.7:
        table = pq.read_table(path)
        names = list(table.column_names)
        names[rng.randrange(len(names))] = _hostile(rng)
        if len(set(names)) == len(names):
            pq.write_table(table.rename_columns(names), path)
    sel = run / "selection.json"
    if sel.is_file() and rng.random() < 0.7:
        doc = json.loads(sel.read_text())
        doc[rng.choice(["method", "dataset"])] = _hostile(rng)
        sel.write_text(json.dumps(doc))


# --- the report -------------------------------------------------------------------------


class _Elements(HTMLParser):
    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.elements: list[tuple[str, dict[str, str]]] = []
        self.scripts: list[tuple[dict[str, str], str]] = []
        self._script: dict[str, str] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        values = {k: v or "" for k, v in attrs}
        self.elements.append((tag, values))
        if tag == "script":
            self._script = values
            self.scripts.append((values, ""))

    def handle_data(self, data: str) -> None:
        if self._script is not None:
            attrs, text = self.scripts[-1]
            self.scripts[-1] = (attrs, text + data)

    def handle_endtag(self, tag: str) -> None:
        if tag == "script":
            self._script = None


def _check_report(path: Path, own_scripts: set[str]) -> None:
    parser = _Elements()
    parser.feed(path.read_text(encoding="utf-8"))
    csp = [a["content"] for t, a in parser.elements if a.get("http-equiv", "").lower() ==
           "content-security-policy"]  # fmt: skip
    assert len(csp) == 1, path
    assert "'unsafe-inline'" not in csp[0].split("script-src", 1)[1].split(";", 1)[0]
    for tag, attrs in parser.elements:
        assert not any(name.startswith("on") for name in attrs), (tag, attrs)
        assert tag not in ("svg", "iframe", "object", "embed", "base", "form"), (tag, attrs)
        assert tag != "img" or attrs.get("src", "").startswith(("data:", "blob:")), attrs
        assert not any("__pwn" in v or "javascript:" in v for v in attrs.values()), attrs
    for attrs, text in parser.scripts:
        assert "src" not in attrs, attrs
        if attrs.get("type", "text/javascript") in ("text/javascript", "module"):
            assert text in own_scripts, text[:200]


def _own_scripts(world: Path, tmp: Path) -> set[str]:
    """The executable scripts of a report made from clean data."""
    run = tmp / "clean-run"
    argv = ["select", str(world / "in" / "ds3"), "--budget", "0.5", "--out", str(run), "--k",
            "2", "--report", "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    parser = _Elements()
    parser.feed((run / "report.html").read_text(encoding="utf-8"))
    return {
        text
        for attrs, text in parser.scripts
        if attrs.get("type", "text/javascript") in ("text/javascript", "module")
    }


@pytest.fixture(scope="module")
def own_scripts(world: Path, tmp_path_factory: pytest.TempPathFactory) -> set[str]:
    return _own_scripts(world, tmp_path_factory.mktemp("clean"))


# --- the case ---------------------------------------------------------------------------


def _commands(rng: random.Random, root: Path, ds: Path) -> list[list[str]]:
    run = root / "out" / "run"
    steps: list[list[str]] = []
    for _ in range(rng.randint(2, 4)):
        kind = rng.choice(["inspect", "segment", "select", "select", "export", "report"])
        if kind == "inspect":
            steps.append(["inspect", str(ds)])
        elif kind == "segment":
            steps.append(["segment", str(ds), "--out", str(root / "out" / "seg")])
        elif kind == "select":
            method = rng.choice(["sieve", "sieve-plus", "random"])
            argv = ["select", str(ds), "--budget", "0.5", "--method", method, "--out", str(run)]
            argv += ["--k", "2"] if method != "random" else []
            steps.append(argv + (["--report"] if rng.random() < 0.5 else []))
        elif kind == "export":
            steps.append(["export", str(ds), "--selection", str(run / "selection.json"),
                          "--out", str(root / "out" / "subset"), "--overwrite"])  # fmt: skip
        else:
            steps.append(["report", str(run)])
    return steps


@pytest.mark.parametrize("case", range(CASES))
def test_a_hostile_dataset_or_run_folder_stays_contained(
    case: int,
    world: Path,
    own_scripts: set[str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    root = tmp_path / "w"
    shutil.copytree(world, root, symlinks=True)
    monkeypatch.chdir(root)
    rng = random.Random(7000 + case)
    ds = root / "in" / rng.choice(["ds3", "ds2"])
    edits = rng.sample(EDITS, rng.randint(1, 3))
    for edit in edits:
        edit(rng, ds)
    history = [f"{ds.name}: " + ", ".join(e.__name__ for e in edits)]
    outs = [root / "out"]
    protected = snapshot(root, outs)
    for argv in _commands(rng, root, ds):
        if argv[0] == "report" and rng.random() < 0.6:
            _hostile_run_folder(rng, root / "out" / "run")
            history.append("hostile run folder")
        argv = argv if argv[0] == "inspect" else [*argv, "--no-progress"]
        history.append(" ".join(argv))
        capsys.readouterr()
        code = main(argv)
        out, err = capsys.readouterr()
        assert code in (0, 1), (history, err)
        assert "Traceback" not in err, (history, err)
        if code == 1:
            assert len(error_lines(err, argv[0])) == 1, (history, err)
        raw = _RAW.search(out + err)
        assert raw is None, (history, repr((out + err)[max(0, raw.start() - 80) : raw.end() + 20]))
    assert snapshot(root, outs) == protected, history
    for report in (root / "out").rglob("report.html"):
        _check_report(report, own_scripts)

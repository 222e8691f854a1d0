"""Property test: no command changes a file SIEVE did not create.

Each case builds a tree of user files around, inside and beside the inputs (a user folder
with hidden files that look like temporaries, another LeRobot dataset, an RLDS folder, a
dataset whose ``data/`` is a symlink into other storage, a Hugging Face cache whose
snapshot files link into ``blobs/``, a dangling symlink), then runs a seeded random
sequence of commands (``segment``, ``embed``, ``select``, ``export``, ``report``) with
``--out`` drawn from all of those places, and the user dropping new files into SIEVE's
own outputs between commands. Afterwards every file that SIEVE did not create must be
byte-identical, every symlink must point where it did, and every command must have
exited 0 or 1 with one error line (never 3, never a traceback).

CI runs ``SIEVE_FOREIGN_CASES`` cases (default 100); ``make test-foreign`` runs 500.
"""

from __future__ import annotations

import hashlib
import os
import random
import shutil
from pathlib import Path

import pytest

from _safety import error_lines
from factories import make_dataset
from sieve.cli import main

CASES = int(os.environ.get("SIEVE_FOREIGN_CASES", "100"))
STEPS = 4
SHA = "0123456789abcdef0123456789abcdef01234567"


def _hub_cache(root: Path) -> None:
    """``root/hf/hub``: repo o/toy whose snapshot files are links into blobs/, as the
    real cache lays them out."""
    base = root / "hf" / "hub" / "datasets--o--toy"
    snap = base / "snapshots" / SHA
    make_dataset(snap, version="v3.0", n_episodes=4, lengths=[20, 24, 22, 26], with_video=False)
    (snap / ".sieve-output.json").unlink()  # a download, not something SIEVE wrote
    (base / "blobs").mkdir()
    for path in sorted(p for p in snap.rglob("*") if p.is_file()):
        data = path.read_bytes()
        blob = base / "blobs" / hashlib.sha256(data).hexdigest()
        blob.write_bytes(data)
        path.unlink()
        path.symlink_to(os.path.relpath(blob, path.parent))
    (base / "refs").mkdir()
    (base / "refs" / "main").write_text(SHA)


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The template tree, made once; each case works on a copy."""
    root = tmp_path_factory.mktemp("foreign") / "world"
    make_dataset(root / "ds", version="v3.0", n_episodes=4, lengths=[20, 24, 22, 26],
                 with_video=False)  # fmt: skip
    linked = make_dataset(root / "ds_linked", version="v2.1", n_episodes=4, with_video=False,
                          seed=1)  # fmt: skip
    (root / "storage").mkdir()
    shutil.move(linked / "data", root / "storage" / "ds_data")
    (linked / "data").symlink_to(os.path.relpath(root / "storage" / "ds_data", linked))
    make_dataset(root / "other", version="v2.1", n_episodes=2, with_video=False, seed=2)
    for name in ("ds", "ds_linked", "other"):  # the user's datasets (the factory marks them)
        (root / name / ".sieve-output.json").unlink(missing_ok=True)
    rlds = root / "rlds" / "1.0.0"
    rlds.mkdir(parents=True)
    (rlds / "dataset_info.json").write_text('{"name": "toy"}')
    (rlds / "features.json").write_text("{}")
    (rlds / "toy-train.tfrecord-00000-of-00001").write_bytes(b"\x00" * 64)
    _hub_cache(root)
    user = root / "userdir"
    (user / "sub").mkdir(parents=True)
    (user / "keep.txt").write_text("mine\n")
    (user / "sub" / "notes.md").write_text("# notes\n")
    (user / ".thesis.old-2024").mkdir()
    (user / ".thesis.old-2024" / "ch1.txt").write_text("chapter 1\n")
    (user / ".draft.tmp-12345678").write_text("draft\n")
    (user / ".notes.old-backup01").write_text("backup\n")
    (root / "thesis.txt").write_text("my thesis\n")
    (root / "sel.txt").write_text("0 2\n")
    (root / "dangling").symlink_to("nowhere-at-all")
    return root


def snapshot(root: Path) -> dict[str, str]:
    """Every file and symlink under ``root`` (relative path -> content hash or link text)."""
    out: dict[str, str] = {}
    for folder, dirs, files in os.walk(root):
        for name in files + [d for d in dirs if os.path.islink(os.path.join(folder, d))]:
            path = Path(folder) / name
            rel = path.relative_to(root).as_posix()
            if path.is_symlink():
                out[rel] = "link " + os.readlink(path)
            else:
                out[rel] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


INPUTS = ["ds", "ds_linked", "o/toy"]
TARGETS = [
    "new/a", "new/b", "new/c", "userdir", "userdir/sub", ".", "ds", "ds/meta", "ds/data",
    "ds_linked/data", "storage/ds_data", "storage", "other", "other/meta", "other/videos",
    "rlds", "rlds/1.0.0", "hf/hub/datasets--o--toy/blobs", "hf/hub/datasets--o--toy",
    "hf/hub/datasets--o--toy/snapshots/" + SHA, "thesis.txt", "other/meta/info.json",
    "dangling", "new/report.html", "new/ids.txt",
]  # fmt: skip


OWN = ["new/a", "new/b", "new/c"]


def _step(rng: random.Random, root: Path, outputs: list[Path]) -> list[str] | Path:
    """One random command line (or a folder where the user drops a file of their own).

    Half the outputs are hostile places, half new folders or SIEVE's earlier outputs (so
    that reruns, ``--overwrite`` and run folders the user added to are exercised)."""
    runs = [o for o in outputs if (o / "selection.json").is_file()]
    kind = rng.choice(["segment", "embed", "select", "select", "export", "report", "user"])
    if kind == "report" and not runs:
        kind = "select"
    given = rng.choice(INPUTS)
    src = given if given == "o/toy" else str(root / given)
    if rng.random() < 0.5:
        out = str(root / rng.choice(TARGETS))
    else:
        out = str(rng.choice([root / o for o in OWN] + outputs))
    if kind == "user":
        folders = [p for p in (root / t for t in TARGETS) if p.is_dir() and not p.is_symlink()]
        folders += [o for o in outputs if o.is_dir()]
        folders += [p for o in outputs if o.is_dir() for p in o.iterdir() if p.is_dir()]
        return rng.choice(folders)
    if kind == "segment":
        return ["segment", src, "--out", out, "--no-progress"]
    if kind == "embed":
        return ["embed", src, "--out", out, "--no-progress"]
    if kind == "select":
        method = rng.choice(["sieve", "random", "sieve-plus", "scizor"])
        budget = rng.choice(["0.5", "2"])
        argv = ["select", src, "--budget", budget, "--method", method, "--out", out,
                "--no-progress"]  # fmt: skip
        if method.startswith("sieve"):
            argv += ["--k", "2"]
        if rng.random() < 0.2:
            argv.append("--report")
        return argv
    if kind == "export":
        selections = [str(root / "sel.txt")] + [str(r / "selection.json") for r in runs]
        argv = ["export", src, "--selection", rng.choice(selections), "--out", out,
                "--no-progress", "--force"]  # fmt: skip
        if rng.random() < 0.6:
            argv.append("--overwrite")
        return argv
    argv = ["report", str(rng.choice(runs))]
    if rng.random() < 0.6:
        argv += ["--out", out if rng.random() < 0.5 else out + "/report.html"]
    if rng.random() < 0.5:
        argv.append("--overwrite")
    return argv


@pytest.mark.parametrize("case", range(CASES))
def test_foreign_files_survive_any_command_sequence(
    case: int,
    world: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    root = tmp_path / "w"
    shutil.copytree(world, root, symlinks=True)
    monkeypatch.setenv("HF_HUB_CACHE", str(root / "hf" / "hub"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.chdir(root)
    protected = snapshot(root)
    rng = random.Random(1000 + case)
    outputs: list[Path] = []
    history = []
    for _ in range(STEPS):
        step = _step(rng, root, outputs)
        if isinstance(step, Path):
            note = step / f"user-{rng.randrange(10**6)}.txt"
            note.write_text("the user's own file\n")
            protected[note.relative_to(root).as_posix()] = hashlib.sha256(
                note.read_bytes()
            ).hexdigest()
            history.append(f"user writes {note.relative_to(root)}")
            continue
        history.append(" ".join(step))
        capsys.readouterr()
        code = main(step)
        err = capsys.readouterr().err
        assert code in (0, 1), (history, err)
        assert "Traceback" not in err, (history, err)
        if code == 1:
            assert len(error_lines(err, step[0])) == 1, (history, err)
        elif step[0] != "report":
            out = Path(step[step.index("--out") + 1])
            if out not in outputs:
                outputs.append(out)
    after = snapshot(root)
    changed = {p: (h, after.get(p)) for p, h in protected.items() if after.get(p) != h}
    assert not changed, (history, changed)

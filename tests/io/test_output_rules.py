"""The cases that used to lose or mix data, one test each: user folders as --out, linked
storage, file outputs, reused run folders, presets, bad numbers, signals and messages.

Every refused command must exit 1 with one line that names the fix and leave every file it
did not create byte-identical (``_safety.tree_digest``)."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from _safety import error_lines, leftovers, tree_digest
from factories import make_dataset
from sieve.cli import main
from sieve.io.rlds.writer import write_rlds

SHA = "0123456789abcdef0123456789abcdef01234567"


@pytest.fixture(scope="module")
def ds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_dataset(
        tmp_path_factory.mktemp("rules") / "ds", version="v3.0", n_episodes=6, with_video=False
    )


def _select(ds: Path, out: Path, *extra: str) -> list[str]:
    return ["select", str(ds), "--budget", "0.5", "--k", "2", "--out", str(out),
            "--no-progress", *extra]  # fmt: skip


def _refused(capsys: pytest.CaptureFixture[str], argv: list[str], *needles: str) -> str:
    capsys.readouterr()
    assert main(argv) == 1, argv
    lines = error_lines(capsys.readouterr().err, argv[0])
    assert len(lines) == 1, lines
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def _user_dir(path: Path) -> Path:
    (path / "sub").mkdir(parents=True)
    (path / "keep.txt").write_text("x\n")
    (path / "sub" / "notes.md").write_text("notes\n")
    return path


# -- 1. a user folder given as --out ---------------------------------------------------------


def test_user_folder_as_out_is_refused_and_survives_overwrite(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    user = _user_dir(tmp_path / "userdir")
    before = tree_digest(user)
    _refused(capsys, _select(ds, user), "already holds files SIEVE did not write")
    sel = tmp_path / "sel.txt"
    sel.write_text("0 1\n")
    export = ["export", str(ds), "--selection", str(sel), "--out", str(user), "--overwrite",
              "--no-progress"]  # fmt: skip
    _refused(capsys, export, "was not written by SIEVE")
    assert tree_digest(user) == before
    assert not (user / ".sieve-output.json").exists()
    # `cd proj; sieve select ../DS --out .`
    monkeypatch.chdir(user)
    _refused(capsys, _select(ds, Path(".")), "already holds files SIEVE did not write")
    assert tree_digest(user) == before


def test_out_inside_another_dataset_or_rlds_is_refused(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    other = make_dataset(tmp_path / "other", version="v2.1", n_episodes=2, with_video=False)
    rlds = write_rlds(
        tmp_path / "tfds",
        "toy",
        {"train": [_rlds_episode(10, 0), _rlds_episode(12, 1)]},
        step_features=RLDS_STEPS,
    )
    before = tree_digest(tmp_path)
    for out in [other / "meta", other / "videos", other / "data" / "x", rlds]:
        _refused(capsys, ["segment", str(ds), "--out", str(out), "--no-progress"], "dataset")
    sel = tmp_path / "sel.txt"
    sel.write_text("0\n")
    export = ["export", str(ds), "--selection", str(sel), "--out", str(rlds), "--overwrite",
              "--no-progress"]  # fmt: skip
    _refused(capsys, export, "RLDS dataset")
    after = tree_digest(tmp_path)
    after.pop("sel.txt")
    assert after == before


# -- 2. inputs are storage, not names --------------------------------------------------------


def test_symlinked_data_folder_is_part_of_the_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = make_dataset(tmp_path / "ds", version="v3.0", n_episodes=4, with_video=False)
    storage = tmp_path / "disk2" / "ds_data"
    storage.parent.mkdir()
    shutil.move(src / "data", storage)
    (src / "data").symlink_to(storage)
    before = tree_digest(storage)
    for out in [storage, storage / "chunk-000", storage.parent]:
        _refused(capsys, ["segment", str(src), "--out", str(out), "--no-progress"], "input dataset")
    assert tree_digest(storage) == before


def _hub(tmp_path: Path) -> Path:
    base = tmp_path / "hub" / "datasets--o--toy"
    snap = base / "snapshots" / SHA
    make_dataset(snap, version="v3.0", n_episodes=4, with_video=False)
    (snap / ".sieve-output.json").unlink()  # a download, not something SIEVE wrote
    (base / "blobs").mkdir()
    for path in sorted(p for p in snap.rglob("*") if p.is_file()):
        blob = base / "blobs" / hashlib.sha256(path.read_bytes()).hexdigest()
        blob.write_bytes(path.read_bytes())
        path.unlink()
        path.symlink_to(os.path.relpath(blob, path.parent))
    (base / "refs").mkdir()
    (base / "refs" / "main").write_text(SHA)
    return base


def test_hub_cache_blobs_are_part_of_the_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    base = _hub(tmp_path)
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    before = tree_digest(base)
    for out in [base / "blobs", base, base / "refs", tmp_path / "hub"]:
        _refused(capsys, ["segment", "o/toy", "--out", str(out), "--no-progress"])
    sel = tmp_path / "sel.txt"
    sel.write_text("0 1\n")
    export = ["export", "o/toy", "--selection", str(sel), "--out", str(base / "blobs"),
              "--overwrite", "--no-progress"]  # fmt: skip
    _refused(capsys, export)
    assert tree_digest(base) == before
    assert main(["inspect", "o/toy"]) == 0  # the repo id still opens


def test_hub_cache_damage_says_redownload(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    base = _hub(tmp_path)
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    _refused(capsys, ["inspect", "o/toy", "--allow-download"], "HF_HUB_OFFLINE")
    blob = next((base / "blobs").iterdir())
    blob.unlink()
    _refused(capsys, ["inspect", "o/toy"], "missing blob", "huggingface-cli download")
    (base / "refs" / "main").write_text("")
    _refused(capsys, ["inspect", "o/toy"], "is empty", "huggingface-cli download")


def _bind_mount(source: Path, target: Path) -> bool:
    if os.geteuid() != 0 or shutil.which("mount") is None:
        return False
    target.mkdir(parents=True)
    done = subprocess.run(["mount", "--bind", str(source), str(target)], capture_output=True)
    return done.returncode == 0


def test_bind_mounted_input_is_recognised(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = make_dataset(tmp_path / "ds", version="v3.0", n_episodes=4, with_video=False)
    alias = tmp_path / "alias"
    if not _bind_mount(src, alias):
        pytest.skip("bind mounts need root and mount(8) with CAP_SYS_ADMIN; not available here")
    try:
        before = tree_digest(src)
        for out in [alias, alias / "meta", alias / "new"]:
            _refused(capsys, ["segment", str(src), "--out", str(out), "--no-progress"])
        assert tree_digest(src) == before
    finally:
        subprocess.run(["umount", str(alias)], check=False)


# -- 4. file outputs -------------------------------------------------------------------------


def test_file_outputs_need_overwrite_and_must_be_sieves(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    assert main(_select(ds, run)) == 0
    thesis = tmp_path / "thesis.txt"
    thesis.write_text("years of work\n")
    other = make_dataset(tmp_path / "other", version="v2.1", n_episodes=2, with_video=False)
    before = tree_digest(tmp_path / "other")
    _refused(capsys, ["report", str(run), "--out", str(thesis)], "not written by SIEVE")
    _refused(capsys, ["report", str(run), "--out", str(thesis), "--overwrite"],
             "not written by SIEVE")  # fmt: skip
    _refused(capsys, ["report", str(run), "--out", str(other / "meta" / "tasks.jsonl")],
             "LeRobot dataset")  # fmt: skip
    assert thesis.read_text() == "years of work\n"
    assert tree_digest(tmp_path / "other") == before
    page = tmp_path / "page.html"
    assert main(["report", str(run), "--out", str(page)]) == 0
    _refused(capsys, ["report", str(run), "--out", str(page)], "--overwrite")
    assert main(["report", str(run), "--out", str(page), "--overwrite"]) == 0
    assert main(["report", str(run)]) == 0  # the run's own report.html: part of the run
    assert main(["report", str(run)]) == 0


# -- 5. a run folder holds one run -----------------------------------------------------------


def test_rerun_replaces_the_previous_run_and_keeps_user_files(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "R"
    assert main(_select(ds, run, "--report")) == 0
    assert (run / "report.html").is_file()
    (run / "my-notes.txt").write_text("mine\n")
    assert main(["select", str(ds), "--budget", "1", "--out", str(run), "--method", "scizor",
                 "--no-progress"]) == 0  # fmt: skip
    assert not (run / "report.html").exists()  # it described the previous run
    assert (run / "frame_mask.parquet").is_file()
    assert main(["select", str(ds), "--budget", "2", "--out", str(run), "--method", "random",
                 "--no-progress"]) == 0  # fmt: skip
    assert not (run / "frame_mask.parquet").exists()
    assert json.loads((run / "selection.json").read_text())["budget_episodes"] == 2
    assert (run / "my-notes.txt").read_text() == "mine\n"
    before = tree_digest(run)
    _refused(capsys, ["embed", str(ds), "--out", str(run), "--no-progress"],
             "holds the output of `sieve select`")  # fmt: skip
    _refused(capsys, ["segment", str(ds), "--out", str(run), "--no-progress"],
             "holds the output of `sieve select`")  # fmt: skip
    assert tree_digest(run) == before
    assert main(["report", str(run)]) == 0


def test_a_user_file_with_an_output_name_is_not_replaced(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "R"
    assert main(_select(ds, run)) == 0
    (run / "skipped.json").unlink(missing_ok=True)
    (run / "skipped.json").write_text("the user's\n")  # a name SIEVE would write
    _refused(capsys, _select(ds, run, "--skip-bad"), "skipped.json", "not written by SIEVE")
    assert (run / "skipped.json").read_text() == "the user's\n"


def test_overwrite_refuses_an_export_the_user_added_to(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sel = tmp_path / "sel.txt"
    sel.write_text("0 1\n")
    out = tmp_path / "subset"
    export = ["export", str(ds), "--selection", str(sel), "--out", str(out), "--no-progress"]
    assert main(export) == 0
    (out / "meta" / "my_labels.csv").write_text("ep,label\n")
    _refused(capsys, [*export, "--overwrite"], "my_labels.csv")
    assert (out / "meta" / "my_labels.csv").is_file()
    (out / "meta" / "my_labels.csv").unlink()
    assert main([*export, "--overwrite"]) == 0


# -- 6. a preset never replaces an explicit flag ----------------------------------------------


def test_explicit_flag_is_not_replaced_by_a_preset(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "R"
    _refused(capsys, _select(ds, out, "--method", "sieve-plus", "--min-support", "0.3"),
             "--min-support", "sieve-plus")  # fmt: skip
    _refused(capsys, _select(ds, out, "--method", "sieve-within-coverage", "--within", "medoid"),
             "--within")  # fmt: skip
    assert main(_select(ds, out, "--method", "sieve-plus", "--min-support", "0.05")) == 0
    assert json.loads((out / "selection.json").read_text())["config"]["min_support"] == 0.05


# -- 7 and 8. inputs that used to crash or be accepted wrongly -------------------------------

RLDS_STEPS = {
    "observation/state": ("float32", (8,)),
    "action": ("float32", (4,)),
    "is_first": ("bool", ()),
    "is_last": ("bool", ()),
    "language_instruction": ("text", ()),
}


def _rlds_episode(length: int, seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    flags = np.zeros(length, dtype=bool)
    action = rng.normal(size=(length, 4)).astype(np.float32)
    action[:, -1] = np.where(np.arange(length) % 8 < 4, -1.0, 1.0)
    return {
        "steps": {
            "observation/state": rng.normal(size=(length, 8)).astype(np.float32),
            "action": action,
            "is_first": np.r_[True, flags[1:]],
            "is_last": np.r_[flags[1:], True],
            "language_instruction": ["pick"] * length,
        }
    }


def test_bad_numbers_and_selections_exit_1(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rlds = write_rlds(tmp_path / "tfds", "toy",
                      {"train": [_rlds_episode(16, i) for i in range(4)]},
                      step_features=RLDS_STEPS)  # fmt: skip
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 100_000 + "]" * 100_000)
    _refused(capsys, ["export", str(ds), "--selection", str(deep)], "nested too deeply")
    _refused(capsys, _select(ds, tmp_path / "a", "--episodes=0-99999999999999999999"),
             "larger than any episode index")  # fmt: skip
    run = tmp_path / "run"
    assert main(_select(ds, run)) == 0
    (run / "selection.json").write_text('{"selected_episodes": [0, 1')
    _refused(capsys, ["report", str(run)], "selection.json")
    sel = tmp_path / "sel.txt"
    sel.write_text("0\n")
    for fps in ["0", "-1", "nan", "inf", "1e308"]:
        _refused(capsys, ["export", str(rlds), "--selection", str(sel), "--fps", fps], "--fps")
        _refused(capsys, ["inspect", str(rlds), "--fps", fps], "--fps")
        _refused(capsys, ["select", str(rlds), "--budget", "0.5", "--fps", fps, "--out",
                          str(tmp_path / "r"), "--no-progress"], "--fps")  # fmt: skip
    for value in ["nan", "inf", "-1", "1e308"]:
        _refused(capsys, _select(ds, tmp_path / "q", "--method", "sieve", "--quality", value),
                 "--quality")  # fmt: skip
    # the rate assumed for RLDS is part of its fingerprint
    for fps in ("5", "15"):
        argv = ["select", str(rlds), "--budget", "0.5", "--fps", fps, "--k", "2", "--gripper",
                "action[-1]", "--out", str(tmp_path / f"f{fps}"), "--no-progress"]  # fmt: skip
        assert main(argv) == 0
    prints = [json.loads((tmp_path / r / "selection.json").read_text())["dataset"]["fingerprint"]
              for r in ("f5", "f15")]  # fmt: skip
    assert prints[0] != prints[1]


def test_huge_episode_range_is_handled_as_a_range(ds: Path, tmp_path: Path) -> None:
    from sieve.io.input_checks import kept_episodes

    with pytest.raises(Exception, match="leave no episode"):
        kept_episodes(range(10), exclude="0-5000000")
    tracemalloc.start()
    keep = kept_episodes(range(100_000), exclude="10-5000000")
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert keep == list(range(10))
    assert peak < 20 << 20, peak  # ranges, not five million integers
    assert main(_select(ds, tmp_path / "r", "--exclude-episodes=4-5000000")) == 0
    doc = json.loads((tmp_path / "r" / "selection.json").read_text())
    assert doc["dataset"]["episodes_used"] == 4


# -- 9. signals and limits -------------------------------------------------------------------


def _spawn(argv: list[str]) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([sys.executable, "-m", "sieve", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)  # fmt: skip


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signals_give_one_line_and_leave_nothing(
    ds: Path, tmp_path: Path, sig: signal.Signals, code: int
) -> None:
    rng = np.random.default_rng(int(sig))
    for delay in sorted(rng.uniform(0.05, 2.5, size=3)):
        out = tmp_path / f"run-{delay:.2f}"
        proc = _spawn(_select(ds, out, "--method", "sieve"))
        time.sleep(float(delay))
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
        if proc.returncode == -sig:
            # ended by the signal itself (a shell shows the same 128 + N): while the
            # interpreter started or shut down, outside SIEVE's code. Then nothing was
            # written, or the run had finished, or it said it was interrupted; never a
            # traceback, never a temporary left
            assert "Traceback" not in err, err
            finished = (out / "selection.json").is_file()
            said = err.strip().splitlines()[-1:] == ["sieve select: interrupted"]
            assert finished or said or (err == "" and not out.exists()), err
            if finished:
                json.loads((out / "selection.json").read_text())
            assert leftovers(out) == []
            continue
        assert proc.returncode in (0, code), (delay, err)
        assert "Traceback" not in err, err
        if proc.returncode == code:
            assert err.strip().splitlines()[-1].startswith("sieve select: interrupted"), err
        assert leftovers(out) == [], (delay, leftovers(out))
        assert main(_select(ds, out)) == 0  # a rerun takes the folder over


def test_long_names_and_normal_modes(ds: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    assert main(["segment", str(ds), "--out", str(run), "--no-progress"]) == 0
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE((run / "segments.parquet").stat().st_mode) == 0o666 & ~umask
    sel_run = tmp_path / "sel"
    assert main(_select(ds, sel_run)) == 0
    name = "r" * 245 + ".html"  # 250 characters: a valid name
    assert main(["report", str(sel_run), "--out", str(tmp_path / name)]) == 0
    sel = tmp_path / "keep.txt"
    sel.write_text("0 1\n")
    assert main(["export", str(ds), "--selection", str(sel), "--out", str(tmp_path / ("e" * 250)),
                 "--no-progress"]) == 0  # fmt: skip
    assert leftovers(tmp_path) == []


# -- 10. messages that say what to do ---------------------------------------------------------


def test_messages_name_the_fix(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    link = tmp_path / "dangling"
    link.symlink_to(tmp_path / "nowhere")
    _refused(capsys, _select(ds, link), "symlink", "does not exist")
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    _refused(capsys, _select(ds, loop), "symlink")
    _refused(capsys, _select(ds, tmp_path / "x", "--episodes", "@."), "is a directory")
    bom = tmp_path / "bom.json"
    bom.write_bytes(b"\xef\xbb\xbf[0, 2]")
    assert main(["export", str(ds), "--selection", str(bom)]) == 0
    tf = tmp_path / "half_rlds"
    tf.mkdir()
    (tf / "toy-train.tfrecord-00000-of-00001").write_bytes(b"\x00" * 16)
    _refused(capsys, ["inspect", str(tf)], "TFRecord", "dataset_info.json")
    _refused(capsys, ["select", "--budget", "0.5", "--out", str(tmp_path / "y"), "--bogus"],
             "unrecognized arguments", "--help")  # fmt: skip


def test_inspect_into_a_closed_pipe_is_quiet(ds: Path) -> None:
    proc = subprocess.run(
        f"{sys.executable} -m sieve inspect {ds} | head -c 10 > /dev/null",
        shell=True, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert "Broken pipe" not in proc.stderr
    assert "Traceback" not in proc.stderr


def test_gripper_threshold_outside_the_signal_warns(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    assert main(["segment", str(ds), "--out", str(tmp_path / "s"), "--gripper-threshold",
                 "1000", "--no-progress"]) == 0  # fmt: skip
    assert "outside the gripper signal's range" in caplog.text


def test_mix_names_a_label_once() -> None:
    from sieve.errors import ConfigError
    from sieve.sim.quality import parse_mix

    with pytest.raises(ConfigError, match="twice"):
        parse_mix("clean=0.5,clean=0.5")


def _numeric_flags() -> list[tuple[str, str]]:
    """(subcommand, flag) for every option whose value is an int or a float."""
    import argparse

    from sieve.cli import _SUBPARSERS, build_parser

    build_parser()
    found = []
    for command, parser in _SUBPARSERS.items():
        if command in ("bench", "generate"):
            continue  # they need the bench / sim extras; their options share the same check
        for action in parser._actions:
            if (
                action.type in (int, float)
                and action.option_strings
                and not isinstance(action, argparse._HelpAction)
            ):
                found.append((command, action.option_strings[0]))
    return sorted(set(found))


@pytest.mark.parametrize(("command", "flag"), _numeric_flags())
def test_every_numeric_option_rejects_bad_numbers(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], command: str, flag: str
) -> None:
    run = tmp_path / "run"
    assert main(_select(ds, run)) == 0
    base = {
        "inspect": ["inspect", str(ds)],
        "segment": ["segment", str(ds), "--out", str(tmp_path / "o"), "--no-progress"],
        "embed": ["embed", str(ds), "--out", str(tmp_path / "o"), "--no-progress"],
        "select": _select(ds, tmp_path / "o"),
        "export": ["export", str(ds), "--selection", str(run / "selection.json")],
        "report": ["report", str(run), "--out", str(tmp_path / "r.html")],
    }[command]
    for value in ["nan", "inf", "-inf", "1e308", "-1", "0"]:
        capsys.readouterr()
        code = main([*base, f"{flag}={value}"])
        err = capsys.readouterr().err
        assert code in (0, 1), (flag, value, err)
        assert "Traceback" not in err
        if value in ("nan", "inf", "-inf", "1e308"):
            assert code == 1, (flag, value)
        if code == 1:
            lines = error_lines(err, command)
            assert len(lines) == 1, (flag, value, err)


def test_a_full_disk_is_named_with_the_path(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import errno

    import pyarrow.parquet as pq

    def full(*args: object, **kwargs: object) -> None:
        raise OSError(errno.ENOSPC, "Error writing bytes to file")

    monkeypatch.setattr(pq, "write_table", full)
    out = tmp_path / "seg"
    line = _refused(capsys, ["segment", str(ds), "--out", str(out), "--no-progress"],
                    "disk is full", "choose an --out on another disk")  # fmt: skip
    assert "cannot access" not in line
    assert leftovers(out) == []


# -- 10. a symlink given as --out is followed, never replaced ----------------------------------


def test_a_symlinked_run_folder_is_written_through(ds: Path, tmp_path: Path) -> None:
    """segment, embed and select write into the target of a linked --out; the link stays."""
    for command in ("segment", "embed", "select"):
        target = tmp_path / f"{command}-target"
        target.mkdir()
        link = tmp_path / f"{command}-link"
        link.symlink_to(target)
        argv = [command, str(ds), "--out", str(link), "--no-progress"]
        if command == "select":
            argv = _select(ds, link)
        for _ in range(2):  # a new folder, then a rerun into it
            assert main(argv) == 0, command
            assert link.is_symlink()
            assert os.readlink(link) == str(target)
            assert (target / ".sieve-output.json").is_file()
            assert leftovers(tmp_path) == []
        assert not (target / ".sieve-lock").exists()


def test_export_overwrite_through_a_symlink_replaces_its_target(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sieve.io.dispatch import open_dataset

    target = tmp_path / "disk2" / "subset"
    target.parent.mkdir()
    link = tmp_path / "current"
    link.symlink_to(target)
    for out, keep, n in ((target, "0 1 2\n", 3), (link, "4 5\n", 2), (link, "1\n", 1)):
        sel = tmp_path / "sel.txt"
        sel.write_text(keep)
        argv = ["export", str(ds), "--selection", str(sel), "--out", str(out), "--overwrite",
                "--no-progress"]  # fmt: skip
        assert main(argv) == 0
        assert link.is_symlink()
        assert os.readlink(link) == str(target)
        with open_dataset(target) as reader:
            assert reader.num_episodes == n
        assert leftovers(tmp_path) == []
    sorted_names = sorted(p.name for p in tmp_path.iterdir())
    assert sorted_names == ["current", "disk2", "sel.txt"]


def test_report_through_a_symlink_replaces_its_target(ds: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    assert main(_select(ds, run)) == 0
    page = tmp_path / "pages" / "page.html"
    page.parent.mkdir()
    assert main(["report", str(run), "--out", str(page)]) == 0
    link = tmp_path / "latest.html"
    link.symlink_to(page)
    first = page.stat().st_ino
    assert main(["report", str(run), "--out", str(link), "--overwrite"]) == 0
    assert link.is_symlink()
    assert os.readlink(link) == str(page)
    assert page.stat().st_ino != first  # the target was replaced (atomically)
    assert b'<meta name="generator" content="sieve ' in page.read_bytes()[:4096]
    assert leftovers(tmp_path) == []


# -- 11. storage: links out of another dataset, the hub cache, templates -----------------------


def test_a_symlink_out_of_another_dataset_does_not_hide_it(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    other = make_dataset(tmp_path / "other", version="v3.0", n_episodes=2, with_video=False)
    disk2 = tmp_path / "disk2"
    disk2.mkdir()
    shutil.move(other / "data", disk2 / "data")
    (other / "data").symlink_to(disk2 / "data")
    before = tree_digest(disk2)
    for out in [other / "data" / "new", other / "data"]:
        _refused(capsys, ["segment", str(ds), "--out", str(out), "--no-progress"],
                 f"LeRobot dataset {other}")  # fmt: skip
    assert tree_digest(disk2) == before


def test_the_hub_cache_is_not_an_output(
    ds: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    for var in ("HF_HUB_CACHE", "HUGGINGFACE_HUB_CACHE", "HF_HOME", "XDG_CACHE_HOME"):
        monkeypatch.delenv(var, raising=False)
    home = tmp_path / "home"
    monkeypatch.setenv("HOME", str(home))
    caches = {
        "HF_HUB_CACHE": tmp_path / "hubcache",
        "HF_HOME": tmp_path / "hfhome",
        "": home / ".cache" / "huggingface" / "hub",
    }
    for var, where in caches.items():
        hub = where / "hub" if var == "HF_HOME" else where
        (hub / "models--o--m" / "blobs").mkdir(parents=True)
        with monkeypatch.context() as env:
            if var:
                env.setenv(var, str(where))
            for out in [hub / "run", hub / "models--o--m" / "x", hub]:
                _refused(capsys, _select(ds, out), "Hugging Face hub cache", str(hub))
            link = tmp_path / "link-into-cache"
            link.symlink_to(hub)
            _refused(capsys, _select(ds, link / "run"), "Hugging Face hub cache")
            link.unlink()
        assert sorted(p.name for p in hub.iterdir()) == ["models--o--m"]


def test_files_a_template_reads_outside_the_dataset_are_its_storage(tmp_path: Path) -> None:
    from sieve.io.storage import input_locations, overlaps

    src = make_dataset(tmp_path / "ds", version="v3.0", n_episodes=3, with_video=False)
    shared = tmp_path / "shared"
    shared.mkdir()
    shutil.move(src / "data", shared / "data")
    info_path = src / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["data_path"] = "../shared/" + info["data_path"]
    info_path.write_text(json.dumps(info))
    places = input_locations(src)
    data_file = next((shared / "data").rglob("*.parquet"))
    assert any(loc.path == data_file.resolve() for loc in places)
    assert overlaps(shared, places) is not None  # replacing it would delete an input file
    assert overlaps(data_file, places) is not None
    assert overlaps(tmp_path / "elsewhere", places) is None

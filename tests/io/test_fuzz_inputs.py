"""Seeded fuzzing of every input a command reads.

Each case corrupts one copy of a small real dataset (or a features parquet, or a
selection file) in a seeded way, then runs CLI commands on it in-process. Every run must
either succeed with a result that checks out against the inputs, or exit 1 with exactly
one ``sieve CMD: error: ...`` line: never a traceback, never an unexpected-error exit (3),
and never a changed input. Each test prints its counts (``pytest -s`` shows them).
"""

from __future__ import annotations

import collections
import json
import shutil
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from _safety import error_lines, tree_digest
from factories import DEFAULT_CAMERA, make_dataset
from sieve.cli import EXIT_INTERNAL, main
from sieve.features.table import SegmentFeatures
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot import layout
from sieve.stages.segmentation import read_segments

SEED = 20261215
KEEP = [0, 2, 4]  # the episodes of the plain selection list

Mutator = Callable[[Path, np.random.Generator], str]


# --- byte-level corruptions ---------------------------------------------------------------
def _flip(path: Path, rng: np.random.Generator) -> str:
    data = bytearray(path.read_bytes())
    n = int(rng.integers(1, 9))
    lo = len(data) // 8  # mostly past the header: data pages / packets
    for pos in rng.integers(lo, max(lo + 1, len(data) - 8), size=n):
        data[int(pos)] ^= int(rng.integers(1, 256))
    path.write_bytes(bytes(data))
    return f"flip {n} bytes"


def _truncate(path: Path, rng: np.random.Generator) -> str:
    data = path.read_bytes()
    cut = int(rng.integers(0, max(1, len(data))))
    path.write_bytes(data[:cut])
    return f"truncate at {cut}/{len(data)}"


def _zero_range(path: Path, rng: np.random.Generator) -> str:
    data = bytearray(path.read_bytes())
    start = int(rng.integers(0, max(1, len(data) - 1)))
    stop = min(len(data), start + int(rng.integers(1, 512)))
    data[start:stop] = bytes(stop - start)
    path.write_bytes(bytes(data))
    return f"zero bytes {start}:{stop}"


def _garbage(path: Path, rng: np.random.Generator) -> str:
    size = int(rng.integers(0, 2048))
    path.write_bytes(rng.integers(0, 256, size=size, dtype=np.uint8).tobytes())
    return f"replace with {size} random bytes"


BYTE_MUTATORS: list[Mutator] = [_flip, _truncate, _zero_range, _garbage]


# --- structured corruptions ---------------------------------------------------------------
BAD_VALUES: list[Any] = [None, -1, 0, "x", [], {}, 1e309, True, "v9.9", [1, "a"]]


def _json_edit(path: Path, rng: np.random.Generator) -> str:
    doc = json.loads(path.read_text())
    choice = int(rng.integers(0, 4))
    if choice == 0 and isinstance(doc, dict) and doc:
        key = sorted(doc)[int(rng.integers(0, len(doc)))]
        del doc[key]
        what = f"delete key {key!r}"
    elif choice == 1 and isinstance(doc, dict) and doc:
        key = sorted(doc)[int(rng.integers(0, len(doc)))]
        doc[key] = BAD_VALUES[int(rng.integers(0, len(BAD_VALUES)))]
        what = f"set {key!r} = {doc[key]!r}"
    elif choice == 2 and isinstance(doc, dict) and isinstance(doc.get("features"), dict):
        feats = doc["features"]
        name = sorted(feats)[int(rng.integers(0, len(feats)))]
        field = ["dtype", "shape", "names", None][int(rng.integers(0, 4))]
        if field is None:
            del feats[name]
            what = f"delete feature {name!r}"
        else:
            feats[name][field] = BAD_VALUES[int(rng.integers(0, len(BAD_VALUES)))]
            what = f"feature {name!r}.{field} = {feats[name][field]!r}"
    else:
        doc = BAD_VALUES[int(rng.integers(0, len(BAD_VALUES)))]
        what = f"whole document = {doc!r}"
    path.write_text(json.dumps(doc))
    return what


def _parquet_edit(path: Path, rng: np.random.Generator) -> str:
    """Change one column of a parquet table the way broken converters do."""
    table = pq.read_table(path)
    names = [n for n in table.column_names]
    name = names[int(rng.integers(0, len(names)))]
    col = table.column(name)
    choice = int(rng.integers(0, 5))
    if choice == 0:
        table = table.drop_columns([name])
        what = f"drop column {name!r}"
    elif choice == 1 and (pa.types.is_integer(col.type) or pa.types.is_floating(col.type)):
        values = col.to_numpy().astype(np.float64)
        i = int(rng.integers(0, len(values)))
        values[i] = [np.nan, -1, 10**6, 0][int(rng.integers(0, 4))]
        new = (
            pa.array(values).cast(col.type, safe=False)
            if not np.isnan(values[i])
            else pa.array(values)
        )
        table = table.set_column(names.index(name), name, new)
        what = f"{name}[{i}] = {values[i]}"
    elif (choice == 2 and pa.types.is_list(col.type)) or pa.types.is_fixed_size_list(col.type):
        flat = np.asarray(
            col.combine_chunks().flatten().to_numpy(zero_copy_only=False), dtype=np.float32
        )
        flat = flat.copy()
        flat[int(rng.integers(0, len(flat)))] = [np.nan, np.inf][int(rng.integers(0, 2))]
        width = len(flat) // len(col)
        new = pa.FixedSizeListArray.from_arrays(pa.array(flat), width)
        table = table.set_column(names.index(name), name, new)
        what = f"non-finite value in {name!r}"
    elif choice == 3:
        table = table.set_column(
            names.index(name), name, pa.array([f"s{i}" for i in range(len(col))])
        )
        what = f"column {name!r} becomes strings"
    else:
        keep = int(rng.integers(0, max(1, table.num_rows)))
        table = table.slice(0, keep)
        what = f"keep the first {keep} rows"
    pq.write_table(table, path)
    return what


def _jsonl_edit(path: Path, rng: np.random.Generator) -> str:
    lines = path.read_text().splitlines()
    i = int(rng.integers(0, len(lines)))
    choice = int(rng.integers(0, 3))
    if choice == 0:
        del lines[i]
        what = f"delete line {i}"
    elif choice == 1:
        lines[i] = lines[i][: len(lines[i]) // 2]
        what = f"cut line {i}"
    else:
        row = json.loads(lines[i])
        key = sorted(row)[int(rng.integers(0, len(row)))]
        row[key] = BAD_VALUES[int(rng.integers(0, len(BAD_VALUES)))]
        lines[i] = json.dumps(row)
        what = f"line {i}: {key} = {row[key]!r}"
    path.write_text("\n".join(lines) + "\n")
    return what


# --- the world ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def pristine(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("fuzz")
    v3 = make_dataset(base / "v3", version="v3.0", n_episodes=6, lengths=[16] * 6, seed=5)
    v2 = make_dataset(base / "v2", version="v2.1", n_episodes=6, lengths=[16] * 6, seed=6)
    emb = base / "emb"
    assert main(["embed", str(v3), "--out", str(emb), "--no-progress"]) == 0
    run = base / "run"
    argv = ["select", str(v3), "--budget", "3", "--k", "2", "--out", str(run), "--no-progress"]
    assert main(argv) == 0
    keep = base / "keep.txt"
    keep.write_text(" ".join(map(str, KEEP)) + "\n")
    return {"v3": v3, "v2": v2, "emb": emb, "run": run, "keep": keep, "base": base}


class Tally:
    def __init__(self) -> None:
        self.counts: collections.Counter[str] = collections.Counter()
        self.failures: list[str] = []

    def report(self, name: str) -> None:
        c = self.counts
        print(
            f"\nfuzz {name}: cases {c['cases']}, runs {c['runs']}, successes {c['ok']},"
            f" clean refusals {c['refused']}, tracebacks {c['traceback']},"
            f" sources changed {c['changed']}, wrong results {c['wrong']}"
        )
        assert not self.failures, "\n".join(self.failures[:20])


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int | None, str, str]:
    capsys.readouterr()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # as on the command line: warnings are not errors
        try:
            rc: int | None = main(argv)
        except BaseException as exc:  # anything escaping main() is a traceback
            captured = capsys.readouterr()
            return None, captured.out, f"{captured.err}\nescaped: {type(exc).__name__}: {exc}"
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def _check_run(
    tally: Tally,
    label: str,
    argv: list[str],
    inputs: list[Path],
    verify: Callable[[], str | None],
    capsys: pytest.CaptureFixture[str],
) -> None:
    before = {str(p): tree_digest(p) if p.is_dir() else p.read_bytes() for p in inputs}
    rc, _out, err = _run(argv, capsys)
    tally.counts["runs"] += 1
    after = {str(p): tree_digest(p) if p.is_dir() else p.read_bytes() for p in inputs}
    if after != before:
        tally.counts["changed"] += 1
        tally.failures.append(f"{label}: {argv[0]} changed its input")
    if rc is None or rc == EXIT_INTERNAL or "Traceback" in err:
        tally.counts["traceback"] += 1
        tally.failures.append(f"{label}: {' '.join(argv[:2])} -> rc {rc}: {err.strip()[-400:]}")
    elif rc == 0:
        problem = verify()
        if problem:
            tally.counts["wrong"] += 1
            tally.failures.append(f"{label}: {argv[0]} succeeded with a wrong result: {problem}")
        else:
            tally.counts["ok"] += 1
    elif rc == 1 and len(error_lines(err, argv[0])) == 1:
        tally.counts["refused"] += 1
    else:
        tally.counts["traceback"] += 1
        tally.failures.append(f"{label}: rc {rc}, not one error line: {err.strip()[-400:]}")


# --- what a successful run must satisfy ---------------------------------------------------
def _verify_segments(out: Path, root: Path) -> Callable[[], str | None]:
    def check() -> str | None:
        table = read_segments(out / "segments.parquet", reader=open_dataset(root))
        return None if table.num_rows else "no segments"

    return check


def _verify_selection(out: Path, root: Path | None, pool: list[int] | None = None):  # type: ignore[no-untyped-def]
    def check() -> str | None:
        doc = json.loads((out / "selection.json").read_text())
        episodes = pool if pool is not None else open_dataset(root).episode_indices.tolist()  # type: ignore[arg-type]
        chosen = doc["selected_episodes"]
        if not set(chosen) <= set(episodes):
            return f"selected {chosen} outside the pool {episodes}"
        if len(chosen) != doc["budget_episodes"]:
            return f"{len(chosen)} selected for a budget of {doc['budget_episodes']}"
        return None

    return check


def _verify_export(out: Path, root: Path, episodes: list[int]) -> Callable[[], str | None]:
    def check() -> str | None:
        new, src = open_dataset(out), open_dataset(root)
        if new.num_episodes != len(episodes):
            return f"{new.num_episodes} episodes exported, {len(episodes)} asked"
        for i, ep in enumerate(sorted(episodes)):
            a, b = new.read_episode(i), src.read_episode(ep)
            for key in b:
                if key in a and not np.array_equal(a[key], b[key], equal_nan=True):
                    return f"episode {ep} column {key} differs from the source"
        return None

    return check


def _dataset_commands(
    root: Path, work: Path, rng: np.random.Generator
) -> list[tuple[list[str], Callable[[], str | None]]]:
    keep = work / "keep.txt"
    keep.write_text(" ".join(map(str, KEEP)))
    all_cmds = [
        (["inspect", str(root)], lambda: None),
        (
            ["segment", str(root), "--out", str(work / "seg"), "--no-progress"],
            _verify_segments(work / "seg", root),
        ),
        (
            [
                "select",
                str(root),
                "--budget",
                "3",
                "--k",
                "2",
                "--out",
                str(work / "sel"),
                "--no-progress",
            ],
            _verify_selection(work / "sel", root),
        ),
        (
            [
                "export",
                str(root),
                "--selection",
                str(keep),
                "--out",
                str(work / "sub"),
                "--no-progress",
            ],
            _verify_export(work / "sub", root, KEEP),
        ),
    ]
    picks = rng.choice(len(all_cmds), size=2, replace=False)
    return [all_cmds[int(i)] for i in picks]


# --- the suites ---------------------------------------------------------------------------
def _dataset_targets(version: str) -> list[tuple[str, list[Mutator]]]:
    if version == "v3.0":
        return [
            (layout.INFO_PATH, [*BYTE_MUTATORS, _json_edit, _json_edit]),
            (layout.episodes_path_v3(0, 0), [*BYTE_MUTATORS, _parquet_edit, _parquet_edit]),
            (layout.data_path_v3(0, 0), [*BYTE_MUTATORS, _parquet_edit, _parquet_edit]),
            (layout.TASKS_PARQUET, [_truncate, _parquet_edit]),
        ]
    return [
        (layout.INFO_PATH, [*BYTE_MUTATORS, _json_edit, _json_edit]),
        ("meta/episodes.jsonl", [_truncate, _flip, _jsonl_edit, _jsonl_edit, _jsonl_edit]),
        ("data/chunk-000/episode_000002.parquet", [*BYTE_MUTATORS, _parquet_edit, _parquet_edit]),
        ("meta/tasks.jsonl", [_truncate, _jsonl_edit]),
    ]


@pytest.mark.parametrize("version", ["v3.0", "v2.1"])
def test_fuzz_dataset_metadata_and_data(
    version: str, pristine: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng([SEED, int(version[1])])
    tally = Tally()
    targets = _dataset_targets(version)
    source = pristine["v3" if version == "v3.0" else "v2"]
    for case in range(100):
        rel, mutators = targets[case % len(targets)]
        root = tmp_path / f"c{case}" / "ds"
        shutil.copytree(source, root)
        mutate = mutators[int(rng.integers(0, len(mutators)))]
        label = f"{version} case {case} {rel}: {mutate(root / rel, rng)}"
        tally.counts["cases"] += 1
        for argv, verify in _dataset_commands(root, tmp_path / f"c{case}", rng):
            _check_run(tally, label, argv, [root], verify, capsys)
        shutil.rmtree(tmp_path / f"c{case}")
    with capsys.disabled():
        tally.report(f"dataset {version}")


def test_fuzz_video_files(
    pristine: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng([SEED, 7])
    tally = Tally()
    for case in range(40):
        version = "v3.0" if case % 2 == 0 else "v2.1"
        source = pristine["v3" if version == "v3.0" else "v2"]
        root = tmp_path / f"c{case}" / "ds"
        shutil.copytree(source, root)
        rel = (
            layout.video_path_v3(DEFAULT_CAMERA, 0, 0)
            if version == "v3.0"
            else layout.video_path_v2(int(rng.integers(0, 6)), DEFAULT_CAMERA, 1000)
        )
        mutate = BYTE_MUTATORS[int(rng.integers(0, len(BYTE_MUTATORS)))]
        label = f"{version} video case {case} {rel}: {mutate(root / rel, rng)}"
        tally.counts["cases"] += 1
        keep = tmp_path / f"c{case}" / "keep.txt"
        keep.write_text("0 1 2 3 4 5")
        out = tmp_path / f"c{case}" / "sub"
        for extra in ([], ["--reencode"]):
            argv = [
                "export",
                str(root),
                "--selection",
                str(keep),
                "--out",
                str(out),
                "--overwrite",
                "--no-progress",
                *extra,
            ]
            _check_run(
                tally, label, argv, [root], _verify_export(out, root, list(range(6))), capsys
            )
    with capsys.disabled():
        tally.report("video")


def test_fuzz_features_parquet(
    pristine: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng([SEED, 8])
    tally = Tally()
    good = SegmentFeatures.from_parquet(pristine["emb"] / "features.parquet")

    def semantic(path: Path, rng: np.random.Generator) -> str:
        ep, seg, val = good.episode_index.copy(), good.segment_index.copy(), good.values.copy()
        choice = int(rng.integers(0, 5))
        if choice == 0:
            ep = ep + 100
            what = "episode indices shifted by 100"
        elif choice == 1:
            drop = int(rng.integers(0, 6))
            keep = ep != drop
            ep, seg, val = ep[keep], seg[keep], val[keep]
            what = f"episode {drop} missing"
        elif choice == 2:
            val[int(rng.integers(0, len(val))), 0] = np.nan
            what = "a NaN feature"
        elif choice == 3:
            seg = seg * 0
            what = "duplicate segment indices"
        else:
            ep = -ep - 1
            what = "negative episode indices"
        table = pa.table({
            "episode_index": pa.array(ep, type=pa.int64()),
            "segment_index": pa.array(seg, type=pa.int64()),
            "feature": pa.array(list(val), type=pa.list_(pa.float32())),
        })  # fmt: skip
        pq.write_table(table, path)
        return what

    for case in range(40):
        work = tmp_path / f"c{case}"
        emb = work / "emb"
        shutil.copytree(pristine["emb"], emb)
        path = emb / "features.parquet"
        mutate = [*BYTE_MUTATORS, _parquet_edit, semantic, semantic][int(rng.integers(0, 7))]
        label = f"features case {case}: {mutate(path, rng)}"
        tally.counts["cases"] += 1
        pool = list(range(6))
        for with_dataset in (False, True):
            out = work / f"sel{int(with_dataset)}"
            argv = [
                "select",
                "--features",
                str(path),
                "--budget",
                "3",
                "--k",
                "2",
                "--out",
                str(out),
                "--no-progress",
            ]
            inputs = [emb]
            if with_dataset:
                argv.insert(1, str(pristine["v3"]))
                inputs.append(pristine["v3"])
                verify = _verify_selection(out, pristine["v3"])
            else:
                verify = _verify_selection_from_features(out, path)
            _check_run(tally, label, argv, inputs, verify, capsys)
        del pool
    with capsys.disabled():
        tally.report("features")


def _verify_selection_from_features(out: Path, path: Path) -> Callable[[], str | None]:
    def check() -> str | None:
        pool = SegmentFeatures.from_parquet(path).episodes.tolist()
        return _verify_selection(out, None, pool)()

    return check


def _independent_parse(path: Path) -> list[int] | None:
    """What a selection file lists, parsed without SIEVE's code (None: not a selection)."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        return None
    try:
        doc = json.loads(text)
    except ValueError:
        tokens = [t for line in text.splitlines() for t in line.split("#")[0].split()]
        return [int(t) for t in tokens] if tokens and all(t.isdigit() for t in tokens) else None
    if isinstance(doc, dict):
        doc = doc.get("selected_episodes")
    ok = isinstance(doc, list) and doc and all(type(v) is int and v >= 0 for v in doc)
    return doc if ok else None


def test_fuzz_selection_files(
    pristine: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng([SEED, 9])
    tally = Tally()
    good = json.loads((pristine["run"] / "selection.json").read_text())

    def semantic(path: Path, rng: np.random.Generator) -> str:
        doc = dict(good)
        choice = int(rng.integers(0, 6))
        if choice == 0:
            doc["dataset"] = {**doc["dataset"], "fingerprint": "0123456789abcdef0123"}
            what = "another dataset's fingerprint"
        elif choice == 1:
            doc["selected_episodes"] = [e + 100 for e in doc["selected_episodes"]]
            what = "episodes that do not exist"
        elif choice == 2:
            doc["selected_episodes"] = []
            what = "no episodes"
        elif choice == 3:
            doc["selected_episodes"] = [str(e) + ".5" for e in doc["selected_episodes"]]
            what = "non-integer episodes"
        elif choice == 4:
            doc["selected_episodes"] = {"a": 1}
            what = "episodes as an object"
        else:
            doc["selected_episodes"] = [-1, 2]
            what = "a negative episode"
        path.write_text(json.dumps(doc))
        return what

    def text_list(path: Path, rng: np.random.Generator) -> str:
        choice = int(rng.integers(0, 3))
        content = ["[2, 3, 6, 7, 8, 1", "1\n2\nthree\n", "0, 1; 2"][choice]
        path.write_text(content)
        return f"text {content!r}"

    def valid(path: Path, rng: np.random.Generator) -> str:
        # control cases: well-formed selections that must export exactly what they list
        chosen = sorted(rng.choice(6, size=int(rng.integers(1, 7)), replace=False).tolist())
        form = int(rng.integers(0, 3))
        if form == 0:
            path.write_text(json.dumps({**good, "selected_episodes": chosen}))
        elif form == 1:
            path.write_text(json.dumps(chosen[::-1]))
        else:
            path.write_text("# kept\n" + "\n".join(map(str, chosen)) + "\n")
        return f"valid selection {chosen} (form {form})"

    for case in range(40):
        work = tmp_path / f"c{case}"
        work.mkdir()
        path = work / "selection.json"
        shutil.copy(pristine["run"] / "selection.json", path)
        mutate = [*BYTE_MUTATORS, semantic, semantic, text_list, valid, valid][
            int(rng.integers(0, 9))
        ]
        label = f"selection case {case}: {mutate(path, rng)}"
        tally.counts["cases"] += 1
        out = work / "sub"
        for argv in (
            [
                "export",
                str(pristine["v3"]),
                "--selection",
                str(path),
                "--out",
                str(out),
                "--no-progress",
            ],
            ["export", str(pristine["v3"]), "--selection", str(path)],
        ):

            def verify(argv: list[str] = argv, out: Path = out, path: Path = path) -> str | None:
                if "--out" not in argv:
                    return None
                chosen = json.loads((out / layout.SIEVE_EXPORT_PATH).read_text())[
                    "original_episode_index"
                ]
                listed = _independent_parse(path)
                if listed is None or sorted(set(listed)) != chosen:
                    return f"exported {chosen}, the file lists {listed}"
                return _verify_export(out, pristine["v3"], chosen)()

            _check_run(tally, label, argv, [pristine["v3"], path], verify, capsys)
    with capsys.disabled():
        tally.report("selection")

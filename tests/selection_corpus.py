"""The selection corpus: every method on six small datasets, reduced to digests.

A restructuring must not change what SIEVE selects. This script writes six datasets of
different kinds (LeRobot v2.1, v3.0, v3.0 with two cameras, RLDS, the embedded Meta-World
dataset, and a ``--features`` run), runs ``sieve select --budget 0.5`` with every
registered method on each (the names that are shipped presets now run as ``--preset NAME``),
and records per (dataset, method) a digest of the selected
episodes and of ``episodes.parquet`` (every column, every value), or the error a method
ends with. Two commits on the same machine give identical digests if and only if their
selections are identical.

    python tests/selection_corpus.py --write before.json        # on the old commit
    python tests/selection_corpus.py --check before.json        # on the new one (exit 1: differs)

``--methods`` and ``--datasets`` restrict the corpus (comma-separated names). It runs in
one process with one BLAS thread, so that the arithmetic is the same from run to run.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import io
import json
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parent))
from factories import make_dataset
from sieve.cli import main
from sieve.io.dispatch import open_dataset
from sieve.io.rlds.writer import write_rlds
from sieve.methods import available_methods
from sieve.pipeline.presets import preset_names

BUDGET = "0.5"
TASKS = ["pick up the cube", "Pick up the cube.", "open the drawer", "", "push the block left"]


def _toggles(n: int, seed: int) -> list[list[int]]:
    """Gripper flips per episode: one to three grasps, a few episodes without any."""
    rng = np.random.default_rng(seed)
    out: list[list[int]] = []
    for i in range(n):
        grasps = int(rng.integers(0, 4)) if i % 7 else 0
        flips = sorted(rng.choice(np.arange(6, 54), size=2 * grasps, replace=False).tolist())
        out.append(flips)
    return out


def _lengths(n: int, seed: int) -> list[int]:
    return np.random.default_rng(seed + 1).integers(40, 64, n).tolist()


def _v3(root: Path) -> list[str]:
    make_dataset(root, version="v3.0", n_episodes=48, lengths=_lengths(48, 1),
                 gripper=_toggles(48, 1), with_video=False, tasks=TASKS, seed=1)  # fmt: skip
    return [str(root)]


def _v21(root: Path) -> list[str]:
    make_dataset(root, version="v2.1", n_episodes=36, lengths=_lengths(36, 2),
                 gripper=_toggles(36, 2), with_video=False, tasks=TASKS[:3], seed=2)  # fmt: skip
    return [str(root)]


def _two_cameras(root: Path) -> list[str]:
    make_dataset(root, version="v3.0", n_episodes=16, lengths=_lengths(16, 3),
                 gripper=_toggles(16, 3), image_size=(16, 16), seed=3,
                 cameras=["observation.images.main", "observation.images.wrist"])  # fmt: skip
    return [str(root)]


def _rlds(root: Path) -> list[str]:
    src = make_dataset(root / "src", version="v3.0", n_episodes=30, lengths=_lengths(30, 4),
                       gripper=_toggles(30, 4), with_video=False, tasks=TASKS, seed=4)  # fmt: skip
    reader = open_dataset(src)
    episodes = []
    for ep in reader.episode_indices.tolist():
        data = reader.read_episode(ep, ["observation.state", "action"])
        n = reader.episode_length(ep)
        episodes.append(
            {
                "steps": {
                    "observation/state": data["observation.state"],
                    "action": data["action"],
                    "is_first": np.arange(n) == 0,
                    "language_instruction": [reader.episode_task(ep)] * n,
                }
            }
        )
    feats = {
        "observation/state": ("float32", tuple(reader.features["observation.state"].shape)),
        "action": ("float32", tuple(reader.features["action"].shape)),
        "is_first": ("bool", ()),
        "language_instruction": ("text", ()),
    }
    reader.close()
    out = write_rlds(root / "rlds", "corpus", {"train": episodes}, step_features=feats)
    return [str(out), "--fps", "10", "--gripper", "action[-1]"]


def _embedded(root: Path) -> list[str]:
    return []  # `sieve select` without a dataset: the embedded one


def _features(root: Path) -> list[str]:
    rng = np.random.default_rng(6)
    rows = {"episode_index": [], "segment_index": [], "feature": []}
    centres = rng.normal(size=(6, 24))
    for ep in range(80):
        for seg in range(int(rng.integers(1, 5))):
            rows["episode_index"].append(ep)
            rows["segment_index"].append(seg)
            c = centres[(ep * 3 + seg) % 6]
            rows["feature"].append((c + 0.3 * rng.normal(size=24)).astype(np.float32).tolist())
    import pyarrow as pa

    root.mkdir(parents=True)
    pq.write_table(pa.table(rows), root / "features.parquet")
    return ["--features", str(root / "features.parquet")]


DATASETS: dict[str, Callable[[Path], list[str]]] = {
    "v3.0": _v3,
    "v2.1": _v21,
    "two-cameras": _two_cameras,
    "rlds": _rlds,
    "embedded": _embedded,
    "features": _features,
}


def _digest(obj: Any) -> str:
    text = json.dumps(obj, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _table_digest(path: Path) -> str:
    table = pq.read_table(path)
    columns = {name: table.column(name).to_pylist() for name in sorted(table.column_names)}
    return _digest(columns)


def run_one(source: list[str], method: str, out: Path) -> dict[str, Any]:
    """``sieve select`` with one method; its digests, or the error it ended with."""
    # a shipped preset's name (an old `--method` name): run as `--preset NAME`
    chosen = ["--preset", method] if method in preset_names() else ["--method", method]
    argv = ["select", *source, "--budget", BUDGET, *chosen, "--out", str(out),
            "--no-progress"]  # fmt: skip
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    if code != 0:
        lines = [line for line in err.getvalue().splitlines() if line.strip()]
        return {"exit": code, "error": lines[-1] if lines else ""}
    doc = json.loads((out / "selection.json").read_text(encoding="utf-8"))
    result = {
        "exit": 0,
        "selected": len(doc["selected_episodes"]),
        "episodes": _digest(doc["selected_episodes"]),
    }
    if (out / "episodes.parquet").exists():
        result["table"] = _table_digest(out / "episodes.parquet")
    return result


def build_corpus(
    work: Path, datasets: list[str], methods: list[str], log: Callable[[str], None] = print
) -> dict[str, dict[str, Any]]:
    corpus: dict[str, dict[str, Any]] = {}
    for name in datasets:
        source = DATASETS[name](work / "data" / name)
        corpus[name] = {}
        for method in methods:
            corpus[name][method] = run_one(source, method, work / "runs" / name / method)
            log(f"{name:12s} {method:30s} {corpus[name][method]}")
    return corpus


def compare(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """The (dataset, method) pairs whose result differs, as readable lines."""
    problems = []
    for name in sorted(set(old) | set(new)):
        for method in sorted(set(old.get(name, {})) | set(new.get(name, {}))):
            a, b = old.get(name, {}).get(method), new.get(name, {}).get(method)
            if a != b:
                problems.append(f"{name} / {method}: was {a}, now {b}")
    return problems


def _names(text: str | None, known: list[str], what: str) -> list[str]:
    if text is None:
        return known
    names = [n for n in text.split(",") if n]
    unknown = sorted(set(names) - set(known))
    if unknown:
        raise SystemExit(f"unknown {what} {unknown}; known: {known}")
    return names


def cli(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    mode = p.add_mutually_exclusive_group(required=True)
    mode.add_argument("--write", type=Path, metavar="JSON", help="record the corpus here")
    mode.add_argument("--check", type=Path, metavar="JSON", help="compare with a recorded one")
    p.add_argument("--methods", default=None, help="comma-separated methods (default: all)")
    p.add_argument("--datasets", default=None, help=f"comma-separated, of {list(DATASETS)}")
    args = p.parse_args(argv)
    datasets = _names(args.datasets, list(DATASETS), "datasets")
    methods = _names(args.methods, available_methods(), "methods")
    with tempfile.TemporaryDirectory(prefix="sieve-corpus-") as work:
        corpus = build_corpus(Path(work), datasets, methods)
    if args.write is not None:
        args.write.write_text(json.dumps(corpus, indent=1, sort_keys=True) + "\n", encoding="utf-8")
        print(f"wrote {args.write}: {len(datasets)} datasets x {len(methods)} methods")
        return 0
    old = json.loads(args.check.read_text(encoding="utf-8"))
    old = {d: {m: r for m, r in old.get(d, {}).items() if m in methods} for d in datasets}
    problems = compare(old, corpus)
    for line in problems:
        print(line)
    print(f"{len(problems)} of {len(datasets) * len(methods)} selections differ")
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(cli())

"""`sieve select DATASET` end to end on large numeric LeRobot v3.0 datasets.

Writes the datasets it needs (numeric columns only: an 8-dim state and a 7-dim action whose
last dimension is the gripper, closed over the middle third of every episode, so three
segments per episode) in two row-group layouts: one row group per episode (what lerobot
writes) and one row group per data file (a file rewritten by pandas or a conversion script);
and, with ``--layouts v2.1``, as LeRobot v2.1 (a parquet file per episode).
Then runs the default path (segment, proprio encoder, paper SIEVE; and `sieve-plus` with
task ids) in a fresh process per run and prints the seconds of every stage, frames/s of
the reading stages and the peak resident memory; with ``--read``, the frames/s of one
pass over the numeric columns, against pyarrow reading each file whole.

    python benchmarks/bench_select_dataset.py --episodes 10000 100000
    python benchmarks/bench_select_dataset.py --episodes 10000 --reference-src /path/to/old/src

``--reference-src`` runs the same command with another checkout's ``src`` first on the
import path (for example the commit before a change) and prints the ratio; with
``--check-same`` the two selections must be identical.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

_FILE_EPISODES = 25_000  # episodes per data file (lerobot caps files at 100 MB)
_STATE, _ACTION = 8, 7


def _fixed_list(values: np.ndarray) -> pa.Array:
    flat = pa.array(values.reshape(-1), type=pa.float32())
    return pa.FixedSizeListArray.from_arrays(flat, values.shape[1])


def write_dataset(
    root: Path,
    episodes: int,
    length: int,
    layout: str,
    tasks: int,
    *,
    state_dim: int = _STATE,
    action_dim: int = _ACTION,
    seed: int = 0,
    robot_type: str | None = None,
) -> Path:
    """A numeric LeRobot v3.0 dataset, written with pyarrow directly (fast at 1M episodes);
    ``layout="v2.1"`` writes the same frames as LeRobot v2.1 (a parquet file per episode).
    ``state_dim``, ``action_dim`` (the last action dimension is the gripper), ``seed`` and
    ``robot_type`` make another robot's dataset."""
    robot = {"state_dim": state_dim, "action_dim": action_dim, "seed": seed,
             "robot_type": robot_type}  # fmt: skip
    if layout == "v2.1":
        return _write_v21(root, episodes, length, tasks, **robot)
    rng = np.random.default_rng(seed)
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    (root / "data" / "chunk-000").mkdir(parents=True)
    t = np.arange(length)
    closed = (t >= length // 3) & (t < 2 * length // 3)
    rows = []
    for file_index, first in enumerate(range(0, episodes, _FILE_EPISODES)):
        n = min(_FILE_EPISODES, episodes - first)
        frames = n * length
        state = rng.normal(size=(frames, state_dim)).astype(np.float32)
        state[:, :3] = np.cumsum(state[:, :3] * 0.01, axis=0)
        action = rng.normal(size=(frames, action_dim)).astype(np.float32)
        action[:, -1] = np.tile(np.where(closed, 1.0, -1.0), n)
        ep = np.repeat(np.arange(first, first + n, dtype=np.int64), length)
        table = pa.table(
            {
                "observation.state": _fixed_list(state),
                "action": _fixed_list(action),
                "timestamp": pa.array(np.tile(t / 10.0, n).astype(np.float32)),
                "frame_index": pa.array(np.tile(t, n).astype(np.int64)),
                "episode_index": pa.array(ep),
                "index": pa.array(np.arange(first * length, first * length + frames)),
                "task_index": pa.array(ep % tasks),
            }
        )
        group = length if layout == "per-episode" else frames
        path = root / "data" / "chunk-000" / f"file-{file_index:03d}.parquet"
        pq.write_table(table, path, row_group_size=group)
        for e in range(first, first + n):
            rows.append((e, file_index))
    eps = np.array([r[0] for r in rows], dtype=np.int64)
    files = np.array([r[1] for r in rows], dtype=np.int64)
    starts = eps * length
    file_first = (files * _FILE_EPISODES) * length
    meta = pa.table(
        {
            "episode_index": pa.array(eps),
            "tasks": pa.array([[f"task {e % tasks}"] for e in eps.tolist()]),
            "length": pa.array(np.full(eps.size, length, dtype=np.int64)),
            "data/chunk_index": pa.array(np.zeros(eps.size, dtype=np.int64)),
            "data/file_index": pa.array(files),
            "dataset_from_index": pa.array(starts),
            "dataset_to_index": pa.array(starts + length),
            "meta/episodes/chunk_index": pa.array(np.zeros(eps.size, dtype=np.int64)),
            "meta/episodes/file_index": pa.array(np.zeros(eps.size, dtype=np.int64)),
        }
    )
    del file_first
    pq.write_table(meta, root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    pq.write_table(
        pa.table(
            {
                "task_index": pa.array(np.arange(tasks, dtype=np.int64)),
                "task": pa.array([f"task {i}" for i in range(tasks)]),
            }
        ),
        root / "meta" / "tasks.parquet",
    )
    feature = {"dtype": "float32", "names": None}
    info = {
        "codebase_version": "v3.0",
        "robot_type": robot_type,
        "total_episodes": episodes,
        "total_frames": episodes * length,
        "total_tasks": tasks,
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": 10,
        "splits": {"train": f"0:{episodes}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": None,
        "features": {
            "observation.state": {**feature, "shape": [state_dim]},
            "action": {
                "dtype": "float32",
                "shape": [action_dim],
                "names": [*(f"joint_{i}" for i in range(action_dim - 1)), "gripper"],
            },
            "timestamp": {"dtype": "float32", "shape": [1], "names": None},
            "frame_index": {"dtype": "int64", "shape": [1], "names": None},
            "episode_index": {"dtype": "int64", "shape": [1], "names": None},
            "index": {"dtype": "int64", "shape": [1], "names": None},
            "task_index": {"dtype": "int64", "shape": [1], "names": None},
        },
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=2))
    return root


def _write_v21(root: Path, episodes: int, length: int, tasks: int, **robot: Any) -> Path:
    """The frames of :func:`write_dataset` in LeRobot v2.1's layout: one parquet file per
    episode, ``meta/episodes.jsonl`` and ``meta/tasks.jsonl``."""
    v3 = root.with_name(root.name + ".v3-tmp")
    write_dataset(v3, episodes, length, "one-group", tasks, **robot)
    info = json.loads((v3 / "meta" / "info.json").read_text())
    chunks = 1000
    info.update(
        codebase_version="v2.1",
        chunks_size=chunks,
        total_chunks=(episodes + chunks - 1) // chunks,
        data_path="data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
    )
    (root / "meta").mkdir(parents=True)
    for path in sorted((v3 / "data").rglob("*.parquet")):
        table = pq.read_table(path)
        ep = table.column("episode_index").to_numpy()
        first = int(ep[0])
        for e in range(first, int(ep[-1]) + 1):
            out = root / "data" / f"chunk-{e // chunks:03d}" / f"episode_{e:06d}.parquet"
            out.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(table.slice((e - first) * length, length), out)
    with open(root / "meta" / "episodes.jsonl", "w") as f:
        for e in range(episodes):
            f.write(
                json.dumps({"episode_index": e, "tasks": [f"task {e % tasks}"], "length": length})
            )
            f.write("\n")
    with open(root / "meta" / "tasks.jsonl", "w") as f:
        for t in range(tasks):
            f.write(json.dumps({"task_index": t, "task": f"task {t}"}) + "\n")
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=2))
    for path in sorted(v3.rglob("*"), reverse=True):
        path.unlink() if path.is_file() else path.rmdir()
    v3.rmdir()
    return root


# The measured run, in a fresh interpreter so that its peak memory is its own.
_RUN = r"""
import json, resource, sys, time
t0 = time.perf_counter()
import sieve
root, method, out, via, k_range, k_cands = sys.argv[1:7]
k_opts = {}
if k_range:
    lo, hi = (int(v) for v in k_range.split(":"))
    k_opts = {"k_min": lo, "k_max": hi}
if k_cands:
    k_opts["k_candidates"] = int(k_cands)
stages = {}
state = {"name": None, "t": time.perf_counter()}
def on_stage(name):
    now = time.perf_counter()
    if state["name"] is not None:
        stages[state["name"]] = stages.get(state["name"], 0.0) + now - state["t"]
    state["name"], state["t"] = name, now
select = getattr(sieve, "select", None)
if via == "cli":  # the command line, as a user runs it (embedding store in --out)
    import pathlib, tempfile
    from sieve.cli import main
    run_dir = pathlib.Path(tempfile.mkdtemp()) / "sel"
    code = main(["select", root, "--budget", "0.5", "--method", method, "--out", str(run_dir),
                 "--no-progress", *(["--k-range", k_range] if k_range else []),
                 *(["--k-candidates", k_cands] if k_cands else [])])
    assert code == 0, code
    timings = json.loads((run_dir / "timings.json").read_text())
    timings = timings.get("stages", timings)
    selected = json.loads((run_dir / "selection.json").read_text())["selected_episodes"]
elif select is not None:
    sel = select(root, 0.5, method=method, seed=0, on_stage=on_stage, options=k_opts)
    timings, selected = sel.timings, sel.selected
else:  # older checkouts: the pipeline call
    from sieve.selection import SelectConfig, select_from_dataset
    from sieve.methods.sieve_method import VARIANTS
    cfg = SelectConfig.from_options(**k_opts, **VARIANTS[method])
    run = select_from_dataset(root, 0.5, config=cfg, on_stage=on_stage)
    timings, selected = run.timings, [int(e) for e in run.selected]
on_stage(None)
peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
json.dump({"timings": timings, "stages": stages, "selected": selected, "argv": sys.argv[1:],
           "wall_s": time.perf_counter() - t0, "peak_gb": peak_gb}, open(out, "w"))
"""


# One pass over the numeric columns: SIEVE's block reader, then the simplest reference
# (pyarrow reads each data file whole and nothing splits it into episodes), each in a fresh
# interpreter. Nothing here is cached between the two but the operating system's page cache,
# which the dataset writing has already filled for both.
_READ = r"""
import json, sys, time
import pyarrow.parquet as pq
from pathlib import Path
root, out, workers = sys.argv[1], sys.argv[2], [int(w) for w in sys.argv[3].split(",")]
cols = ["observation.state", "action"]
t0 = time.perf_counter()
from sieve.io.dispatch import open_dataset
from sieve.io.protocol import iter_blocks
reader = open_dataset(root)
open_s = time.perf_counter() - t0
sieve_s = {}
for w in workers:
    if hasattr(reader, "read_workers"):
        reader.read_workers = w
    t0 = time.perf_counter()
    frames = 0
    for block in iter_blocks(reader, cols):
        frames += int(block.offsets[-1])
    sieve_s[w] = time.perf_counter() - t0
t0 = time.perf_counter()
ref_frames = 0
for path in sorted(Path(root, "data").rglob("*.parquet")):
    table = pq.read_table(path, columns=cols)
    for c in cols:
        table.column(c).combine_chunks().flatten().to_numpy()
    ref_frames += table.num_rows
ref_s = time.perf_counter() - t0
json.dump({"frames": frames, "sieve_s": sieve_s, "open_s": open_s, "ref_frames": ref_frames,
           "ref_s": ref_s}, open(out, "w"))
"""


def read_once(root: Path, threads: int, workers: list[int]) -> str:
    """A row of the reading table: frames/s of one pass, SIEVE's (with each number of read
    workers) and pyarrow's."""
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
        out = Path(f.name)
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = str(threads)
    argv = [sys.executable, "-c", _READ, str(root), str(out), ",".join(map(str, workers))]
    subprocess.run(argv, check=True, env=env)
    r = json.loads(out.read_text())
    out.unlink()
    assert r["frames"] == r["ref_frames"], r
    ours = "; ".join(
        f"{w} read worker(s) {t:.1f} s ({r['frames'] / t / 1e6:.2f}M frames/s)"
        for w, t in r["sieve_s"].items()
    )
    best = min(r["sieve_s"].values())
    return (
        f"<!-- read {root.name} (observation.state, action; one pass): SIEVE's blocks, {ours};"
        f" opening the dataset before it {r['open_s']:.1f} s; pyarrow,"
        f" whole files, no episode split {r['ref_s']:.1f} s"
        f" ({r['frames'] / r['ref_s'] / 1e6:.2f}M frames/s); ratio of the fastest"
        f" {best / r['ref_s']:.2f} -->"
    )


def run_once(
    root: Path,
    method: str,
    src: Path | None,
    threads: int,
    cli: bool,
    k_range: str,
    k_candidates: str = "",
) -> dict:
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
        out = Path(f.name)
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = str(threads)
    if src is not None:
        env["PYTHONPATH"] = str(src)
    via = "cli" if cli else "library"
    argv = [sys.executable, "-c", _RUN, str(root), method, str(out), via, k_range, k_candidates]
    subprocess.run(argv, check=True, env=env)
    result = json.loads(out.read_text())
    out.unlink()
    return result


def _row(label: str, frames: int, result: dict) -> str:
    t = result["timings"]
    seg = t.get("segmentation", float("nan"))
    enc = t.get("encoding", t.get("embedding", float("nan")))
    pca = t.get("pca", 0.0)
    prim = t.get("primitives", 0.0)
    rest = result["wall_s"] - seg - enc - pca - prim
    return (
        f"| {label} | {result['wall_s']:.1f} | {seg:.1f} ({frames / seg / 1e3:.0f}K fr/s) |"
        f" {enc:.1f} ({frames / enc / 1e3:.0f}K fr/s) | {pca:.1f} | {prim:.1f} | {rest:.1f} |"
        f" {result['peak_gb']:.2f} |"
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, nargs="+", default=[10_000])
    p.add_argument("--length", type=int, default=50)
    p.add_argument("--layouts", nargs="+", default=["per-episode", "one-group"])
    p.add_argument("--methods", nargs="+", default=["sieve"])
    p.add_argument("--tasks", type=int, default=0, help="task ids (default: episodes / 3.3)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--reference-src", type=Path, default=None)
    p.add_argument("--check-same", action="store_true")
    p.add_argument(
        "--k-range",
        default="",
        metavar="MIN:MAX",
        help="K search range (default: SIEVE's, sampled segments // 20 at the top)",
    )
    p.add_argument(
        "--cli",
        action="store_true",
        help="run `sieve select DATASET --out DIR` (with its embedding store) instead of"
        " sieve.select",
    )
    p.add_argument(
        "--read",
        action="store_true",
        help="also time one read of the numeric columns (SIEVE's blocks and plain pyarrow)",
    )
    p.add_argument(
        "--read-workers",
        type=int,
        nargs="+",
        default=[1],
        help="with --read: time SIEVE's pass with each of these numbers of read workers",
    )
    p.add_argument(
        "--exhaustive-before",
        action="store_true",
        help="also run each case with --k-candidates 20 (the exhaustive K grid, the search"
        " before the bounded one) and print the ratio",
    )
    p.add_argument("--keep", type=Path, default=None, help="write the datasets here and keep them")
    args = p.parse_args()
    print(
        "| run | total s | segmentation s | encoding s | PCA s | primitives s (K search, fit) |"
        " rest s (start-up, allocation, writing) | peak GB |"
    )
    print("|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        base = args.keep or Path(tmp)
        for n in args.episodes:
            tasks = args.tasks or max(1, int(n / 3.3))
            for layout in args.layouts:
                root = base / f"ds-{n}-{layout}"
                if not root.exists():
                    t0 = time.perf_counter()
                    write_dataset(root, n, args.length, layout, tasks)
                    print(f"<!-- wrote {root.name} in {time.perf_counter() - t0:.0f} s -->")
                frames = n * args.length
                if args.read:
                    print(read_once(root, args.threads, args.read_workers), flush=True)
                for method in args.methods:
                    label = f"{n:,} eps, {layout}, {method}"
                    new = run_once(root, method, None, args.threads, args.cli, args.k_range)
                    print(_row(label, frames, new), flush=True)
                    print(f"<!-- stages (s): {json.dumps(new['timings'])} -->", flush=True)
                    if args.exhaustive_before:  # after the default run: it is the slow one
                        old = run_once(
                            root, method, None, args.threads, args.cli, args.k_range, "20"
                        )
                        print(_row(label + " (exhaustive K grid)", frames, old), flush=True)
                        print(f"<!-- stages (s): {json.dumps(old['timings'])} -->", flush=True)
                        print(
                            f"<!-- ratio exhaustive/default {old['wall_s'] / new['wall_s']:.2f},"
                            f" same selection: {old['selected'] == new['selected']} -->",
                            flush=True,
                        )
                    if args.reference_src is not None:
                        ref = run_once(
                            root, method, args.reference_src, args.threads, args.cli, args.k_range
                        )
                        print(_row(label + " (reference)", frames, ref), flush=True)
                        same = ref["selected"] == new["selected"]
                        print(
                            f"<!-- ratio reference/new {ref['wall_s'] / new['wall_s']:.2f},"
                            f" same selection: {same} -->"
                        )
                        if args.check_same and not same:
                            raise SystemExit(f"{label}: selections differ from the reference")


if __name__ == "__main__":
    main()

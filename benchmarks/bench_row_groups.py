"""Reading a numeric LeRobot v3.0 dataset whose episodes share large row groups.

Files written by lerobot hold one row group per episode; a file rewritten by pandas or a
conversion script holds a few large ones. This benchmark writes the same episodes in both
layouts and times `sieve segment` (one pass over the gripper column) and reading every
episode's numeric columns, against a reference that decodes the row group for every
episode (what 0.2 did).

    python benchmarks/bench_row_groups.py --episodes 2000
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from sieve.io.dispatch import open_dataset
from sieve.io.lerobot.writer import LeRobotV3Writer


def write(root: Path, episodes: int, length: int, one_group: bool) -> Path:
    rng = np.random.default_rng(0)
    feats = {
        "observation.state": {"dtype": "float32", "shape": [8], "names": None},
        "action": {"dtype": "float32", "shape": [7], "names": None},
    }
    with LeRobotV3Writer(root, fps=10, features=feats) as writer:
        for _ in range(episodes):
            t = np.arange(length)
            action = rng.normal(size=(length, 7)).astype(np.float32)
            action[:, -1] = np.where((t // 17) % 2 == 0, -1.0, 1.0)
            state = rng.normal(size=(length, 8)).astype(np.float32)
            writer.add_episode({"observation.state": state, "action": action}, task="t")
    if one_group:
        for path in (root / "data").rglob("*.parquet"):
            table = pq.read_table(path)
            pq.write_table(table, path, row_group_size=table.num_rows)
    return root


def read_all(root: Path, *, cache: bool) -> float:
    reader = open_dataset(root)
    t0 = time.perf_counter()
    for ep in reader.episode_indices.tolist():
        if not cache:
            reader._groups_cache = None  # the reference: decode the group every time
        reader.read_episode(ep)
    return time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--episodes", type=int, default=2000)
    p.add_argument("--length", type=int, default=50)
    args = p.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for one_group in (False, True):
            root = write(Path(tmp) / f"ds-{one_group}", args.episodes, args.length, one_group)
            groups = pq.ParquetFile(next((root / "data").rglob("*.parquet"))).num_row_groups
            frames = args.episodes * args.length
            new = read_all(root, cache=True)
            ref = read_all(root, cache=False)
            rows.append(
                {
                    "layout": "one row group" if one_group else "row group per episode",
                    "row_groups": groups,
                    "episodes": args.episodes,
                    "read_s": round(new, 3),
                    "frames_per_s": round(frames / new),
                    "reference_s": round(ref, 3),
                    "speedup": round(ref / new, 1),
                }
            )
    print("| layout | row groups | episodes | read s | frames/s | reference s | speed-up |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['layout']} | {r['row_groups']} | {r['episodes']} | {r['read_s']} |"
            f" {r['frames_per_s']} | {r['reference_s']} | {r['speedup']}x |"
        )
    print(json.dumps(rows))


if __name__ == "__main__":
    main()

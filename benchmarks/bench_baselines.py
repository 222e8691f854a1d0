"""Wall time of the baselines (random, deminf, scizor), and their hot loops against naive
references.

Prints:

1. Each method's wall time (default options) on the embedded Meta-World dataset
   (``sieve.io.embedded.default_dataset_path()``, when it is present) and on a generated
   ``--episodes``-episode v3.0 dataset (a point-mass pick-and-place with known clean /
   noisy / slow / duplicate episodes, written with the LeRobot writer). Where quality
   labels are known, the mean episode score per label is printed as well.
2. The batched KSG estimator (torch) against a per-sample NumPy loop on the same latents,
   and the blocked SemDeDup max-similarity against a pairwise double loop: time, ratio,
   and the largest difference (both must agree).

Run: ``.venv/bin/python benchmarks/bench_baselines.py [--episodes 1000] [--skip-embedded]``
(one thread; the machine may be shared, so treat the times as rough).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import sys

import numpy as np
import torch
from scipy.special import digamma
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from _out import print_table

from factories import pick_place_episode
from sieve.errors import DatasetFormatError
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot.writer import LeRobotV3Writer
from sieve.methods import SelectionInput, make_method
from sieve.methods._dedup import _max_sim_to_earlier
from sieve.methods._ksg import ksg_batch_scores

METHODS = ("random", "deminf", "scizor")


# ---------------------------------------------------------------- generated dataset
def write_generated(root: Path, n: int, seed: int = 0) -> np.ndarray:
    """60% clean, 20% noisy, 10% slow, 10% exact duplicates of clean ones; returns labels."""
    rng = np.random.default_rng(seed)
    n_dup = n // 10
    kinds = ["clean"] * (n - n // 5 - n // 10 - n_dup) + ["noisy"] * (n // 5)
    kinds += ["slow"] * (n // 10)
    episodes = [pick_place_episode(rng, k) for k in kinds]
    for i in range(n_dup):
        episodes.append(episodes[i])
        kinds.append("dup")
    order = rng.permutation(len(episodes))
    feats = {
        "observation.state": {"dtype": "float32", "shape": [10], "names": None},
        "action": {"dtype": "float32", "shape": [4], "names": None},
    }
    with LeRobotV3Writer(root, fps=10, features=feats) as writer:
        for i in order:
            s, a = episodes[i]
            writer.add_episode({"observation.state": s, "action": a}, task="pick and place")
    return np.array([kinds[i] for i in order])


# ---------------------------------------------------------------- references
def ksg_reference(zx: np.ndarray, zy: np.ndarray, ks: Sequence[int]) -> np.ndarray:
    """KSG per-sample scores, one sample at a time, straight from the definition."""
    n = len(zx)
    out = np.empty(n)
    for i in range(n):
        dx = np.linalg.norm(zx - zx[i], axis=1)
        dy = np.linalg.norm(zy - zy[i], axis=1)
        joint = np.sort(np.maximum(dx, dy))
        vals = []
        for k in ks:
            r = joint[k]
            vals.append(digamma(max(1, np.sum(dx < r))) + digamma(max(1, np.sum(dy < r))))
        out[i] = -np.mean(vals)
    return out


def maxsim_reference(x: np.ndarray) -> np.ndarray:
    out = np.zeros(len(x))
    for j in range(len(x)):
        for i in range(j):
            out[j] = max(out[j], float(x[i] @ x[j]))
    return out


# ---------------------------------------------------------------- runs
def time_methods(name: str, root: Path, labels: np.ndarray | None) -> list[list[Any]]:
    reader = open_dataset(root)
    data = SelectionInput(episode_indices=reader.episode_indices, reader=reader)
    budget = reader.num_episodes // 2
    rows = []
    for m in METHODS:
        method = make_method(m)
        t, c = time.perf_counter(), time.process_time()
        res = method.select(data, budget, seed=0)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        stages = getattr(method, "timings_", {})
        by_label = ""
        if labels is not None and "score" in res.episodes.column_names:
            score = res.episodes.column("score").to_numpy()
            by_label = ", ".join(
                f"{k} {score[labels == k].mean():+.2f}" for k in sorted(set(labels.tolist()))
            )
        stage_txt = ", ".join(f"{k} {v:.1f}" for k, v in stages.items())
        rows.append(
            [
                name,
                reader.num_episodes,
                reader.num_frames,
                m,
                f"{wall:.2f}",
                f"{cpu:.2f}",
                stage_txt,
                by_label,
            ]
        )
        print(f"  {name} {m}: {wall:.2f} s", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--skip-embedded", action="store_true")
    ap.add_argument("--ksg-samples", type=int, default=1024)
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows: list[list[Any]] = []
    with threadpool_limits(1):
        if not args.skip_embedded:
            try:
                from sieve.io.embedded import default_dataset_path, default_labels_path

                root = default_dataset_path()
                labels = None
                try:
                    import pyarrow.parquet as pq

                    lab = pq.read_table(default_labels_path())
                    labels = np.array(lab.column("quality").to_pylist())
                except (OSError, KeyError):
                    labels = None
                rows += time_methods("embedded metaworld_mini", root, labels)
            except (ImportError, DatasetFormatError) as exc:
                print(f"(embedded dataset not available: {exc})")
        with tempfile.TemporaryDirectory() as tmp:
            t = time.perf_counter()
            labels = write_generated(Path(tmp) / "gen", args.episodes)
            print(f"  generated {args.episodes} episodes in {time.perf_counter() - t:.1f} s")
            rows += time_methods(f"generated {args.episodes}", Path(tmp) / "gen", labels)

        print("\n## Wall time per method (default options, 1 thread, budget = half)\n")
        print_table(
            [
                "dataset",
                "episodes",
                "frames",
                "method",
                "wall s",
                "CPU s",
                "stages (s)",
                "mean score by label",
            ],
            rows,
        )

        rng = np.random.default_rng(0)
        n = args.ksg_samples
        zx = rng.normal(size=(n, 12)).astype(np.float32)
        zy = (zx[:, :6] + 0.3 * rng.normal(size=(n, 6))).astype(np.float32)
        t = time.perf_counter()
        fast = ksg_batch_scores(torch.from_numpy(zx), torch.from_numpy(zy), (5, 6, 7)).numpy()
        t_fast = time.perf_counter() - t
        t = time.perf_counter()
        ref = ksg_reference(zx.astype(np.float64), zy.astype(np.float64), (5, 6, 7))
        t_ref = time.perf_counter() - t
        x = rng.normal(size=(1500, 64))
        x /= np.linalg.norm(x, axis=1, keepdims=True)
        t = time.perf_counter()
        ms_fast = _max_sim_to_earlier(x, block=512)
        t_ms = time.perf_counter() - t
        t = time.perf_counter()
        ms_ref = maxsim_reference(x)
        t_ms_ref = time.perf_counter() - t
        print("\n## Hot loops against naive references\n")
        print_table(
            ["computation", "size", "ours s", "reference s", "speed-up", "max |diff|"],
            [
                [
                    "KSG per-sample scores (one batch)",
                    f"{n} samples",
                    f"{t_fast:.3f}",
                    f"{t_ref:.3f}",
                    f"{t_ref / t_fast:.0f}x",
                    f"{np.abs(fast - ref).max():.1e}",
                ],
                [
                    "SemDeDup max sim to earlier",
                    "1500 chunks",
                    f"{t_ms:.3f}",
                    f"{t_ms_ref:.3f}",
                    f"{t_ms_ref / t_ms:.0f}x",
                    f"{np.abs(ms_fast - ms_ref).max():.1e}",
                ],
            ],
        )


if __name__ == "__main__":
    main()

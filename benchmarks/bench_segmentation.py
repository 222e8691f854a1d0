"""Speed of segmentation and of the proprioceptive encoder, against simple references.

Prints three tables:

1. ``segment_signal`` (vectorised run-length rule) vs a frame-by-frame Python loop that
   applies the same rule, on random jittery signals; both must give the same segments.
2. ``segment_dataset`` on a generated v3.0 dataset (no video) vs just reading the gripper
   column of every episode with the reader: what segmentation adds on top of I/O.
3. ``ProprioEncoder`` fit + encode of every segment vs a per-segment Python loop.

Run: ``.venv/bin/python benchmarks/bench_segmentation.py [--episodes 1000] [--length 200]``
(one thread; the machine may be shared, so treat the times as rough).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np
from threadpoolctl import threadpool_limits

from sieve.encoders.embed import spans_by_episode
from sieve.encoders.proprio import ProprioEncoder
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot.writer import LeRobotV3Writer
from sieve.stages.segmentation import (
    SegmentationConfig,
    segment_dataset,
    segment_signal,
    segment_signal_arrays,
)


def loop_segments(b: np.ndarray, min_hold: int) -> list[tuple[int, int, int]]:
    """The rule frame by frame: track the current run; accept it once it is min_hold long."""
    n = len(b)
    segs: list[tuple[int, int, int]] = []
    state = -1  # accepted state, unknown until the first run that holds
    seg_start = 0
    run_start = 0
    for t in range(n):
        if t > 0 and b[t] != b[t - 1]:
            run_start = t
        if t - run_start + 1 == min_hold:
            v = int(b[t])
            if state == -1:
                state = v
            elif v != state:
                segs.append((seg_start, run_start, state))
                seg_start, state = run_start, v
    if state == -1:
        closed = int(np.sum(b))
        state = int(b[0]) if 2 * closed == n else int(2 * closed > n)
    segs.append((seg_start, n, state))
    return segs


def timed(fn, *args, repeat: int = 3):  # type: ignore[no-untyped-def]
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn(*args)
        best = min(best, time.perf_counter() - t0)
    return best, out


def table1() -> None:
    print("\n## segment_signal vs frame loop (min_hold 5, runs of 1-40 frames)")
    print("| frames | segments | arrays s | list s | loop s | loop/arrays | loop/list | same |")
    print("|---|---|---|---|---|---|---|---|")
    rng = np.random.default_rng(0)
    for frames in (100_000, 1_000_000, 4_000_000):
        lengths = rng.integers(1, 40, size=frames // 10)
        b = np.repeat((np.arange(len(lengths)) % 2).astype(bool), lengths)[:frames]
        ta, _ = timed(segment_signal_arrays, b, 5)
        tv, segs = timed(segment_signal, b, 5)
        tl, ref = timed(loop_segments, b.tolist(), 5, repeat=1)
        print(
            f"| {frames:,} | {len(segs):,} | {ta:.4f} | {tv:.4f} | {tl:.2f} | {tl / ta:.0f}x"
            f" | {tl / tv:.0f}x | {segs == ref} |"
        )


def make(root: Path, episodes: int, length: int) -> None:
    rng = np.random.default_rng(1)
    feats = {
        "observation.state": {"dtype": "float32", "shape": [39], "names": None},
        "action": {"dtype": "float32", "shape": [4], "names": ["x", "y", "z", "gripper"]},
    }
    with LeRobotV3Writer(root, fps=10, features=feats) as w:
        for _ in range(episodes):
            state = np.cumsum(rng.normal(0, 0.01, size=(length, 39)), axis=0)
            action = rng.uniform(-1, 1, size=(length, 4))
            closed = np.zeros(length, bool)
            a, b = sorted(rng.integers(5, length - 5, size=2))
            closed[a:b] = True
            action[:, 3] = np.where(closed, 1.0, -1.0) + rng.normal(0, 0.3, size=length)
            w.add_episode(
                {
                    "observation.state": state.astype(np.float32),
                    "action": action.astype(np.float32),
                },
                task="t",
            )


def loop_proprio(reader, spans) -> np.ndarray:  # type: ignore[no-untyped-def]
    rows = []
    for ep, sp in spans.items():
        data = reader.read_episode(ep, columns=["observation.state", "action"])
        for s, e in sp:
            feat = []
            for col in ("observation.state", "action"):
                x = np.asarray(data[col], np.float64)
                w = x[s:e]
                feat += [x[s], x[(s + e - 1) // 2], x[e - 1], w.mean(0), w.std(0)]
            feat += [np.array([(e - s) / reader.fps, np.log(e - s)])]
            rows.append(np.concatenate(feat))
    raw = np.stack(rows)
    std = raw.std(0)
    return ((raw - raw.mean(0)) / np.where(std < 1e-9, 1, std)).astype(np.float32)


def table23(episodes: int, length: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "ds"
        t0 = time.perf_counter()
        make(root, episodes, length)
        took = time.perf_counter() - t0
        print(f"\n(wrote {episodes} episodes x {length} frames in {took:.1f} s)")
        reader = open_dataset(root)

        def read_only() -> int:
            return sum(len(d["action"]) for _, d in reader.iter_episodes(columns=["action"]))

        tr, n = timed(read_only)
        ts, table = timed(segment_dataset, reader, SegmentationConfig(gripper="action[3]"))
        print("\n## segment_dataset vs reading the gripper column only")
        print("| frames | episodes | segments | read s | segment_dataset s | ratio | frames/s |")
        print("|---|---|---|---|---|---|---|")
        print(
            f"| {n:,} | {episodes} | {table.num_rows} | {tr:.3f} | {ts:.3f} | {ts / tr:.2f}x"
            f" | {n / ts:,.0f} |"
        )

        spans = spans_by_episode(table)

        def ours() -> np.ndarray:
            enc = ProprioEncoder(position=None).fit(reader, spans)
            return np.concatenate([enc.encode_episode(reader, ep, sp) for ep, sp in spans.items()])

        def read_both() -> int:
            cols = ["observation.state", "action"]
            return sum(len(d["action"]) for _, d in reader.iter_episodes(columns=cols))

        trd, _ = timed(read_both)
        te, got = timed(ours)
        tl, ref = timed(loop_proprio, reader, spans)
        err = float(np.abs(got - ref).max())
        print("\n## ProprioEncoder fit+encode vs per-segment loop (state 39-d, action 4-d)")
        print("| segments | dim | read-only s | encoder s | loop s | loop/encoder | max abs diff |")
        print("|---|---|---|---|---|---|---|")
        print(
            f"| {table.num_rows} | {got.shape[1]} | {trd:.3f} | {te:.3f} | {tl:.3f}"
            f" | {tl / te:.2f}x | {err:.1e} |"
        )
        print("(both read every episode once; the encoder keeps fit's raw features for encode)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=1000)
    p.add_argument("--length", type=int, default=200)
    args = p.parse_args()
    with threadpool_limits(1):
        table1()
        table23(args.episodes, args.length)


if __name__ == "__main__":
    main()

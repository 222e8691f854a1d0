"""Reader throughput: parquet frames/s and video-decode frames/s, against naive references.

For each dataset (the embedded Meta-World one, when present, and a generated
``--episodes``-episode v3.0 dataset written with :class:`LeRobotV3Writer`):

- parquet: ``reader.iter_episodes(["observation.state", "action"])`` over every episode,
  against a naive reader that opens the episode's whole parquet file with
  ``pyarrow.parquet.read_table`` and filters rows by ``episode_index`` (what a reader
  without row-group offsets does with v3.0 shared files).
- video, every frame: ``reader.read_frames(ep, cam, range(T))`` on a sample of episodes,
  against decoding the shared mp4 from its start up to the episode (no seek).
- video, 8 frames per episode (what the video segment encoders ask for), same reference.

The naive references run on a sample of episodes and report per-frame rates, so their
totals are extrapolated. Run with one thread on a quiet machine if you can:

    .venv/bin/python benchmarks/bench_reader.py [--episodes 1000] [--dataset PATH]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import av
import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq

from sieve.io.dispatch import open_dataset
from sieve.io.lerobot.reader import LeRobotReader
from sieve.io.lerobot.writer import LeRobotV3Writer


def generate(root: Path, n_episodes: int, *, seed: int = 0, size: int = 64) -> Path:
    """A v3.0 dataset shaped like Meta-World: 39-d state, 4-d action, one 64 px camera."""
    rng = np.random.default_rng(seed)
    feats = {
        "observation.state": {"dtype": "float32", "shape": [39], "names": None},
        "action": {"dtype": "float32", "shape": [4], "names": None},
        "observation.images.main": {"dtype": "video", "shape": [size, size, 3], "names": None},
    }
    yy, xx = np.mgrid[0:size, 0:size]
    with LeRobotV3Writer(root, fps=20, features=feats) as w:
        for ep in range(n_episodes):
            n = int(rng.integers(60, 140))
            state = np.cumsum(rng.normal(0, 0.02, size=(n, 39)), axis=0).astype(np.float32)
            action = rng.uniform(-1, 1, size=(n, 4)).astype(np.float32)
            # a moving blob over a gradient: compresses like a simple rendered scene
            cx = (size / 2 + size / 3 * np.sin(np.arange(n) / 10 + ep)).astype(int)
            frames = np.empty((n, size, size, 3), np.uint8)
            base = (xx * 2 + yy).astype(np.uint8)
            for t in range(n):
                img = np.stack([base, base // 2, 255 - base], axis=-1)
                img[(xx - cx[t]) ** 2 + (yy - size // 2) ** 2 < 40] = (250, 40, 40)
                frames[t] = img
            w.add_episode(
                {"observation.state": state, "action": action},
                task=f"task {ep % 5}",
                videos={"observation.images.main": frames},
            )
    return root


def _rate(frames: int, seconds: float) -> float:
    return frames / seconds if seconds > 0 else float("inf")


def bench_parquet(reader: LeRobotReader, sample: np.ndarray) -> tuple[float, float]:
    cols = [c for c in ("observation.state", "action") if c in reader.numeric_columns]
    t0 = time.perf_counter()
    frames = 0
    for _, data in reader.iter_episodes(columns=cols):
        frames += len(data[cols[0]])
    ours = _rate(frames, time.perf_counter() - t0)
    t0 = time.perf_counter()
    frames = 0
    for ep in sample:
        info = reader.episode(int(ep))
        table = pq.read_table(reader.root / info.data_path, columns=[*cols, "episode_index"])
        table = table.filter(pc.equal(table.column("episode_index"), int(ep)))
        arrays = {c: np.stack(table.column(c).to_numpy(zero_copy_only=False)) for c in cols}
        frames += len(arrays[cols[0]])
    naive = _rate(frames, time.perf_counter() - t0)
    return ours, naive


def _naive_decode(reader: LeRobotReader, ep: int, cam: str, idx: np.ndarray) -> int:
    """Decode from the start of the mp4 until the wanted frames are out (no seeking)."""
    ref = reader.episode(ep).videos[cam]
    want = set(np.round((ref.from_timestamp + idx / reader.fps) * reader.fps).astype(int).tolist())
    last = max(want)
    got = 0
    with av.open(str(reader.root / ref.path)) as c:
        for frame in c.decode(c.streams.video[0]):
            k = round(float(frame.pts * frame.time_base) * reader.fps)
            if k in want:
                frame.to_ndarray(format="rgb24")
                got += 1
            if k >= last:
                break
    return got


def bench_video(reader: LeRobotReader, sample: np.ndarray, *, every: bool) -> tuple[float, float]:
    cam = reader.cameras[0]

    def indices(ep: int) -> np.ndarray:
        n = reader.episode_length(ep)
        return np.arange(n) if every else np.unique(np.linspace(0, n - 1, 8).round().astype(int))

    t0 = time.perf_counter()
    frames = 0
    for ep in sample:
        frames += len(reader.read_frames(int(ep), cam, indices(int(ep))))
    ours = _rate(frames, time.perf_counter() - t0)
    t0 = time.perf_counter()
    frames = 0
    for ep in sample:
        frames += _naive_decode(reader, int(ep), cam, indices(int(ep)))
    naive = _rate(frames, time.perf_counter() - t0)
    return ours, naive


def run(name: str, root: Path, *, n_sample: int, seed: int) -> list[tuple[str, str, float, float]]:
    reader = open_dataset(root)
    rng = np.random.default_rng(seed)
    sample = np.sort(
        rng.choice(reader.episode_indices, size=min(n_sample, reader.num_episodes), replace=False)
    )
    rows = []
    ours, naive = bench_parquet(reader, sample)
    rows.append((name, "parquet state+action, all episodes", ours, naive))
    if reader.cameras:
        ours, naive = bench_video(reader, sample, every=True)
        rows.append((name, f"video decode, every frame ({len(sample)} eps)", ours, naive))
        ours, naive = bench_video(reader, sample, every=False)
        rows.append((name, f"video decode, 8 frames/ep ({len(sample)} eps)", ours, naive))
    desc = f"{reader.num_episodes} eps, {reader.num_frames} frames, {reader.version}"
    return [(f"{n} ({desc})", what, o, r) for n, what, o, r in rows]


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--episodes", type=int, default=1000, help="size of the generated dataset")
    ap.add_argument("--dataset", type=Path, default=None, help="also measure this dataset")
    ap.add_argument("--sample", type=int, default=40, help="episodes for the video / naive runs")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    try:  # one decoding thread per process keeps runs comparable on a shared machine
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:
        pass
    targets: list[tuple[str, Path]] = []
    if args.dataset is not None:
        targets.append(("given", args.dataset))
    else:
        try:
            from sieve.io.embedded import default_dataset_path

            targets.append(("embedded", Path(default_dataset_path())))
        except (ImportError, FileNotFoundError, OSError):
            print("(embedded dataset not available)")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        if args.episodes > 0:
            t0 = time.perf_counter()
            gen = generate(Path(tmp) / "gen", args.episodes, seed=args.seed)
            print(
                f"generated {args.episodes} episodes in {time.perf_counter() - t0:.1f} s"
                " (writer, libx264)"
            )
            targets.append(("generated", gen))
        for name, root in targets:
            rows += run(name, root, n_sample=args.sample, seed=args.seed)
    print()
    print("| dataset | measurement | sieve frames/s | naive frames/s | ratio |")
    print("|---|---|---:|---:|---:|")
    for name, what, ours, naive in rows:
        print(f"| {name} | {what} | {ours:,.0f} | {naive:,.0f} | {ours / naive:.1f}x |")


if __name__ == "__main__":
    main()

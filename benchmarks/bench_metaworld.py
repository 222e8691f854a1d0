"""Meta-World generation speed: expert steps/s, render frames/s, whole-generator frames/s.

Compares the generator's renderer (shadows, reflections and multisampling off) with a
reference renderer using MuJoCo's default scene settings, in the same run, and reports the
ratio. Single-threaded; the machine may be shared, so repeat before trusting a number.

    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_metaworld.py [--episodes 3] [--size 64]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco
import numpy as np

from sieve.sim.generate import generate_metaworld_dataset
from sieve.sim.metaworld_env import TASKS, expert_policy, make_env, rollout
from sieve.sim.quality import QualityMix


def expert_steps_per_s(task: str, episodes: int) -> tuple[float, int]:
    with make_env(task, seed=0) as env:
        pol = expert_policy(task)
        t0, steps = time.perf_counter(), 0
        for _ in range(episodes):
            steps += rollout(env, pol, max_steps=400, release_steps=15).length
        return steps / (time.perf_counter() - t0), steps


def render_fps(task: str, size: int, frames: int, *, fast: bool) -> float:
    """Frames/s of rendering a moving scene, fast settings vs MuJoCo's defaults."""
    with make_env(task, seed=0, render=True, image_size=size) as env:
        env.reset(seed=1)
        if fast:
            render = env.render
        else:  # reference: a plain mujoco.Renderer with the model's default quality
            model = env.raw.model
            model.vis.quality.offsamples = 4  # the scene file's own multisampling
            ref = mujoco.Renderer(model, size, size)

            def render() -> np.ndarray:
                ref.update_scene(env.raw.data, camera=env.camera)
                return ref.render()

        pol = expert_policy(task)
        obs, _ = env.reset(seed=1)
        t0 = time.perf_counter()
        for _ in range(frames):
            render()
            obs, *_ = env.step(np.clip(pol(obs), -1, 1))
        dt = time.perf_counter() - t0
        if not fast:
            ref.close()
        return frames / dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=3, help="expert episodes per task")
    ap.add_argument("--size", type=int, default=64, help="image size in pixels")
    ap.add_argument("--frames", type=int, default=100, help="frames per render measurement")
    args = ap.parse_args()

    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"MUJOCO_GL={os.environ['MUJOCO_GL']}  image {args.size}px  load average {load}")
    print("\n| task | expert steps/s (no render) | render fps fast | render fps default | ratio |")
    print("|---|---|---|---|---|")
    for task in TASKS:
        sps, _ = expert_steps_per_s(task, args.episodes)
        fast = render_fps(task, args.size, args.frames, fast=True)
        slow = render_fps(task, args.size, max(args.frames // 5, 10), fast=False)
        print(f"| {task} | {sps:,.0f} | {fast:,.0f} | {slow:,.1f} | {fast / slow:.1f}x |")

    mix = QualityMix(fractions={"clean": 0.5, "noisy": 0.25, "failed": 0.25})
    with tempfile.TemporaryDirectory() as tmp:
        frames = 0

        def count(info: dict[str, object]) -> None:
            nonlocal frames
            frames += int(info["length"])  # type: ignore[call-overload]

        t0 = time.perf_counter()
        generate_metaworld_dataset(
            Path(tmp) / "ds",
            tasks=list(TASKS),
            episodes_per_task=4,
            mix=mix,
            seed=0,
            image_size=args.size,
            progress=count,
        )
        wall = time.perf_counter() - t0
    print(
        f"\ngenerator end to end (5 tasks x 4 episodes, render + H.264 encode + parquet): "
        f"{frames} frames in {wall:.1f} s = {frames / wall:,.0f} frames/s"
    )


if __name__ == "__main__":
    main()

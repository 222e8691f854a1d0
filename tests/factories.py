"""Real, small LeRobot datasets for tests (v2.0, v2.1 and v3.0 layouts, with mp4 video).

Stable interface (other engineers' tests rely on it)::

    from factories import make_dataset, expected_frame, closed_mask

    root = make_dataset(
        tmp_path / "ds",
        version="v3.0",          # "v3.0" | "v2.1" | "v2.0"
        n_episodes=4,
        lengths=None,            # list of per-episode lengths; default 30, 36, 42, ... frames
        with_video=True,         # one camera "observation.images.main" as mp4
        gripper=None,            # see below
        state_dim=8,
        action_dim=4,
        image_size=(32, 32),     # (H, W), even numbers
        seed=0,
        fps=10,
        tasks=None,              # list of task strings, used round-robin; default 2 tasks
        gripper_names=True,      # feature names mention "gripper" (for auto-detection)
        episodes_per_file=None,  # v3.0 only: start a new parquet/mp4 after this many episodes
        cameras=None,            # camera keys; default ("observation.images.main",)
    ) -> Path

The gripper: ``gripper`` is ``None`` (each episode closes at 1/3 and opens at 2/3 of its
length), or a list with one list of toggle frames per episode (the gripper starts open and
flips state at each listed frame; two flips close together make a short jitter), or a
callable ``(episode_index, length) -> bool array (T,)`` (True = closed). The signal is
written twice, in Meta-World's conventions:

- ``action[-1]``: gripper effort, +1 closed / -1 open;
- ``observation.state[-1]``: gripper opening, 0.0 closed / 1.0 open.

``closed_mask(gripper, ep, length)`` returns the closed mask a spec produces, so a test can
compute what it expects from the same spec it wrote.

Frames: camera frame ``t`` of episode ``ep`` is ``expected_frame(ep, t, image_size)``:
a flat brightness that differs by 6 grey levels between neighbouring frames (red, green),
a blue level that steps every 26 frames, plus a horizontal ramp, so decoded frames can be
matched to their index (unique up to 416 frames) within codec error.

Numeric columns are float32; the state is a seeded random walk, so two episodes never
coincide. Everything is written through real files: v3.0 with
:class:`sieve.io.lerobot.writer.LeRobotV3Writer`, v2.x with the per-episode layout of
lerobot <= 0.3 (``data/chunk-000/episode_000000.parquet``,
``videos/chunk-000/<key>/episode_000000.mp4``, ``meta/episodes.jsonl``,
``meta/tasks.jsonl``, ``meta/episodes_stats.jsonl`` for v2.1, ``meta/stats.json``).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sieve.io.lerobot import layout
from sieve.io.lerobot._stats import aggregate_stats, numeric_stats, stats_to_json, video_stats
from sieve.io.lerobot.video import VideoFileEncoder, probe_video_info
from sieve.io.lerobot.writer import LeRobotV3Writer, arrow_column

__all__ = [
    "DEFAULT_CAMERA",
    "closed_mask",
    "expected_frame",
    "make_dataset",
    "make_episode",
    "pick_place_episode",
]

DEFAULT_CAMERA = "observation.images.main"
GripperSpec = Sequence[Sequence[int]] | Callable[[int, int], np.ndarray] | None


def closed_mask(gripper: GripperSpec, ep: int, length: int) -> np.ndarray:
    """The gripper-closed mask (T,) bool of episode ``ep`` under ``gripper`` (see module doc)."""
    if gripper is None:
        mask = np.zeros(length, dtype=bool)
        mask[length // 3 : (2 * length) // 3] = True
        return mask
    if callable(gripper):
        mask = np.asarray(gripper(ep, length), dtype=bool)
        if mask.shape != (length,):
            raise ValueError(f"gripper callable returned shape {mask.shape}, wanted ({length},)")
        return mask
    toggles = sorted(int(t) for t in gripper[ep])
    state = np.zeros(length, dtype=np.int64)
    for t in toggles:
        if 0 <= t < length:
            state[t:] += 1
    return (state % 2).astype(bool)


def expected_frame(ep: int, t: int, image_size: tuple[int, int] = (32, 32)) -> np.ndarray:
    """The frame the factory wrote for episode ``ep``, frame ``t``: uint8 (H, W, 3)."""
    h, w = image_size
    level = 40 + (6 * t + 23 * ep) % 160
    ramp = np.linspace(0, 30, w)[None, :, None]
    img = np.broadcast_to(level + ramp, (h, w, 3)).copy()
    img[..., 1] += 10  # channels differ a little
    img[..., 2] = 40 + 12 * ((t // 26) % 16) + ramp[..., 0]  # tells apart t and t + 26k
    return np.clip(img, 0, 255).astype(np.uint8)


def make_episode(
    ep: int,
    length: int,
    *,
    rng: np.random.Generator,
    state_dim: int,
    action_dim: int,
    gripper: GripperSpec = None,
) -> dict[str, np.ndarray]:
    """One episode's numeric columns (see module doc for the gripper convention)."""
    closed = closed_mask(gripper, ep, length)
    state = np.cumsum(rng.normal(0.0, 0.05, size=(length, state_dim)), axis=0).astype(np.float32)
    state[:, -1] = np.where(closed, 0.0, 1.0)
    action = rng.uniform(-1.0, 1.0, size=(length, action_dim)).astype(np.float32)
    action[:, -1] = np.where(closed, 1.0, -1.0)
    return {"observation.state": state, "action": action}


def _features(
    state_dim: int,
    action_dim: int,
    cameras: Sequence[str],
    image_size: tuple[int, int],
    gripper_names: bool,
) -> dict[str, dict[str, Any]]:
    state_names = [f"joint_{i}" for i in range(state_dim - 1)] + [
        "gripper_opening" if gripper_names else f"joint_{state_dim - 1}"
    ]
    action_names = [f"delta_{i}" for i in range(action_dim - 1)] + [
        "gripper" if gripper_names else f"delta_{action_dim - 1}"
    ]
    feats: dict[str, dict[str, Any]] = {
        "observation.state": {"dtype": "float32", "shape": [state_dim], "names": state_names},
        "action": {"dtype": "float32", "shape": [action_dim], "names": action_names},
    }
    for cam in cameras:
        feats[cam] = {
            "dtype": "video",
            "shape": [image_size[0], image_size[1], 3],
            "names": ["height", "width", "channels"],
        }
    return feats


def make_dataset(
    root: str | Path,
    *,
    version: str = "v3.0",
    n_episodes: int = 4,
    lengths: Sequence[int] | None = None,
    with_video: bool = True,
    gripper: GripperSpec = None,
    state_dim: int = 8,
    action_dim: int = 4,
    image_size: tuple[int, int] = (32, 32),
    seed: int = 0,
    fps: int = 10,
    tasks: Sequence[str] | None = None,
    gripper_names: bool = True,
    episodes_per_file: int | None = None,
    cameras: Sequence[str] | None = None,
) -> Path:
    """Write a real LeRobot dataset at ``root`` and return ``root`` (see the module doc)."""
    root = Path(root)
    if version not in layout.SUPPORTED_VERSIONS:
        raise ValueError(f"version must be one of {layout.SUPPORTED_VERSIONS}, got {version!r}")
    if lengths is None:
        lengths = [30 + 6 * (i % 5) for i in range(n_episodes)]
    if len(lengths) != n_episodes:
        raise ValueError(f"lengths has {len(lengths)} entries for {n_episodes} episodes")
    tasks = list(tasks) if tasks is not None else ["pick up the cube", "open the drawer"]
    cams = list(cameras) if cameras is not None else [DEFAULT_CAMERA]
    if not with_video:
        cams = []
    rng = np.random.default_rng(seed)
    feats = _features(state_dim, action_dim, cams, image_size, gripper_names)
    episodes = []
    for ep in range(n_episodes):
        data = make_episode(
            ep,
            int(lengths[ep]),
            rng=rng,
            state_dim=state_dim,
            action_dim=action_dim,
            gripper=gripper,
        )
        frames = {
            cam: np.stack([expected_frame(ep, t, image_size) for t in range(int(lengths[ep]))])
            for cam in cams
        }
        episodes.append((data, tasks[ep % len(tasks)], frames))

    if version == "v3.0":
        with LeRobotV3Writer(
            root,
            fps=fps,
            features=feats,
            robot_type="test_arm",
            episodes_per_file=episodes_per_file,
        ) as writer:
            for data, task, frames in episodes:
                writer.add_episode(data, task=task, videos=frames)
        return root
    _write_v2(root, version=version, fps=fps, features=feats, episodes=episodes, cameras=cams)
    return root


def _write_jsonl(path: Path, rows: list[dict[str, Any]]) -> None:
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def _write_v2(
    root: Path,
    *,
    version: str,
    fps: int,
    features: dict[str, dict[str, Any]],
    episodes: list[tuple[dict[str, np.ndarray], str, dict[str, np.ndarray]]],
    cameras: list[str],
) -> None:
    chunks_size = layout.DEFAULT_CHUNK_SIZE
    (root / "meta").mkdir(parents=True, exist_ok=False)
    all_feats = {**features, **{k: dict(v) for k, v in layout.DEFAULT_FEATURES.items()}}
    task_ids: dict[str, int] = {}
    ep_rows, ep_stats_rows, all_stats = [], [], []
    total = 0
    for ep, (data, task, frames) in enumerate(episodes):
        length = len(next(iter(data.values())))
        task_index = task_ids.setdefault(task, len(task_ids))
        frame_index = np.arange(length, dtype=np.int64)
        cols = dict(data)
        cols.update(
            {
                "timestamp": (frame_index / fps).astype(np.float32),
                "frame_index": frame_index,
                "episode_index": np.full(length, ep, dtype=np.int64),
                "index": frame_index + total,
                "task_index": np.full(length, task_index, dtype=np.int64),
            }
        )
        table = pa.table(
            {
                name: arrow_column(
                    values, all_feats[name]["dtype"], tuple(all_feats[name]["shape"])
                )
                for name, values in cols.items()
            }
        )
        path = root / layout.data_path_v2(ep, chunks_size)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, path)
        stats = {
            name: numeric_stats(np.asarray(values, dtype=np.float64).reshape(length, -1))
            for name, values in cols.items()
        }
        for cam in cameras:
            vpath = root / layout.video_path_v2(ep, cam, chunks_size)
            h, w = frames[cam].shape[1:3]
            enc = VideoFileEncoder(vpath, fps=fps, width=w, height=h)
            enc.add_frames(frames[cam])
            enc.close()
            stats[cam] = video_stats(frames[cam])
        ep_rows.append({"episode_index": ep, "tasks": [task], "length": length})
        ep_stats_rows.append({"episode_index": ep, "stats": stats_to_json(stats)})
        all_stats.append(stats)
        total += length
    for cam in cameras:
        info = probe_video_info(root / layout.video_path_v2(0, cam, chunks_size))
        all_feats[cam]["info"] = info
    n = len(episodes)
    info_json = {
        "codebase_version": version,
        "robot_type": "test_arm",
        "total_episodes": n,
        "total_frames": total,
        "total_tasks": len(task_ids),
        "total_videos": n * len(cameras),
        "total_chunks": (n - 1) // chunks_size + 1,
        "chunks_size": chunks_size,
        "fps": fps,
        "splits": {"train": f"0:{n}"},
        "data_path": layout.DATA_PATH_V2,
        "video_path": layout.VIDEO_PATH_V2 if cameras else None,
        "features": all_feats,
    }
    (root / layout.INFO_PATH).write_text(json.dumps(info_json, indent=4))
    _write_jsonl(root / layout.EPISODES_JSONL, ep_rows)
    _write_jsonl(
        root / layout.TASKS_JSONL,
        [{"task_index": i, "task": t} for t, i in sorted(task_ids.items(), key=lambda x: x[1])],
    )
    if version == "v2.1":
        _write_jsonl(root / layout.EPISODES_STATS_JSONL, ep_stats_rows)
    (root / layout.STATS_PATH).write_text(json.dumps(stats_to_json(aggregate_stats(all_stats))))


def pick_place_episode(rng: np.random.Generator, kind: str) -> tuple[np.ndarray, np.ndarray]:
    """A point-mass pick-and-place by a closed-loop scripted expert, with a known quality.

    ``kind``: "clean", "noisy" (Gaussian action noise, recorded as executed) or "slow"
    (lower speed limit). Returns (states, actions): state = [ee xyz, gripper, object xyz,
    goal xyz] (10), action = [dxyz, gripper effort] (4). Used where a baseline must be
    checked on episodes whose quality is known (tests and benchmarks/bench_baselines.py).
    """
    obj = np.r_[rng.uniform(-0.3, 0.3, 2), 0.0]
    goal = np.r_[rng.uniform(-0.3, 0.3, 2), 0.2]
    ee = np.r_[rng.uniform(-0.3, 0.3, 2), 0.3]
    vmax = 0.005 if kind == "slow" else 0.012
    sigma = 0.012 if kind == "noisy" else 0.0
    waypoints = [
        (obj + np.array([0.0, 0.0, 0.1]), 0.0),
        (obj.copy(), 0.0),
        (obj.copy(), 1.0),
        (obj + np.array([0.0, 0.0, 0.15]), 1.0),
        (goal, 1.0),
    ]
    states, actions = [], []
    w, hold, grip = 0, 0, 0.0
    for _ in range(400):
        target, g = waypoints[w]
        a = np.r_[np.clip(0.5 * (target - ee), -vmax, vmax), 2 * g - 1]
        a[:3] += rng.normal(0.0, sigma, 3)
        states.append(np.r_[ee, grip, obj, goal])
        actions.append(a)
        ee = ee + a[:3]
        grip = float(a[3] > 0)
        if grip and w >= 2:
            obj = ee.copy()
        if np.linalg.norm(target - ee) < 0.02:
            if w and g != waypoints[w - 1][1] and hold < 3:
                hold += 1
            else:
                hold, w = 0, w + 1
                if w == len(waypoints):
                    break
    return np.asarray(states, np.float32), np.asarray(actions, np.float32)

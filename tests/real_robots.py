"""Datasets modelled on real recordings whose end effectors are not called "gripper".

Each builder writes a LeRobot dataset to disk and returns its root:

* :func:`g1_dataset`: a Unitree G1 with two six-joint Inspire hands (LeRobot v2.1, 26
  named joints, ``kRightHandIndex`` ...): the right hand's four fingers close and open at
  :data:`G1_EVENTS`, its thumb bends the other way, its thumb rotation barely moves, the
  left hand is idle;
* :func:`two_hand_dataset`: a two-hand robot converted for openpi (v3.0, columns ``state``
  and ``actions``, names ``left_hand.joint_0.pos`` ...): both hands grasp, at
  :data:`LEFT_EVENTS` and :data:`RIGHT_EVENTS`;
* :func:`so101_dataset`: an SO-101 arm (v3.0) whose ``gripper.pos`` is larger when open,
  grasping at :data:`SO101_EVENTS`.

With ``video=True`` each has one camera, :data:`CAMERA`, whose frames are
:func:`factories.expected_frame`; the G1's ``missing_videos`` are deleted afterwards (as
in upstream copies that lack some mp4 files), the two-hand set's ``to_timestamp`` can be
written one frame short in every episode (as in many converted datasets).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq

from factories import _write_v2, expected_frame
from sieve.io.lerobot import layout
from sieve.io.lerobot.writer import LeRobotV3Writer

FPS = 10
CAMERA = "observation.images.head"
IMAGE_SIZE = (32, 32)
TASK = "pick up the cup"


def grasp(length: int, events: Sequence[int], open_v: float, closed_v: float) -> np.ndarray:
    """A joint at ``open_v`` that moves to ``closed_v`` over 4 frames at the 1st, 3rd, ...
    event (a grasp) and back at the 2nd, 4th, ... (a release)."""
    out = np.empty(length)
    level, held_from = open_v, 0
    for k, frame in enumerate([*events, length]):
        out[held_from:frame] = level
        if frame >= length:
            break
        target = closed_v if k % 2 == 0 else open_v
        stop = min(length, frame + 4)
        out[frame:stop] = np.linspace(level, target, 5)[1 : 1 + stop - frame]
        level, held_from = target, stop
    return out


def feature(names: list[str]) -> dict[str, Any]:
    return {"dtype": "float32", "shape": [len(names)], "names": {"motors": names}}


def write(
    root: Path,
    version: str,
    features: dict[str, Any],
    episodes: list[dict],
    *,
    video: bool = False,
) -> Path:
    """``episodes`` written as a LeRobot ``version`` dataset at ``root``, each with the
    factory's frames for :data:`CAMERA` when ``video``."""
    if video:
        features = {
            **features,
            CAMERA: {
                "dtype": "video",
                "shape": [*IMAGE_SIZE, 3],
                "names": ["height", "width", "channels"],
            },
        }
    clips: list[dict[str, np.ndarray]] = []
    for ep, data in enumerate(episodes):
        length = len(next(iter(data.values())))
        frames = [expected_frame(ep, t, IMAGE_SIZE) for t in range(length)]
        clips.append({CAMERA: np.stack(frames)} if video else {})
    if version == "v3.0":
        with LeRobotV3Writer(root, fps=FPS, features=features, robot_type="test") as writer:
            for data, frames in zip(episodes, clips, strict=True):
                writer.add_episode(data, task=TASK, videos=frames or None)
    else:
        rows = [(data, TASK, frames) for data, frames in zip(episodes, clips, strict=True)]
        cams = [CAMERA] if video else []
        _write_v2(root, version=version, fps=FPS, features=features, episodes=rows, cameras=cams)
    return root


# -- a G1 with two Inspire hands -----------------------------------------------------------

G1_ARM = [
    "ShoulderPitch", "ShoulderRoll", "ShoulderYaw", "Elbow", "WristRoll", "WristPitch", "WristYaw"
]  # fmt: skip
G1_HAND = ["Pinky", "Ring", "Middle", "Index", "ThumbBend", "ThumbRotation"]
G1_NAMES = (
    [f"kLeft{j}" for j in G1_ARM]
    + [f"kRight{j}" for j in G1_ARM]
    + [f"kLeftHand{j}" for j in G1_HAND]
    + [f"kRightHand{j}" for j in G1_HAND]
)
RIGHT_FINGERS = [G1_NAMES.index(f"kRightHand{j}") for j in ("Pinky", "Ring", "Middle", "Index")]
G1_EVENTS = [[20, 50], [15, 45, 70, 95], [30, 60], [25, 55], [18, 48, 66, 90], [22, 52]] * 2


def g1_dataset(root: Path, *, video: bool = False, missing_videos: Sequence[int] = ()) -> Path:
    """The G1 (v2.1), its camera's mp4 files of ``missing_videos`` deleted."""
    rng = np.random.default_rng(7)
    episodes = []
    for events in G1_EVENTS:
        length = int(rng.integers(110, 130))
        q = np.cumsum(rng.normal(0, 0.02, size=(length, 26)), axis=0)  # arms wander
        left_hand = slice(14, 20)
        q[:, left_hand] = 1.0 + rng.normal(0, 0.002, size=(length, 6))  # idle, open
        for k, dim in enumerate(RIGHT_FINGERS):  # 1 = open, a finger closes to 0.1-0.4
            q[:, dim] = grasp(length, events, 1.0, 0.1 + 0.1 * k) + rng.normal(0, 0.01, length)
        # the thumb bends a little the other way, and shakes
        bend = grasp(length, events, 0.2, 0.5) + rng.normal(0, 0.05, length)
        q[:, G1_NAMES.index("kRightHandThumbBend")] = bend
        q[:, -1] = 0.5 + rng.normal(0, 0.01, length)  # the thumb rotation barely moves
        action = q.astype(np.float32)
        state = np.vstack([q[:1], q[:1], q[:-2]]) + rng.normal(0, 0.003, size=q.shape)
        episodes.append({"observation.state": state.astype(np.float32), "action": action})
    feats = {"observation.state": feature(G1_NAMES), "action": feature(G1_NAMES)}
    write(root, "v2.1", feats, episodes, video=video)
    for ep in missing_videos:
        (root / layout.video_path_v2(ep, CAMERA, layout.DEFAULT_CHUNK_SIZE)).unlink()
    return root


# -- two hands, columns state / actions ----------------------------------------------------

TWO_HAND_NAMES = [
    f"{side}_{part}.joint_{j}.pos"
    for side in ("left", "right")
    for part, n in (("arm", 7), ("hand", 6))
    for j in range(n)
]
LEFT_EVENTS = [[20, 45], [60, 85], [15, 40], [55, 80]] * 2
RIGHT_EVENTS = [[60, 85], [20, 40], [55, 80], [15, 35]] * 2


def two_hand_dataset(root: Path, *, video: bool = False, short_to_timestamp: bool = False) -> Path:
    """The left hand closes by its joints going down (one, joint_0, noisily up), the right
    hand by its joints going up (joint_0 noisily down): a hand's mean would cancel out.
    ``short_to_timestamp``: every episode's video window ends one frame early."""
    rng = np.random.default_rng(11)
    episodes = []
    for left, right in zip(LEFT_EVENTS, RIGHT_EVENTS, strict=True):
        length = 100
        q = np.cumsum(rng.normal(0, 0.02, size=(length, 26)), axis=0)
        for base, events, sign in ((7, left, -1.0), (20, right, 1.0)):
            for j in range(6):
                direction = -sign if j == 0 else sign
                noise = 0.15 if j == 0 else 0.01 * (j + 1)
                q[:, base + j] = direction * grasp(length, events, 0.0, 1.2) + rng.normal(
                    0, noise, length
                )
        state = (q + rng.normal(0, 0.01, size=q.shape)).astype(np.float32)
        episodes.append({"state": state, "actions": q.astype(np.float32)})
    feats = {"state": feature(TWO_HAND_NAMES), "actions": feature(TWO_HAND_NAMES)}
    write(root, "v3.0", feats, episodes, video=video)
    if short_to_timestamp:
        column = layout.video_column(CAMERA, "to_timestamp")
        for path in sorted((root / layout.EPISODES_DIR_V3).rglob("*.parquet")):
            table = pq.read_table(path)
            shorter = pc.subtract(table.column(column), 1.0 / FPS)
            pq.write_table(
                table.set_column(table.column_names.index(column), column, shorter), path
            )
    return root


# -- an SO-101 arm, larger gripper.pos = open ----------------------------------------------

SO101_JOINTS = [
    "shoulder_pan",
    "shoulder_lift",
    "elbow_flex",
    "wrist_flex",
    "wrist_roll",
    "gripper",
]
SO101_NAMES = [f"{j}.pos" for j in SO101_JOINTS]
SO101_EVENTS = [[25, 60], [30, 70], [20, 55], [35, 65], [28, 58], [22, 62]]


def so101_dataset(root: Path, *, video: bool = False) -> Path:
    rng = np.random.default_rng(5)
    episodes = []
    for events in SO101_EVENTS:
        length = 90
        q = 20 * np.cumsum(rng.normal(0, 0.05, size=(length, 6)), axis=0)
        q[:, 5] = grasp(length, events, 35.0, 3.0) + rng.normal(0, 0.3, length)
        action = q.astype(np.float32)
        state = (q + rng.normal(0, 0.5, size=q.shape)).astype(np.float32)
        episodes.append({"observation.state": state, "action": action})
    feats = {"observation.state": feature(SO101_NAMES), "action": feature(SO101_NAMES)}
    return write(root, "v3.0", feats, episodes, video=video)


def segment_cuts(out: Path) -> dict[int, list[tuple[int, int]]]:
    """Per episode, (start_frame, gripper_state) of every segment of the run at ``out``."""
    rows = pq.read_table(out / "segments.parquet").to_pylist()
    found: dict[int, list[tuple[int, int]]] = {}
    for r in sorted(rows, key=lambda r: (r["episode_index"], r["start_frame"])):
        found.setdefault(r["episode_index"], []).append((r["start_frame"], r["gripper_state"]))
    return found

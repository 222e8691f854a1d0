"""A pool whose recording sessions leave an offset on the joints that do not move.

Real recordings of a two-hand robot (issue 37) are made in sessions, blocks of
consecutive episodes: between sessions the idle arm and hand rest in another pose. An
encoder of absolute poses then sees the session in every segment, and K-Means splits
primitives by session instead of by motion. :func:`write_session_pool` writes such a pool
as a LeRobot dataset with what each segment is known to be:

* ``observation.state`` (16 dims): a right arm of 6 joints that moves, a right gripper
  (dim 6: 0 open, 1 closed, flipping at every segment boundary) and a finger that follows
  it, a left arm of 6 joints and a left hand of 2 that stay where they are;
* ``action``: the next frame's state, with noise;
* each segment moves the right arm along one of ``n_motions`` fixed directions (its motion
  class), from wherever the previous segment ended; every session adds its own constant
  offset to the 8 idle dimensions, and every dimension carries small noise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sieve.errors import ConfigError

__all__ = [
    "GRIPPER_SPEC",
    "SessionPool",
    "add_session_field",
    "primitive_agreement",
    "write_session_pool",
]

_ARM = slice(0, 6)
_GRIPPER = 6
_FINGER = 7
_IDLE = slice(8, 16)
_DIM = 16
#: The end-effector signal of the pool (``--gripper`` syntax).
GRIPPER_SPEC = f"observation.state[{_GRIPPER}]"
_NAMES = [
    *(f"right_arm_{i}" for i in range(6)),
    "right_gripper",
    "right_finger",
    *(f"left_arm_{i}" for i in range(6)),
    "left_hand_0",
    "left_hand_1",
]


@dataclass(frozen=True)
class SessionPool:
    """The dataset written and what each of its segments is."""

    root: Path
    session: np.ndarray
    """Session of each episode, (n_episodes,) int."""
    spans: dict[int, list[tuple[int, int]]]
    """Episode -> its segments' ``[start, end)`` frames (cut at the gripper's flips)."""
    motion: dict[int, list[int]]
    """Episode -> the motion class of each of its segments."""


def write_session_pool(
    root: str | Path,
    *,
    sessions: Sequence[int] = (10, 20, 10),
    segments_per_episode: int = 3,
    n_motions: int = 4,
    offset_scale: float = 0.6,
    amplitude: float = 0.5,
    noise: float = 0.005,
    seed: int = 0,
    fps: int = 10,
    interleaved: bool = False,
) -> SessionPool:
    """Write the pool at ``root`` (a LeRobot v3.0 dataset; see the module docstring).

    ``sessions``: episodes per session, in recording order. ``offset_scale``: the standard
    deviation of each session's offset of each idle dimension; ``amplitude``: how far a
    segment moves the arm (norm of its direction); ``noise``: per-frame noise of every dim.
    ``interleaved``: the sessions' episodes are shuffled over the episode indices (no
    contiguous blocks; only a session field in the metadata can show them).
    """
    from sieve.io.lerobot.writer import LeRobotV3Writer

    if not sessions or any(int(n) < 1 for n in sessions) or n_motions < 1:
        raise ConfigError("sessions need at least one episode each, and n_motions >= 1")
    if segments_per_episode < 1:
        raise ConfigError(f"segments_per_episode must be >= 1, got {segments_per_episode}")
    rng = np.random.default_rng(seed)
    directions = rng.normal(size=(n_motions, 6))
    directions *= amplitude / np.linalg.norm(directions, axis=1, keepdims=True)
    offsets = rng.normal(scale=offset_scale, size=(len(sessions), _IDLE.stop - _IDLE.start))
    session = np.repeat(np.arange(len(sessions)), [int(n) for n in sessions])
    if interleaved:
        session = rng.permutation(session)
    features = {
        "observation.state": {"dtype": "float32", "shape": [_DIM], "names": _NAMES},
        "action": {"dtype": "float32", "shape": [_DIM], "names": _NAMES},
    }
    spans: dict[int, list[tuple[int, int]]] = {}
    motion: dict[int, list[int]] = {}
    with LeRobotV3Writer(Path(root), fps=fps, features=features, robot_type="two_arm") as w:
        for ep, s in enumerate(session.tolist()):
            classes = rng.integers(n_motions, size=segments_per_episode)
            lengths = rng.integers(20, 41, size=segments_per_episode)
            state = _episode_states(rng, directions, classes, lengths, offsets[s], noise)
            action = np.vstack([state[1:], state[-1:]]) + rng.normal(scale=noise, size=state.shape)
            w.add_episode(
                {
                    "observation.state": state.astype(np.float32),
                    "action": action.astype(np.float32),
                },
                task="move the right arm",
            )
            ends = np.cumsum(lengths)
            spans[ep] = [(int(e - n), int(e)) for e, n in zip(ends, lengths, strict=True)]
            motion[ep] = [int(c) for c in classes]
    return SessionPool(Path(root), session, spans, motion)


def add_session_field(pool: SessionPool, name: str = "recorded_at") -> None:
    """Record each episode's session in ``meta/episodes`` as a recording script would: a
    column ``name`` holding the session's day and a time of day (``2024-05-01T09:00:00``
    for session 0, the next day for session 1, ...), which the LeRobot reader hands to the
    session check (sieve.io.lerobot.session_fields)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from sieve.io.atomic import atomic_path

    [path] = sorted((pool.root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    table = pq.read_table(path)
    if name in table.column_names:
        raise ConfigError(f"{path} has a column {name!r} already; choose another name")
    session = {ep: int(pool.session[ep]) for ep in range(len(pool.session))}
    days = [
        f"2024-05-{1 + session[int(ep)]:02d}T09:00:00"
        for ep in table.column("episode_index").to_pylist()
    ]
    with atomic_path(path) as tmp:
        pq.write_table(table.append_column(name, pa.array(days)), tmp)


def _episode_states(
    rng: np.random.Generator,
    directions: np.ndarray,
    classes: np.ndarray,
    lengths: np.ndarray,
    offset: np.ndarray,
    noise: float,
) -> np.ndarray:
    """One episode's states: each segment a smooth move along its class's direction."""
    pieces = []
    arm = rng.normal(scale=0.1, size=6)
    for i, (c, n) in enumerate(zip(classes.tolist(), lengths.tolist(), strict=True)):
        progress = 0.5 - 0.5 * np.cos(np.pi * np.arange(1, n + 1) / n)  # eases in and out
        x = np.zeros((n, _DIM))
        x[:, _ARM] = arm + progress[:, None] * directions[c]
        x[:, _GRIPPER] = x[:, _FINGER] = float(i % 2)
        x[:, _IDLE] = offset
        pieces.append(x)
        arm = x[-1, _ARM]
    states = np.vstack(pieces)
    return states + rng.normal(scale=noise, size=states.shape)


def primitive_agreement(pool: SessionPool, features: str, *, seed: int = 0) -> dict[str, float]:
    """Encode ``pool`` with the proprio encoder (``features``: ``pose``, ``motion`` or
    ``auto``), find primitives as ``sieve select`` does (PCA, K by the criterion, K-Means;
    with ``auto``, encoding again with motion where the setup check sees sessions) and say
    how much the primitive ids follow the session and the motion class: normalised mutual
    information and adjusted Rand index of the primitive id with each label, over
    segments, the K found and (``switched``) whether ``auto`` chose motion."""
    from sklearn.metrics import adjusted_rand_score, normalized_mutual_info_score

    from sieve.io.dispatch import open_dataset
    from sieve.pipeline.config import SelectConfig
    from sieve.pipeline.run import select_from_dataset
    from sieve.stages.segmentation import SegmentationConfig, segment_dataset

    reader = open_dataset(pool.root)
    table = segment_dataset(reader, SegmentationConfig(gripper=GRIPPER_SPEC))
    options = {"features": features, "gripper": GRIPPER_SPEC}
    config = SelectConfig.from_options(seed=seed, encoder_options=options)
    run = select_from_dataset(reader, 0.5, config=config, segments=table)
    seg = run.segments
    episodes = seg.column("episode_index").to_numpy()
    middles = (seg.column("start_frame").to_numpy() + seg.column("end_frame").to_numpy()) // 2
    motion = [
        next(c for (s, e), c in zip(pool.spans[ep], pool.motion[ep], strict=True) if s <= m < e)
        for ep, m in zip(episodes.tolist(), middles.tolist(), strict=True)
    ]
    session = pool.session[episodes]
    primitive = seg.column("primitive").to_numpy()
    return {
        "k": float(run.k),
        "nmi_session": float(normalized_mutual_info_score(session, primitive)),
        "nmi_motion": float(normalized_mutual_info_score(motion, primitive)),
        "ari_session": float(adjusted_rand_score(session, primitive)),
        "ari_motion": float(adjusted_rand_score(motion, primitive)),
        "switched": float("proprio_features" in run.extra),
    }

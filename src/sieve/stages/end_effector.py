"""Finding an end effector by its names and by how it moves (used by ``detect_gripper``).

Many robots do not call their end effector "gripper": a humanoid's dexterous hands have
joints named ``kRightHandIndex`` or ``left_hand.joint_5.pos``, a claw is a ``jaw``. This
module answers two questions on plain names and arrays (no reader, no spec):

* **Which dimensions could be an end effector?** :func:`find_candidates` splits feature keys
  and per-dimension names into lower-case tokens (camelCase, digits and separators split:
  ``kLeftHandThumbBend`` -> ``k left hand thumb bend``) and keeps the dimensions that have a
  hand, finger or gripper token (:data:`END_EFFECTOR_TOKENS`) and no pose token (an ``x``
  or a ``yaw`` is where the hand is, not whether it holds). A ``left``/``right`` token
  puts a dimension on that arm.
* **Which of them shows grasps?** :func:`score_motion` scores each dimension on a sample of
  episodes: how two-valued it is at the midpoint of its range, how many of its threshold
  crossings hold for ``min_hold`` frames, how many episodes have such a flip, and whether
  the flips per episode stay few. :func:`best_per_side` then keeps, per arm, the one
  dimension that scores best (one finger, not a mean over a hand whose joints may move in
  opposite directions), and the arms whose best dimension shows grasps at all.

:func:`name_polarity` reads "larger means open" or "larger means closed" off a name
(``gripper_opening``, ``closedness``), where a name says so.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "END_EFFECTOR_TOKENS",
    "Candidate",
    "MotionScore",
    "best_per_side",
    "find_candidates",
    "name_polarity",
    "name_side",
    "name_tokens",
    "score_motion",
]

#: Tokens that name a gripper, a hand or one of its fingers.
END_EFFECTOR_TOKENS = frozenset(
    {
        "gripper", "grippers", "grip", "hand", "hands", "finger", "fingers", "fingertip",
        "thumb", "index", "middle", "ring", "pinky", "little", "claw", "jaw", "jaws",
        "pinch", "grasp",
    }
)  # fmt: skip
#: Tokens of a pose, a speed or a load: such a dimension says where a hand is, not its grasp.
_POSE_TOKENS = frozenset(
    {
        "x", "y", "z", "roll", "pitch", "yaw", "quat", "quaternion", "qx", "qy", "qz", "qw",
        "pose", "vel", "velocity", "velocities", "acc", "acceleration", "torque", "torques",
        "force", "forces", "current", "temperature", "temp",
    }
)  # fmt: skip
_SIDES = {"left": "left", "l": "left", "lh": "left", "right": "right", "r": "right", "rh": "right"}
_OPEN_TOKENS = frozenset({"open", "opening", "openness", "aperture", "gap", "width"})
_CLOSED_TOKENS = frozenset({"closed", "closedness", "closure", "close", "closing"})
_WORD_RE = re.compile(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+")

#: A side is used when its best dimension scores at least this much ...
MIN_SCORE = 0.1
#: ... and at least this share of the best side's score.
MIN_SHARE = 0.25
# More persistent flips than this per flipping episode is oscillation, not grasps.
_FLIPS_PER_EPISODE = 8.0
# Within this share of the best score a candidate counts as good as the best.
_NEAR_BEST = 0.95
# A dimension that moves less than this share of its arm's widest mover barely moves.
_SPAN_SHARE = 0.25


def name_tokens(text: str) -> list[str]:
    """Lower-case words of a key or name: ``kRightHandIndex`` -> ``[k, right, hand, index]``."""
    return [word.lower() for word in _WORD_RE.findall(str(text))]


@dataclass(frozen=True)
class Candidate:
    """One dimension that may be an end effector."""

    column: str
    index: int
    label: str
    """The dimension's name, or ``column[index]`` when the feature names none."""
    side: str | None
    """``"left"``, ``"right"`` or ``None`` (one arm, or not said)."""

    @property
    def where(self) -> str:
        """The dimension as a ``--gripper`` spec."""
        return f"{self.column}[{self.index}]"


def _side(tokens: Sequence[str]) -> str | None:
    return next((_SIDES[t] for t in tokens if t in _SIDES), None)


def name_side(name: str) -> str | None:
    """The arm a key or a name is on: ``"left"`` (``left_gripper``, ``kLeftHandIndex``,
    ``l_finger``), ``"right"``, or ``None`` when it does not say."""
    return _side(name_tokens(name))


def find_candidates(columns: Sequence[tuple[str, int, list[str] | None]]) -> list[Candidate]:
    """The dimensions named like an end effector, in the order of ``columns``.

    ``columns`` holds ``(key, width, per-dimension names or None)``. A dimension is a
    candidate when its name or its feature's key has an end-effector token and its name has
    no pose token; its side comes from its name, else from the key.
    """
    out: list[Candidate] = []
    for key, width, names in columns:
        key_tokens = name_tokens(key)
        key_ee = bool(END_EFFECTOR_TOKENS.intersection(key_tokens))
        for i in range(width):
            tokens = name_tokens(names[i]) if names else []
            if not (key_ee or END_EFFECTOR_TOKENS.intersection(tokens)):
                continue
            if _POSE_TOKENS.intersection(tokens) or (not names and _POSE_TOKENS & {*key_tokens}):
                continue
            label = names[i] if names else f"{key}[{i}]"
            out.append(Candidate(key, i, label, _side(tokens) or _side(key_tokens)))
    return out


def name_polarity(name: str) -> str | None:
    """``"below"`` (closed below the threshold: larger = open) for names such as
    ``gripper_opening``, ``"above"`` for ``closedness``; ``None`` when the name does not say."""
    tokens = set(name_tokens(name))
    if tokens & _OPEN_TOKENS:
        return "below"
    if tokens & _CLOSED_TOKENS:
        return "above"
    return None


@dataclass(frozen=True)
class MotionScore:
    """How clearly one dimension shows grasp events on a sample of episodes."""

    score: float
    """``bimodality * clean * sqrt(eventful) * rate``: 0 (no grasps) .. 1 (clean flips)."""
    bimodality: float
    """Between-side variance over total variance at the midpoint (1: two values only)."""
    clean: float
    """Persistent flips over all threshold crossings (1: no chatter)."""
    eventful: float
    """Share of the sampled episodes with at least one persistent flip."""
    flips: float
    """Persistent flips per sampled episode."""
    span: float
    """Largest minus smallest value over the sample."""


_NO_MOTION = MotionScore(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _flip_counts(
    closed: np.ndarray, offsets: np.ndarray, min_hold: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per episode: flips that hold ``min_hold`` frames (the segmentation's rule) and all
    changes of side. ``closed`` holds the episodes' frames one after the other."""
    n_eps = offsets.size - 1
    change = np.zeros(closed.size, dtype=bool)
    change[1:] = closed[1:] != closed[:-1]
    change[offsets[:-1]] = False  # an episode's first frame crosses nothing
    crossings = np.add.reduceat(change.astype(np.int64), offsets[:-1])
    start = change
    start[offsets[:-1]] = True
    run_starts = np.flatnonzero(start)
    run_len = np.diff(np.append(run_starts, closed.size))
    run_ep = np.searchsorted(offsets, run_starts, side="right") - 1
    stable = run_len >= min_hold
    s_ep, s_state = run_ep[stable], closed[run_starts[stable]]
    flip = (s_ep[1:] == s_ep[:-1]) & (s_state[1:] != s_state[:-1])
    persistent = np.bincount(s_ep[1:][flip], minlength=n_eps)
    return persistent, crossings


def _score_column(x: np.ndarray, offsets: np.ndarray, min_hold: int) -> MotionScore:
    if x.size == 0 or not np.isfinite(x).all():
        return _NO_MOTION
    lo, hi = float(x.min()), float(x.max())
    if not hi - lo > 1e-9 * max(1.0, abs(lo), abs(hi)):
        return _NO_MOTION
    closed = x > 0.5 * (lo + hi)
    p = float(closed.mean())
    gap = float(x[closed].mean() - x[~closed].mean())
    var = float(x.var())
    bimodality = min(1.0, p * (1 - p) * gap * gap / var) if var > 0 else 0.0
    persistent, crossings = _flip_counts(closed, offsets, min_hold)
    total = int(persistent.sum())
    clean = total / max(int(crossings.sum()), 1)
    flipping = int((persistent > 0).sum())
    eventful = flipping / max(persistent.size, 1)
    rate = min(1.0, _FLIPS_PER_EPISODE / (total / flipping)) if flipping else 0.0
    score = bimodality * clean * float(np.sqrt(eventful)) * rate
    flips = total / max(persistent.size, 1)
    return MotionScore(score, bimodality, clean, eventful, flips, hi - lo)


def score_motion(matrix: np.ndarray, offsets: np.ndarray, min_hold: int) -> list[MotionScore]:
    """A :class:`MotionScore` per column of ``matrix`` (frames of the sampled episodes one
    after the other; episode ``i`` is rows ``offsets[i]:offsets[i + 1]``)."""
    x = np.asarray(matrix, dtype=np.float64).reshape(np.asarray(matrix).shape[0], -1)
    offsets = np.asarray(offsets, dtype=np.int64)
    return [_score_column(x[:, d], offsets, int(min_hold)) for d in range(x.shape[1])]


def best_per_side(
    candidates: Sequence[Candidate], scores: Sequence[MotionScore]
) -> list[tuple[Candidate, MotionScore]]:
    """Per side, the candidate whose motion shows grasps best (the first within 5% of the
    best), for the sides whose best shows grasps at all (:data:`MIN_SCORE`, and
    :data:`MIN_SHARE` of the best side's). A dimension that moves much less than its side's
    widest mover is marked down."""
    by_side: dict[str | None, list[int]] = {}
    for i, cand in enumerate(candidates):
        by_side.setdefault(cand.side, []).append(i)
    best: list[tuple[float, Candidate, MotionScore]] = []
    for members in by_side.values():
        widest = max(scores[i].span for i in members)
        ranked = [
            (scores[i].score * min(1.0, scores[i].span / (_SPAN_SHARE * widest)), i)
            if widest > 0
            else (0.0, i)
            for i in members
        ]
        top_here = max(value for value, _ in ranked)
        # the first of the near-best: the caller lists action columns first (a command
        # flips more cleanly than a measurement of it)
        value, i = next(r for r in ranked if r[0] >= _NEAR_BEST * top_here)
        best.append((value, candidates[i], scores[i]))
    top = max((value for value, _, _ in best), default=0.0)
    kept = [(c, s) for value, c, s in best if value >= max(MIN_SCORE, MIN_SHARE * top)]
    order = {"left": 0, "right": 1, None: 2}
    return sorted(kept, key=lambda cs: order[cs[0].side])

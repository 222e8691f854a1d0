"""Which demonstrations look degraded: label-free flags, and the dataset's own outcome.

SIEVE selects by structure; a demonstration that fails, stalls or times out changes its
structure too (a slow attempt that never closes the gripper forms a one-segment pattern of
its own), so structure alone can *prefer* it: a rare pattern is exactly what the exposure
objective rewards. This stage flags such episodes, each with its reason, so that the
allocation can count them last (``quality_budget``,
:func:`sieve.stages.scoped_allocation.guarded_allocate`).

Every signal is a robust z-score *within the episode's scope* (its task): the median and
1.4826 x the median absolute deviation, with a floor on the spread so that a scope of nearly
identical episodes flags only real outliers. An episode is flagged when a score exceeds the
cutoff (``--quality Z``):

``rough``      mean squared second difference of the actions (each dimension scaled by its
               spread over the pool): jitter, action noise;
``long``       log duration: slow or hesitant operators;
and, with the extended signals (``quality_budget``):
``timeout``    the episode ends exactly at the pool's longest length, which several episodes
               share and which is well above its scope's median: a recording cut off by a
               time limit, not finished;
``stall``      the fraction of frames whose action barely moves the arm (below 10% of the
               pool's median action size, over the continuous action dimensions: a
               gripper command is left out): pauses, hesitation;
``end-state``  the distance of the last observed state from the scope's median last state:
               an attempt that ends somewhere else than its peers' (a drop, an abort);
``failed``     the dataset's own outcome, where it records one: ``next.success`` never true,
               or a 0/1 ``next.reward`` / ``reward`` that never reaches 1.

The outcome columns are used when present and reported in ``selection.json``. Public
references for these signals: the episode-quality checks proposed for lerobot (duration,
jerk, near-motionless frames, final-pose distance) and the failure filters of
RoboticsDiffusionTransformer and SCIZOR's progress-based filter.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sieve.errors import ConfigError
from sieve.io.protocol import iter_blocks

__all__ = ["SUCCESS_COLUMNS", "QualityReport", "episode_quality"]

log = logging.getLogger(__name__)

#: Columns that record an episode's outcome, in the order they are looked for.
SUCCESS_COLUMNS = ("next.success", "next.reward", "reward", "success")

_SPREAD_FLOOR = 0.05  # in the units of each score (log units for roughness and duration)


@dataclass
class QualityReport:
    """Per episode position: ``flagged`` and the ``reasons`` (comma-separated, "" if clean)."""

    flagged: np.ndarray
    reasons: list[str]
    info: dict[str, Any] = field(default_factory=dict)


def _robust_z(values: np.ndarray, scope: np.ndarray, floor: float) -> np.ndarray:
    out = np.zeros(values.size)
    for sid in np.unique(scope):
        m = scope == sid
        v = values[m]
        med = float(np.median(v))
        mad = max(1.4826 * float(np.median(np.abs(v - med))), floor)
        out[m] = (v - med) / mad
    return out


def _column(reader: Any, prefix: str) -> str | None:
    names = [c for c in reader.numeric_columns if c == prefix or c.startswith(prefix)]
    return names[0] if names else None


def _outcome_column(reader: Any) -> str | None:
    for name in SUCCESS_COLUMNS:
        if name in reader.numeric_columns:
            return name
    return None


def _failed_by_outcome(values: np.ndarray, name: str) -> bool | None:
    """True/False where the column says how the episode ended; None when it cannot tell."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size == 0 or not np.all(np.isfinite(v)):
        return None
    if name.endswith("success"):
        return not bool(np.any(v > 0.5))
    if np.all(np.isin(v, (0.0, 1.0))):  # a sparse 0/1 reward: 1 means the task was done
        return not bool(np.any(v == 1.0))
    return None


@dataclass
class _EpisodeSignals:
    """What one pass over the pool's episodes reads: per position, in pool order."""

    actions: list[np.ndarray]  # (length, action dim) float64 actions of each episode
    lengths: np.ndarray  # (N,) episode lengths, at least 1
    last_states: list[np.ndarray]  # last observed state of each episode (empty without one)
    failed: np.ndarray  # (N,) bool: the outcome column says the episode failed
    outcome_known: int  # how many episodes the outcome column gives a verdict for


def _episode_columns(
    reader: Any, episodes: np.ndarray, cols: list[str]
) -> Iterator[tuple[int, int, dict[str, np.ndarray]]]:
    """(position, episode, its columns) of every episode, read a block at a time."""
    i = 0
    for block in iter_blocks(reader, cols, episodes=episodes.tolist()):
        for j, ep in enumerate(block.episodes.tolist()):
            yield i, int(ep), block.episode(j)
            i += 1


def _read_signals(
    reader: Any,
    episodes: np.ndarray,
    action_col: str,
    state_col: str | None,
    outcome_col: str | None,
) -> _EpisodeSignals:
    """The actions, lengths, last states and recorded outcomes of ``episodes``, one read each."""
    cols = [c for c in (action_col, state_col, outcome_col) if c is not None]
    n = episodes.size
    lengths = np.zeros(n)
    last_states: list[np.ndarray] = []
    failed = np.zeros(n, dtype=bool)
    outcome_known = 0
    actions: list[np.ndarray] = []
    for i, ep, data in _episode_columns(reader, episodes, cols):
        length = reader.episode_length(ep)
        a = np.asarray(data[action_col], dtype=np.float64).reshape(length, -1)
        actions.append(a)
        lengths[i] = max(length, 1)
        if state_col is not None:
            s = np.asarray(data[state_col], dtype=np.float64).reshape(length, -1)
            last_states.append(s[-1] if length else np.zeros(s.shape[1]))
        if outcome_col is not None:
            verdict = _failed_by_outcome(data[outcome_col], outcome_col)
            if verdict is not None:
                outcome_known += 1
                failed[i] = verdict
    return _EpisodeSignals(actions, lengths, last_states, failed, outcome_known)


def _roughness_and_stillness(actions: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per episode: the mean squared second difference of its scaled actions (roughness),
    and the fraction of its frames whose continuous action barely moves (stillness).

    Computed on the pooled frames at once; each episode's values are bit-identical to
    computing them on its own array (its second differences never cross into the next
    episode, and each mean sums the same contiguous values in the same order)."""
    n = len(actions)
    rough = np.zeros(n)
    still = np.zeros(n)
    if n == 0:
        return rough, still
    pooled = np.concatenate(actions)
    scale = pooled.std(axis=0)
    scale = np.where(scale > 1e-9, scale, 1.0)
    # motion is measured on the continuous dimensions: a gripper command (two or three
    # values) would hide a pause of the arm
    moving = np.array([np.unique(pooled[:5000, j]).size > 3 for j in range(pooled.shape[1])])
    if not moving.any():
        moving[:] = True
    scaled = pooled / scale
    lengths = np.array([len(a) for a in actions], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    norms = np.linalg.norm(scaled[:, moving], axis=1)
    typical = float(np.median(norms)) if norms.size else 0.0
    if typical > 0:
        quiet = np.concatenate([[0], np.cumsum(norms < 0.1 * typical)])
        has = lengths > 0
        still[has] = (quiet[starts + lengths] - quiet[starts])[has] / lengths[has]
    long_enough = np.flatnonzero(lengths > 2)
    if long_enough.size:
        d1 = scaled[1:] - scaled[:-1]
        flat = ((d1[1:] - d1[:-1]) ** 2).ravel()
        dim = scaled.shape[1]
        lo = (starts[long_enough] * dim).tolist()
        hi = ((starts[long_enough] + lengths[long_enough] - 2) * dim).tolist()
        sums = np.array([flat[a:b].sum() for a, b in zip(lo, hi, strict=True)])
        rough[long_enough] = sums / ((lengths[long_enough] - 2) * dim)
    return rough, still


def _timeout_hits(lengths: np.ndarray, scope: np.ndarray) -> np.ndarray:
    """Episodes at the pool's longest length (shared by two or more) and well above their
    scope's median length: recordings cut off by a time limit."""
    n = lengths.size
    longest = lengths.max() if n else 0
    at_cap = (lengths == longest) & (int((lengths == longest).sum()) >= 2)
    median_len = np.zeros(n)
    for sid in np.unique(scope):
        median_len[scope == sid] = np.median(lengths[scope == sid])
    hit: np.ndarray = at_cap & (lengths > 1.25 * median_len)
    return hit


def _end_state_hits(last_states: list[np.ndarray], scope: np.ndarray, cutoff: float) -> np.ndarray:
    """Episodes whose scaled last state is unusually far from their scope's median one."""
    end = np.stack(last_states)
    end_scale = end.std(axis=0)
    end = end / np.where(end_scale > 1e-9, end_scale, 1.0)
    dist = np.zeros(len(last_states))
    for sid in np.unique(scope):
        m = scope == sid
        dist[m] = np.linalg.norm(end[m] - np.median(end[m], axis=0), axis=1)
    hit: np.ndarray = _robust_z(np.log(dist + 1e-6), scope, 0.25) > cutoff
    return hit


def _extended_hits(
    signals: _EpisodeSignals,
    still: np.ndarray,
    scope: np.ndarray,
    cutoff: float,
    outcome_col: str | None,
) -> dict[str, np.ndarray]:
    """The timeout, stall, end-state and (where recorded) outcome flags, in that order."""
    hits = {"timeout": _timeout_hits(signals.lengths, scope)}
    z_still = _robust_z(still, scope, _SPREAD_FLOOR)
    hits["stall"] = (z_still > cutoff) & (still > 0.1)
    if signals.last_states:
        hits["end-state"] = _end_state_hits(signals.last_states, scope, cutoff)
    if outcome_col is not None and signals.outcome_known:
        hits["failed"] = signals.failed
    return hits


def _quality_info(
    hits: dict[str, np.ndarray],
    flagged: np.ndarray,
    action_col: str,
    cutoff: float,
    extended: bool,
    outcome_col: str | None,
) -> dict[str, Any]:
    """The counts ``selection.json`` records: per reason, in total, and the settings."""
    info: dict[str, Any] = {
        "column": action_col,
        "cutoff": float(cutoff),
        "extended": bool(extended),
        "flagged": int(flagged.sum()),
        "by_reason": {k: int(hits[k].sum()) for k in hits},
        "outcome_column": outcome_col,
    }
    # the keys of the first version, kept for readers of selection.json
    info["flagged_rough"] = info["by_reason"]["rough"]
    info["flagged_long"] = info["by_reason"]["long"]
    return info


def episode_quality(
    reader: Any,
    episodes: np.ndarray,
    scope: np.ndarray,
    *,
    cutoff: float,
    extended: bool = False,
    column: str | None = None,
) -> QualityReport:
    """Flag degraded episodes (see the module docstring); one pass over their columns.

    ``episodes``: episode indices in pool order; ``scope``: (N,) scope id per position
    (scores are compared within a scope). ``extended`` adds the timeout, stall, end-state
    and outcome signals to the roughness and duration ones.
    """
    action_col = column or _column(reader, "action")
    if action_col is None:
        raise ConfigError(
            f"the quality option needs an action column; {reader.root} has {reader.numeric_columns}"
        )
    state_col = _column(reader, "observation.state") if extended else None
    outcome_col = _outcome_column(reader) if extended else None
    n = episodes.size
    signals = _read_signals(reader, episodes, action_col, state_col, outcome_col)
    rough, still = _roughness_and_stillness(signals.actions)

    scores = {
        "rough": _robust_z(np.log(rough + 1e-12), scope, _SPREAD_FLOOR),
        "long": _robust_z(np.log(signals.lengths), scope, _SPREAD_FLOOR),
    }
    hits = {name: z > cutoff for name, z in scores.items()}
    if extended:
        hits.update(_extended_hits(signals, still, scope, cutoff, outcome_col))
    names = list(hits)
    matrix = np.stack([hits[k] for k in names], axis=1) if names else np.zeros((n, 0), bool)
    flagged: np.ndarray = np.asarray(matrix.any(axis=1), dtype=bool)
    reasons = [",".join(k for k, hit in zip(names, row, strict=True) if hit) for row in matrix]
    info = _quality_info(
        hits,
        flagged,
        action_col,
        cutoff,
        extended,
        outcome_col if signals.outcome_known else None,
    )
    log.info(
        "quality: %d of %d episodes flagged (%s)",
        info["flagged"],
        n,
        ", ".join(f"{v} {k}" for k, v in info["by_reason"].items()),
    )
    return QualityReport(flagged, reasons, info)

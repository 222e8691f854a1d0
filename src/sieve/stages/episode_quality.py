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
               an attempt that ends somewhere else than its peers' (a drop, an abort).
               ``end_state="pool"`` (sieve-plus) scales each dimension by its spread over
               the whole pool, so where layouts vary more than a break-off moves the
               state it catches few (research/results/failed_demos.md);
               ``end_state="task"`` scales each dimension by its spread within the scope
               (1.4826 x its median absolute deviation, at least 1e-3 in the state's own
               units) and takes the mean of those deviations;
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
from sieve.io.protocol import BLOCK_FRAMES, EpisodeReader, iter_blocks
from sieve.stages.configs import END_STATE_SCALES
from sieve.stages.grouped_sums import run_sums

__all__ = [
    "END_STATE_SCALES",
    "SUCCESS_COLUMNS",
    "QualityReport",
    "QualitySignals",
    "end_state_hits",
    "episode_quality",
    "flag_episodes",
    "read_quality_signals",
    "rough_or_long",
]

log = logging.getLogger(__name__)

_END_STATE_MAD_FLOOR = 1e-3  # in the state's own units

#: Columns that record an episode's outcome, in the order they are looked for.
SUCCESS_COLUMNS = ("next.success", "next.reward", "reward", "success")

_SPREAD_FLOOR = 0.05  # in the units of each score (log units for roughness and duration)

# Rows per block of the two passes over the actions (read when they run, so a test can
# make the blocks small).
QUALITY_BLOCK_FRAMES = BLOCK_FRAMES
# The first pass keeps the actions as read (their own dtype) for the second pass up to this
# many bytes, so the dataset is read once: 1M episodes x 50 frames x 7 float32 dims is 1.4
# GB, and a second read of a file-per-episode-row-group dataset cost ~90 s at that size.
QUALITY_CACHE_BYTES = 2 * 2**30
# From this many episodes the block arithmetic runs compiled where numba is installed
# (sieve.stages._quality_numba: the same values without the temporary arrays; 4 s less at
# 1M episodes); below, loading numba costs about what it saves.
QUALITY_COMPILED_EPISODES = 200_000
_COMPILED_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))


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


def _outcome_column(reader: EpisodeReader) -> str | None:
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
    """What the first pass over the pool's episodes reads: per position, in pool order."""

    lengths: np.ndarray  # (N,) episode lengths, at least 1
    last_states: np.ndarray | None  # (N, state dim) last observed state (None without one)
    failed: np.ndarray  # (N,) bool: the outcome column says the episode failed
    outcome_known: int  # how many episodes the outcome column gives a verdict for
    action_scale: np.ndarray  # (action dim,) spread of every action dimension over the pool
    moving: np.ndarray  # (action dim,) bool: the continuous dimensions
    # the first pass's blocks, (first position, offsets, actions as read), when they fit
    # QUALITY_CACHE_BYTES; None: the second pass reads the dataset again
    kept_actions: list[tuple[int, np.ndarray, np.ndarray]] | None = None


class _Spread:
    """Each dimension's standard deviation over blocks of rows, combined exactly as one
    ``np.std(axis=0)`` over the rows would be where there is one block (Chan et al.'s
    pairwise update otherwise)."""

    def __init__(self) -> None:
        self.count = 0
        self.mean: np.ndarray | None = None
        self.m2: np.ndarray | None = None

    def add(self, rows: np.ndarray, compiled: bool = False) -> None:
        """Add a block's (rows, dims) actions (any numeric dtype, taken as float64);
        ``compiled``: the block's moments from :mod:`sieve.stages._quality_numba`."""
        if rows.shape[0] == 0:
            return
        if compiled and rows.shape[1] >= 2 and rows.dtype in _COMPILED_DTYPES:
            from sieve.stages._quality_numba import column_moments

            mean, m2 = column_moments(np.ascontiguousarray(rows))
        else:
            rows = np.asarray(rows, dtype=np.float64)
            mean = rows.mean(axis=0)
            m2 = ((rows - mean) ** 2).sum(axis=0)
        if self.mean is None or self.m2 is None:
            self.count, self.mean, self.m2 = rows.shape[0], mean, m2
            return
        n_a, n_b = self.count, rows.shape[0]
        delta = mean - self.mean
        total = n_a + n_b
        self.mean = self.mean + delta * (n_b / total)
        self.m2 = self.m2 + m2 + delta**2 * (n_a * n_b / total)
        self.count = total

    def std(self, dim: int) -> np.ndarray:
        if self.m2 is None or self.count == 0:
            return np.ones(dim)
        spread: np.ndarray = np.sqrt(self.m2 / self.count)
        return spread


def _action_blocks(
    reader: EpisodeReader, episodes: np.ndarray, cols: list[str], action_col: str
) -> Iterator[tuple[int, Any, np.ndarray]]:
    """(position of the block's first episode, the block, its (rows, dims) actions in
    their own dtype), a block at a time, for every episode of ``episodes`` in pool order."""
    i = 0
    blocks = iter_blocks(reader, cols, episodes=episodes.tolist(), max_frames=QUALITY_BLOCK_FRAMES)
    for block in blocks:
        yield i, block, _as_rows(block.columns[action_col], int(block.offsets[-1]))
        i += block.episodes.size


def _as_rows(actions: np.ndarray, rows: int) -> np.ndarray:
    return np.asarray(actions).reshape(rows, -1)


def _compiled(episodes: int) -> bool:
    """Whether the block arithmetic runs compiled (:mod:`sieve.stages._quality_numba`, the
    same values): numba is installed and the pool is large enough to repay loading it."""
    if episodes < QUALITY_COMPILED_EPISODES:
        return False
    from sieve.stages.allocation import numba_available

    return numba_available()


def _read_signals(
    reader: EpisodeReader,
    episodes: np.ndarray,
    action_col: str,
    state_col: str | None,
    outcome_col: str | None,
) -> _EpisodeSignals:
    """Lengths, last states, recorded outcomes and the actions' spread of ``episodes``."""
    cols = [c for c in (action_col, state_col, outcome_col) if c is not None]
    n = episodes.size
    lengths = np.ones(n)
    last_states: np.ndarray | None = None
    failed = np.zeros(n, dtype=bool)
    outcome_known = 0
    spread = _Spread()
    first: list[np.ndarray] = []  # the pool's first 5,000 frames decide which dims move
    first_rows = 0
    dim = 1
    # a reader that holds the columns in memory (sieve.io.kept_columns) gives views of its
    # copy: the second pass keeps those (no walk of its own, no copy but for a block the
    # reader had to join)
    in_memory = reader.holds([action_col])
    kept: list[tuple[int, np.ndarray, np.ndarray]] | None = []
    kept_bytes = 0
    compiled = _compiled(n)
    for i, block, actions in _action_blocks(reader, episodes, cols, action_col):
        dim = actions.shape[1]
        spread.add(actions, compiled)
        if kept is not None:
            as_read = _kept_block(block.columns[action_col], in_memory)
            kept_bytes += as_read.nbytes if as_read.flags.owndata else 0
            if kept_bytes <= QUALITY_CACHE_BYTES:
                kept.append((i, block.offsets, as_read))
            else:
                kept = None  # too large to keep: the second pass reads the dataset again
        if first_rows < 5000:
            first.append(np.asarray(actions[: 5000 - first_rows], dtype=np.float64))
            first_rows += first[-1].shape[0]
        lens = block.lengths
        lengths[i : i + lens.size] = np.maximum(lens, 1)
        if state_col is not None:
            states = np.asarray(block.columns[state_col]).reshape(int(block.offsets[-1]), -1)
            if last_states is None:
                last_states = np.zeros((n, states.shape[1]))
            ends = block.offsets[1:][lens > 0] - 1
            # the last rows alone, converted to float64 (exactly) as they are stored
            last_states[i + np.flatnonzero(lens > 0)] = states[ends]
        if outcome_col is not None:
            for j in range(lens.size):
                verdict = _failed_by_outcome(block.episode(j)[outcome_col], outcome_col)
                if verdict is not None:
                    outcome_known += 1
                    failed[i + j] = verdict
    scale = spread.std(dim)
    scale = np.where(scale > 1e-9, scale, 1.0)
    pooled = np.concatenate(first) if first else np.zeros((0, dim))
    moving = np.array([np.unique(pooled[:, j]).size > 3 for j in range(dim)])
    if not moving.any():
        moving[:] = True
    return _EpisodeSignals(lengths, last_states, failed, outcome_known, scale, moving, kept)


def _kept_block(actions: np.ndarray, in_memory: bool) -> np.ndarray:
    """A block's actions as the second pass gets them: as given where the reader holds
    them in memory (read-only views of its copy), else a copy (not a view of the file's
    buffers)."""
    if in_memory and not actions.flags.writeable:
        return actions
    return np.array(actions, copy=True)


def _second_pass(
    reader: EpisodeReader, episodes: np.ndarray, action_col: str, signals: _EpisodeSignals
) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
    """(first position, offsets, (rows, dims) actions in their own dtype) of every block:
    the first pass's blocks where they were kept, else read again."""
    if signals.kept_actions is not None:
        for i, offsets, as_read in signals.kept_actions:
            yield i, offsets, _as_rows(as_read, int(offsets[-1]))
        return
    for i, block, actions in _action_blocks(reader, episodes, [action_col], action_col):
        yield i, block.offsets, actions


def _roughness_and_stillness(
    reader: EpisodeReader,
    episodes: np.ndarray,
    action_col: str,
    signals: _EpisodeSignals,
) -> tuple[np.ndarray, np.ndarray]:
    """Per episode: the mean squared second difference of its scaled actions (roughness),
    and the fraction of its frames whose continuous action barely moves (stillness).

    A second pass over the actions (those the first pass kept, or read again), a block at a
    time, now that their spread is known; each
    episode's values are those of computing them on its own array (its second differences
    never cross into the next episode, each mean sums the same contiguous values in the
    same order). Memory: one block, and one float64 motion size per frame."""
    n = episodes.size
    rough = np.zeros(n)
    norm_blocks: list[np.ndarray] = []
    length_blocks: list[np.ndarray] = []
    compiled = _compiled(n)
    moving, scale = signals.moving, signals.action_scale
    for i, offsets, actions in _second_pass(reader, episodes, action_col, signals):
        lens = np.diff(offsets).astype(np.int64)
        # the moving dims of actions / scale (float64, as float64(action) / scale), in the
        # layout numpy gives scaled[:, moving], on which the norm's sums depend
        norm_blocks.append(np.linalg.norm(actions[:, moving] / scale[moving], axis=1))
        length_blocks.append(lens)
        long_enough = np.flatnonzero(lens > 2)
        if compiled and actions.dtype in _COMPILED_DTYPES:
            from sieve.stages._quality_numba import roughness_sums

            roughness_sums(
                np.ascontiguousarray(actions),
                offsets.astype(np.int64),
                signals.action_scale,
                rough[i : i + lens.size],
            )
        elif long_enough.size:
            scaled = actions / scale
            d1 = scaled[1:] - scaled[:-1]
            flat = ((d1[1:] - d1[:-1]) ** 2).ravel()
            dim = scaled.shape[1]
            starts = offsets[:-1].astype(np.int64)[long_enough]
            sums = run_sums(flat, starts * dim, (lens[long_enough] - 2) * dim)
            rough[i + long_enough] = sums / ((lens[long_enough] - 2) * dim)
    return rough, _stillness(norm_blocks, length_blocks, n)


def _stillness(
    norm_blocks: list[np.ndarray], length_blocks: list[np.ndarray], n: int
) -> np.ndarray:
    """The fraction of each episode's frames below 10% of the pool's median motion size.

    The median is taken of one joined copy of the blocks (partitioned in place, then let
    go), the quiet frames are counted block by block in integers (exact in any order)."""
    still = np.zeros(n)
    joined = np.concatenate(norm_blocks) if norm_blocks else np.zeros(0)
    typical = float(np.median(joined, overwrite_input=True)) if joined.size else 0.0
    del joined
    if not typical > 0:  # also NaN
        return still
    lengths = np.concatenate(length_blocks) if length_blocks else np.zeros(0, dtype=np.int64)
    quiet = np.zeros(n, dtype=np.int64)
    at = 0
    for norms, lens in zip(norm_blocks, length_blocks, strict=True):
        filled = np.flatnonzero(lens > 0)
        if filled.size:  # from one non-empty episode's first frame to the next one's: its own
            starts = (np.cumsum(lens) - lens)[filled]
            quiet[at + filled] = np.add.reduceat(norms < 0.1 * typical, starts, dtype=np.int64)
        at += lens.size
    has = lengths > 0
    still[has] = quiet[has] / lengths[has]
    return still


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


def end_state_hits(
    last_states: np.ndarray, scope: np.ndarray, cutoff: float, scale: str = "pool"
) -> np.ndarray:
    """Episodes whose scaled last state is unusually far from their scope's median one
    (``scale``: one of :data:`END_STATE_SCALES`, see the module docstring)."""
    if scale == "task":
        return _end_state_hits_within_scope(last_states, scope, cutoff)
    end = last_states
    end_scale = end.std(axis=0)
    end = end / np.where(end_scale > 1e-9, end_scale, 1.0)
    dist = np.zeros(len(last_states))
    for sid in np.unique(scope):
        m = scope == sid
        dist[m] = np.linalg.norm(end[m] - np.median(end[m], axis=0), axis=1)
    hit: np.ndarray = _robust_z(np.log(dist + 1e-6), scope, 0.25) > cutoff
    return hit


def _end_state_hits_within_scope(
    last_states: np.ndarray, scope: np.ndarray, cutoff: float
) -> np.ndarray:
    """``end_state="task"``: each dimension's deviation from the scope's median, in units of
    the scope's own spread of it, averaged over the dimensions, then compared within the
    scope as the pooled version is (log, robust z-score, cutoff)."""
    end = np.asarray(last_states, dtype=np.float64)
    deviation = np.zeros(len(end))
    for sid in np.unique(scope):
        m = scope == sid
        median = np.median(end[m], axis=0)
        spread = 1.4826 * np.median(np.abs(end[m] - median), axis=0)
        spread = np.maximum(spread, _END_STATE_MAD_FLOOR)
        deviation[m] = (np.abs(end[m] - median) / spread).mean(axis=1)
    hit: np.ndarray = _robust_z(np.log(deviation + 1e-6), scope, 0.25) > cutoff
    return hit


def _extended_hits(
    signals: _EpisodeSignals,
    still: np.ndarray,
    scope: np.ndarray,
    cutoff: float,
    outcome_col: str | None,
    end_state: str = "pool",
) -> dict[str, np.ndarray]:
    """The timeout, stall, end-state and (where recorded) outcome flags, in that order."""
    hits = {"timeout": _timeout_hits(signals.lengths, scope)}
    z_still = _robust_z(still, scope, _SPREAD_FLOOR)
    hits["stall"] = (z_still > cutoff) & (still > 0.1)
    if signals.last_states is not None:
        hits["end-state"] = end_state_hits(signals.last_states, scope, cutoff, end_state)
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


@dataclass
class QualitySignals:
    """What the quality stage reads from the dataset (its per-episode signals, before any
    comparison within a scope), so that the reading can happen while the columns are at
    hand (:mod:`sieve.io.kept_columns`) and the flagging later, once the scopes are known."""

    action_col: str
    outcome_col: str | None
    extended: bool
    signals: _EpisodeSignals
    rough: np.ndarray  # (N,) mean squared second difference of the scaled actions
    still: np.ndarray  # (N,) fraction of near-motionless frames


def read_quality_signals(
    reader: EpisodeReader,
    episodes: np.ndarray,
    *,
    extended: bool = False,
    column: str | None = None,
    state: str | None = None,
) -> QualitySignals:
    """The per-episode signals of :func:`episode_quality` (``episodes`` in pool order).

    ``column`` and ``state``: the action and the state column (``--action`` /
    ``--state``); each one not given is the first usual name the dataset has, as the
    proprio encoder chooses (``action`` or ``actions``, ``observation.state`` or
    ``state``, ...)."""
    from sieve.stages.columns import state_action_columns

    state_col, action_col = state_action_columns(reader.numeric_columns, state, column)
    if action_col is None:
        raise ConfigError(
            f"the quality option needs an action column; {reader.root} has"
            f" {reader.numeric_columns}; name it with --action COLUMN"
        )
    state_col = state_col if extended else None
    outcome_col = _outcome_column(reader) if extended else None
    signals = _read_signals(reader, episodes, action_col, state_col, outcome_col)
    rough, still = _roughness_and_stillness(reader, episodes, action_col, signals)
    signals.kept_actions = None  # the second pass is done: let the copy go
    return QualitySignals(action_col, outcome_col, extended, signals, rough, still)


def episode_quality(
    reader: EpisodeReader,
    episodes: np.ndarray,
    scope: np.ndarray,
    *,
    cutoff: float,
    extended: bool = False,
    column: str | None = None,
    end_state: str = "pool",
) -> QualityReport:
    """Flag degraded episodes (see the module docstring); one pass over their columns.

    ``episodes``: episode indices in pool order; ``scope``: (N,) scope id per position
    (scores are compared within a scope). ``extended`` adds the timeout, stall, end-state
    and outcome signals to the roughness and duration ones; ``end_state`` is how the
    end-state signal scales the last state (:data:`END_STATE_SCALES`).
    """
    signals = read_quality_signals(reader, episodes, extended=extended, column=column)
    return flag_episodes(signals, scope, cutoff=cutoff, end_state=end_state)


def flag_episodes(
    read: QualitySignals, scope: np.ndarray, *, cutoff: float, end_state: str = "pool"
) -> QualityReport:
    """The flags, reasons and counts of :func:`episode_quality` from signals already read:
    every score is compared with the episodes of the same ``scope``."""
    if end_state not in END_STATE_SCALES:
        raise ConfigError(f"end_state must be one of {END_STATE_SCALES}, got {end_state!r}")
    signals, extended, outcome_col = read.signals, read.extended, read.outcome_col
    n = signals.lengths.size
    scores = {
        "rough": _robust_z(np.log(read.rough + 1e-12), scope, _SPREAD_FLOOR),
        "long": _robust_z(np.log(signals.lengths), scope, _SPREAD_FLOOR),
    }
    hits = {name: z > cutoff for name, z in scores.items()}
    if extended:
        hits.update(_extended_hits(signals, read.still, scope, cutoff, outcome_col, end_state))
    names = list(hits)
    matrix = np.stack([hits[k] for k in names], axis=1) if names else np.zeros((n, 0), bool)
    flagged: np.ndarray = np.asarray(matrix.any(axis=1), dtype=bool)
    reasons = _reason_texts(names, matrix)
    info = _quality_info(
        hits,
        flagged,
        read.action_col,
        cutoff,
        extended,
        outcome_col if signals.outcome_known else None,
    )
    if extended and end_state != "pool":  # selection.json of the default stays as it was
        info["end_state"] = end_state
    log.info(
        "quality: %d of %d episodes flagged (%s)",
        info["flagged"],
        n,
        ", ".join(f"{v} {k}" for k, v in info["by_reason"].items()),
    )
    return QualityReport(flagged, reasons, info)


def _reason_texts(names: list[str], matrix: np.ndarray) -> list[str]:
    """Each row's reasons: the ``names`` whose column of the (N, len(names)) bool
    ``matrix`` is set, comma-separated ("" for none). The text is made once per distinct
    combination of reasons (at most 2^len(names)), not once per episode."""
    n = matrix.shape[0]
    if not names or n == 0:
        return [""] * n
    codes = matrix.astype(np.int64) @ (np.int64(1) << np.arange(len(names), dtype=np.int64))
    combos, inverse = np.unique(codes, return_inverse=True)
    texts = np.array(
        [",".join(k for j, k in enumerate(names) if int(c) >> j & 1) for c in combos.tolist()],
        dtype=object,
    )
    out: list[str] = texts[inverse.reshape(-1)].tolist()
    return out


def rough_or_long(
    reader: EpisodeReader,
    episodes: np.ndarray,
    scope: np.ndarray,
    *,
    cutoff: float,
    column: str | None = None,
    signals: QualitySignals | None = None,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Flag episodes whose actions are much rougher, or whose duration much longer, than
    their task's usual (the ``quality`` option of 0.2; no labels, one pass over one column).

    The roughness and duration signals of :func:`episode_quality` without its extended
    ones; the returned dict has 0.2's keys, so ``selection.json`` of ``sieve-quality`` and
    ``sieve-plus-order`` is unchanged. ``signals``: those signals already read
    (:func:`read_quality_signals`); ``reader`` is then unused.
    """
    if signals is None:
        signals = read_quality_signals(reader, episodes, column=column)
    report = flag_episodes(signals, scope, cutoff=cutoff)
    keys = ("column", "cutoff", "flagged", "flagged_rough", "flagged_long")
    return report.flagged, {k: report.info[k] for k in keys}

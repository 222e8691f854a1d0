"""Split every episode at grasp/release flips of the end effector (docs/method.md, section 1).

The end-effector signal (see :mod:`sieve.stages.gripper`) is binarised per frame into open (0) or
closed (1). A change of state at frame ``t`` is a segment boundary only if the new state
holds for ``min_hold`` consecutive frames starting at ``t``; shorter excursions are jitter
and are ignored. The boundaries cut the episode into contiguous segments covering every
frame; an episode without an accepted flip is one segment. With several signals (two hands)
each is binarised and cut on its own and an episode's cuts are the union of theirs; a
segment is closed where any signal is.

Which side of the threshold is closed: below with ``invert``; otherwise above for a given
signal, and for a detected one what its name says (``gripper_opening``) or else what the
data says: the side most episodes start on is open.

The result is a ``pyarrow.Table`` with one row per segment::

    episode_index int64, segment_index int64, start_frame int64,
    end_frame int64 (exclusive), gripper_state int8 (1 = closed)

sorted by (episode, segment). The table's schema metadata (key ``sieve.stages.segmentation``)
records the gripper spec, threshold, invert flag and ``min_hold`` that produced it, and per
signal its threshold, range and closed side (``signals``); read it back with
:func:`segmentation_info`.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sieve.errors import ConfigError, EpisodeDataError
from sieve.io.atomic import atomic_path
from sieve.io.protocol import EpisodeBlock, iter_blocks
from sieve.stages.configs import SegmentConfig
from sieve.stages.gripper import (
    GripperSpec,
    detect_gripper,
    extract_signal,
    join_specs,
    midpoint_threshold,
    parse_gripper_specs,
)

if TYPE_CHECKING:
    from sieve.io.protocol import EpisodeReader

__all__ = [
    "SEGMENTS_SCHEMA",
    "SegmentConfig",
    "SegmentationConfig",
    "binarize",
    "closed_side_text",
    "read_segments",
    "segment_dataset",
    "segment_signal",
    "segment_signal_arrays",
    "segmentation_info",
    "validate_segments",
    "write_segments",
]

logger = logging.getLogger(__name__)

METADATA_KEY = b"sieve.segmentation"
SEGMENTS_SCHEMA = pa.schema(
    [
        pa.field("episode_index", pa.int64(), nullable=False),
        pa.field("segment_index", pa.int64(), nullable=False),
        pa.field("start_frame", pa.int64(), nullable=False),
        pa.field("end_frame", pa.int64(), nullable=False),
        pa.field("gripper_state", pa.int8(), nullable=False),
    ]
)
# Frames per block read for the gripper signal. Larger than the other stages' blocks
# (sieve.io.protocol.BLOCK_FRAMES): this pass reads one column and its peak is below the
# encoder's, and at 1M episodes 250K-frame blocks made it 7 s slower (25.1 s against 18.1 s).
_SIGNAL_BLOCK_FRAMES = 1_000_000
# Signals of up to this many frames are kept in memory between the range pass and the
# segmentation pass (8 bytes a frame); larger datasets are read twice instead.
_CACHE_MAX_FRAMES = 64_000_000

# A tqdm-like factory, as in sieve.encoders.embed: ``progress(desc=..., total=..., unit=...)``
# returns an object with ``update(n)`` and ``close()``; ``tqdm.tqdm`` itself fits.
ProgressFactory = Callable[..., Any]


#: The segmentation's config, declared with the other stage configs
#: (:class:`sieve.stages.configs.SegmentConfig`); the name of 0.3.
SegmentationConfig = SegmentConfig


def binarize(
    signal: np.ndarray, threshold: float, invert: bool = False, *, same_cuts: bool = False
) -> np.ndarray:
    """Per-frame closed (True) / open (False).

    Closed means strictly above ``threshold`` (strictly below with ``invert``); a value equal
    to the threshold counts as open either way. With ``same_cuts`` (a closed side inferred
    from the data), ``invert`` only swaps the labels: closed is "not above", so a value equal
    to the threshold is closed and the frames split exactly as without ``invert`` (the same
    cuts as before the side was inferred; only the labels differ).
    """
    values = np.asarray(signal, dtype=np.float64)
    if invert and same_cuts:
        return ~(values > threshold)
    return values < threshold if invert else values > threshold


def _segment_arrays(binary: np.ndarray, min_hold: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(starts, ends_exclusive, states) of the segments of one episode; see segment_signal."""
    b = np.asarray(binary, dtype=bool).ravel()
    n = b.shape[0]
    if n == 0:
        raise EpisodeDataError("cannot segment an empty signal (0 frames)")
    # Maximal runs of equal state.
    change = np.flatnonzero(b[1:] != b[:-1]) + 1
    run_starts = np.concatenate(([0], change))
    run_lengths = np.diff(np.concatenate((run_starts, [n])))
    stable = run_lengths >= min_hold
    if not stable.any():
        # Nothing holds long enough: one segment whose state is the majority (ties: frame 0).
        closed = int(b.sum())
        state = b[0] if 2 * closed == n else 2 * closed > n
        return (
            np.zeros(1, np.int64),
            np.full(1, n, np.int64),
            np.full(1, int(state), np.int8),
        )
    stable_starts = run_starts[stable]
    stable_states = b[stable_starts]
    # A boundary is the first frame of a stable run whose state differs from the state that
    # held before it (the previous stable run); stable runs of the same state separated only
    # by jitter stay one segment.
    flips = np.flatnonzero(stable_states[1:] != stable_states[:-1]) + 1
    boundaries = stable_starts[flips].astype(np.int64)
    starts = np.concatenate(([0], boundaries)).astype(np.int64)
    ends = np.concatenate((boundaries, [n])).astype(np.int64)
    states = np.concatenate((stable_states[:1], stable_states[flips])).astype(np.int8)
    return starts, ends, states


def segment_block(
    binary: np.ndarray, offsets: np.ndarray, min_hold: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`segment_signal` for many episodes at once, without a loop over them.

    ``binary`` holds the episodes' frames one after the other, episode ``i`` being
    ``binary[offsets[i]:offsets[i + 1]]`` (every episode at least one frame). Returns
    ``(episode_position, starts, ends_exclusive, states)`` of every segment, sorted by
    episode then start, with frames counted from each episode's start: the same segments,
    value for value, as :func:`segment_signal` on each episode alone.
    """
    b = np.asarray(binary, dtype=bool).ravel()
    offsets = np.asarray(offsets, dtype=np.int64)
    n_eps = offsets.size - 1
    lengths = np.diff(offsets)
    if n_eps <= 0:
        empty = np.zeros(0, np.int64)
        return empty, empty, empty, np.zeros(0, np.int8)
    if (lengths <= 0).any():
        raise EpisodeDataError("cannot segment an empty signal (0 frames)")
    # Maximal runs of equal state, never across an episode boundary.
    run_start = np.zeros(b.size, dtype=bool)
    run_start[1:] = b[1:] != b[:-1]
    run_start[offsets[:-1]] = True
    run_starts = np.flatnonzero(run_start)
    run_lengths = np.diff(np.append(run_starts, b.size))
    run_episode = np.searchsorted(offsets, run_starts, side="right") - 1
    stable = run_lengths >= min_hold
    has_stable = np.zeros(n_eps, dtype=bool)
    has_stable[run_episode[stable]] = True

    # Episodes where nothing holds long enough: one segment in the majority state (ties:
    # the state of frame 0).
    quiet = np.flatnonzero(~has_stable)
    closed = np.add.reduceat(b.astype(np.int64), offsets[:-1])[quiet]
    first_state = b[offsets[quiet]]
    quiet_state = np.where(2 * closed == lengths[quiet], first_state, 2 * closed > lengths[quiet])

    # Elsewhere a boundary is the first frame of a stable run whose state differs from the
    # previous stable run's in the same episode; each episode's first stable run gives its
    # first segment's state.
    s_starts = run_starts[stable]
    s_episode = run_episode[stable]
    s_states = b[s_starts]
    first = np.ones(s_starts.size, dtype=bool)
    first[1:] = s_episode[1:] != s_episode[:-1]
    flip = np.zeros(s_starts.size, dtype=bool)
    flip[1:] = ~first[1:] & (s_states[1:] != s_states[:-1])
    keep = first | flip
    seg_episode = s_episode[keep]
    seg_start = np.where(first[keep], 0, s_starts[keep] - offsets[seg_episode])
    seg_state = s_states[keep]

    episode_pos = np.concatenate((seg_episode, quiet))
    starts = np.concatenate((seg_start, np.zeros(quiet.size, np.int64)))
    states = np.concatenate((seg_state, quiet_state)).astype(np.int8)
    order = np.lexsort((starts, episode_pos))
    episode_pos, starts, states = episode_pos[order], starts[order], states[order]
    ends = np.empty_like(starts)
    same_next = episode_pos[1:] == episode_pos[:-1]
    ends[:-1] = np.where(same_next, starts[1:], lengths[episode_pos[:-1]])
    ends[-1] = lengths[episode_pos[-1]]
    return episode_pos.astype(np.int64), starts.astype(np.int64), ends.astype(np.int64), states


def segment_signal(binary: np.ndarray, min_hold: int) -> list[tuple[int, int, int]]:
    """Segments ``(start, end_exclusive, state)`` of one binarised episode (1 = closed).

    Rule (docs/method.md, section 1): a change of state at frame ``t`` is a boundary only if the new
    state holds for ``min_hold`` consecutive frames from ``t`` on. Runs shorter than
    ``min_hold`` are jitter: they stay inside the segment around them and never create a
    boundary, and a stable run of the same state after jitter continues the same segment.
    The segments are contiguous, start at 0, end at ``len(binary)`` and alternate state.

    Decisions the paper leaves open:

    * **Initial state.** The first segment takes the state of the episode's first run that
      holds for ``min_hold`` frames, not the raw value of frame 0: a few jittery frames at
      the start (a gripper reading that settles) are absorbed into the first segment instead
      of becoming a segment of their own. If no run anywhere holds ``min_hold`` frames, the
      episode is one segment whose state is the majority of its frames (ties: frame 0).
    * **Flip near the end.** A change with fewer than ``min_hold`` frames left before the
      episode ends cannot hold for ``min_hold`` frames, so it is not a boundary: those last
      frames stay in the final segment. This is the same rule applied literally, and it keeps
      the tail of a release (the last few frames of a recording) from becoming a tiny segment.
    * **Boundary frame.** A boundary sits at the first frame of the run that holds, so the
      jitter frames just before an accepted flip belong to the earlier segment.

    Vectorised: a few numpy passes over the frames, plus one Python tuple per segment
    (:func:`segment_signal_arrays` returns arrays and skips that).
    """
    starts, ends, states = segment_signal_arrays(binary, min_hold)
    return list(zip(starts.tolist(), ends.tolist(), states.tolist(), strict=True))


def segment_signal_arrays(
    binary: np.ndarray, min_hold: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`segment_signal` as arrays ``(starts, ends_exclusive, states)`` (int64, int64, int8).

    The same rule without building Python tuples: several times faster on long signals.
    """
    if isinstance(min_hold, bool) or not isinstance(min_hold, int | np.integer) or min_hold < 1:
        raise ConfigError(f"min_hold must be an integer >= 1, got {min_hold!r}")
    return _segment_arrays(binary, int(min_hold))


def _check_column(reader: EpisodeReader, spec: GripperSpec) -> None:
    columns = list(reader.numeric_columns)
    if spec.column not in columns:
        raise EpisodeDataError(
            f"gripper column {spec.column!r} does not exist in {reader.root}; numeric columns: "
            f"{', '.join(f'{c} {list(reader.features[c].shape)}' for c in columns) or '(none)'}."
            f" Pass one with --gripper, e.g. --gripper '{columns[0] if columns else 'action'}[-1]'"
        )
    shape = tuple(reader.features[spec.column].shape)
    spec.resolve(int(np.prod(shape)) if shape else 1)


@dataclass(frozen=True)
class _SignalBlock:
    """Consecutive episodes' end-effector signals, concatenated (see EpisodeBlock)."""

    episodes: np.ndarray  # (B,) int64
    offsets: np.ndarray  # (B + 1,) int64
    signal: np.ndarray  # (rows, signals) float64


def _block_signal(block: EpisodeBlock, specs: tuple[GripperSpec, ...], root: Any) -> np.ndarray:
    """The signals of every frame of ``block``, one column per spec; an episode's own error
    when one is bad."""
    lengths = block.lengths
    if (lengths == 0).any():
        ep = int(block.episodes[np.flatnonzero(lengths == 0)[0]])
        raise EpisodeDataError(
            f"episode {ep} of {root} has no frames; remove it from the "
            "dataset (or its metadata) before segmenting"
        )
    try:
        return np.column_stack([extract_signal(block.columns, spec) for spec in specs])
    except EpisodeDataError:
        for i, ep in enumerate(block.episodes.tolist()):  # name the episode and its frame
            for spec in specs:
                extract_signal(block.episode(i), spec, episode_index=int(ep))
        raise


def _episode_signals(
    reader: EpisodeReader,
    specs: tuple[GripperSpec, ...],
    progress: ProgressFactory | None,
    desc: str,
) -> Iterator[_SignalBlock]:
    """The signals of every episode, a block of consecutive episodes at a time."""
    bar = progress(desc=desc, total=reader.num_episodes, unit="ep") if progress else None
    columns = list(dict.fromkeys(spec.column for spec in specs))
    try:
        for block in iter_blocks(reader, columns, max_frames=_SIGNAL_BLOCK_FRAMES):
            signal = _block_signal(block, specs, reader.root)
            if bar is not None:
                bar.update(int(block.episodes.size))
            yield _SignalBlock(block.episodes, block.offsets, signal)
    finally:
        if bar is not None:
            bar.close()


@dataclass(frozen=True)
class _Plan:
    """The signals to segment by, why, and per signal which side is closed and why."""

    specs: tuple[GripperSpec, ...]
    reason: str
    closed_when: tuple[str, ...]  # "above", "below" or "data" (inferred)
    polarity: tuple[str, ...]  # where each side came from, for the summary


def _plan(reader: EpisodeReader, config: SegmentationConfig) -> _Plan:
    """The signals (given or detected), and which side of the threshold is closed."""
    if config.gripper is not None:
        specs = parse_gripper_specs(config.gripper)
        side, why = (
            ("below", "--gripper-invert")
            if config.invert
            else ("above", "the default for a given --gripper; --gripper-invert flips it")
        )
        return _Plan(
            specs, f"using {join_specs(specs)} (given)", (side,) * len(specs), (why,) * len(specs)
        )
    found = detect_gripper(reader, min_hold=int(config.min_hold))
    specs = found.specs
    if config.invert:
        return _Plan(
            specs, found.reason, ("below",) * len(specs), ("--gripper-invert",) * len(specs)
        )
    sides = found.polarities
    if not found.closed_when:
        whys = ("the dataset format's convention",) * len(specs)
    else:  # a side inferred from the data says how in _choose_threshold
        whys = tuple("" if side == "data" else "as its name says" for side in sides)
    return _Plan(specs, found.reason, sides, whys)


@dataclass
class _Threshold:
    """The thresholds (one per signal), where they came from, and the signals read."""

    values: list[float]
    source: str  # "midpoint" or "given"
    signal_ranges: list[list[float]] | None  # [lo, hi] per signal over the dataset
    cache: list[_SignalBlock] | None  # the signals kept from the range pass
    inverts: list[bool]  # per signal: closed below the threshold
    polarity: list[str]  # per signal: where that came from
    inferred: list[bool] = field(default_factory=list)  # per signal: side read from the data


def _start_values(signal: np.ndarray, offsets: np.ndarray, frames: int) -> np.ndarray:
    """Per episode and signal, the median of its first ``frames`` frames: where it starts."""
    lengths = np.diff(offsets)
    rows = offsets[:-1, None] + np.minimum(np.arange(frames)[None, :], lengths[:, None] - 1)
    values: np.ndarray = np.median(signal[rows], axis=1)
    return values


def _infer_side(starts: np.ndarray, threshold: float) -> tuple[bool, str]:
    """Closed below the threshold (True) when most episodes start above it: a recording
    starts with the end effector open. Unless two thirds of the episodes start above, the
    default holds: closed above, as for a given ``--gripper``."""
    above = int((starts > threshold).sum())
    below = int((starts < threshold).sum())
    n = int(starts.size)
    if below >= above:  # the starts agree with the default: closed above
        return False, f"where {below} of {n} episodes start"
    if 3 * above < 2 * n:  # more start above, but not clearly: keep the default
        return False, (
            f"the default: no clear side where the episodes start ({above} above,"
            f" {below} below, {n - above - below} at the threshold); --gripper-invert flips it"
        )
    return True, f"where {above} of {n} episodes start"


def _choose_threshold(
    reader: EpisodeReader,
    plan: _Plan,
    config: SegmentationConfig,
    progress: ProgressFactory | None,
) -> _Threshold:
    """The given threshold, or each signal's midpoint of its range (one pass over the
    dataset, keeping the signals when they fit in memory); a side inferred from the data
    needs that pass too (where the episodes start)."""
    n = len(plan.specs)
    inverts = [side == "below" for side in plan.closed_when]
    polarity = list(plan.polarity)
    infer = [side == "data" for side in plan.closed_when]
    if config.threshold is not None and not any(infer):
        return _Threshold([float(config.threshold)] * n, "given", None, None, inverts, polarity)
    lo, hi = np.full(n, np.inf), np.full(n, -np.inf)
    fits = reader.num_frames * n <= _CACHE_MAX_FRAMES
    cache: list[_SignalBlock] | None = [] if fits else None
    starts: list[np.ndarray] = []
    for block in _episode_signals(reader, plan.specs, progress, "gripper range"):
        if block.signal.size:
            lo = np.minimum(lo, block.signal.min(axis=0))
            hi = np.maximum(hi, block.signal.max(axis=0))
            starts.append(_start_values(block.signal, block.offsets, int(config.min_hold)))
        if cache is not None:
            cache.append(block)
    if not math.isfinite(lo[0]):
        raise EpisodeDataError(f"dataset {reader.root} has no episodes to segment")
    ranges = [[float(a), float(b)] for a, b in zip(lo, hi, strict=True)]
    if config.threshold is not None:
        values, source = [float(config.threshold)] * n, "given"
    else:
        values, source = [midpoint_threshold(a, b) for a, b in ranges], "midpoint"
        for spec, t, (a, b) in zip(plan.specs, values, ranges, strict=True):
            logger.info(
                "%s: threshold %.6g = midpoint of the signal range [%.6g, %.6g]", spec, t, a, b
            )
    at_start = np.concatenate(starts)
    for i in np.flatnonzero(infer):
        inverts[i], polarity[i] = _infer_side(at_start[:, i], values[i])
    return _Threshold(values, source, ranges, cache, inverts, polarity, list(infer))


@dataclass
class _SegmentColumns:
    """The segments table's columns, one array per episode, and what the pass saw."""

    cols: dict[str, list[np.ndarray]]  # column name -> one array per episode
    n_episodes: int
    seen_lo: np.ndarray  # per signal, the smallest value seen (inf if none)
    seen_hi: np.ndarray  # per signal, the largest value seen (-inf if none)


def _union_segments(
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], offsets: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Several signals' segments of one block (``segment_block``'s output each) as one
    segmentation: a cut wherever any signal has one; closed (1) where any signal is."""
    lengths = np.diff(offsets)
    keys = [offsets[pos] + starts for pos, starts, _, _ in parts]  # sorted frame of the block
    union = np.unique(np.concatenate(keys))
    closed = np.zeros(union.size, dtype=bool)
    for key, (_, _, _, states) in zip(keys, parts, strict=True):
        closed |= states[np.searchsorted(key, union, side="right") - 1].astype(bool)
    position = np.searchsorted(offsets, union, side="right") - 1
    starts = union - offsets[position]
    ends = np.empty_like(starts)
    same_next = position[1:] == position[:-1]
    ends[:-1] = np.where(same_next, starts[1:], lengths[position[:-1]])
    ends[-1] = lengths[position[-1]]
    return position.astype(np.int64), starts, ends, closed.astype(np.int8)


def _segment_signals(
    source: Iterable[_SignalBlock], threshold: _Threshold, min_hold: int
) -> _SegmentColumns:
    """Segment every episode of every block of ``source`` into the table's columns."""
    cols: dict[str, list[np.ndarray]] = {f.name: [] for f in SEGMENTS_SCHEMA}
    n_episodes = 0
    n = len(threshold.values)
    seen_lo, seen_hi = np.full(n, np.inf), np.full(n, -np.inf)
    for block in source:
        if block.signal.size:
            seen_lo = np.minimum(seen_lo, block.signal.min(axis=0))
            seen_hi = np.maximum(seen_hi, block.signal.max(axis=0))
        inferred = threshold.inferred or [False] * n
        parts = [
            segment_block(
                binarize(block.signal[:, i], t, inv, same_cuts=inferred[i]),
                block.offsets,
                min_hold,
            )
            for i, (t, inv) in enumerate(zip(threshold.values, threshold.inverts, strict=True))
        ]
        position, starts, ends, states = (
            parts[0] if n == 1 else _union_segments(parts, block.offsets)
        )
        first_of_episode = np.searchsorted(position, np.arange(block.episodes.size))
        cols["episode_index"].append(block.episodes[position])
        cols["segment_index"].append(np.arange(position.size) - first_of_episode[position])
        cols["start_frame"].append(starts)
        cols["end_frame"].append(ends)
        cols["gripper_state"].append(states)
        n_episodes += int(block.episodes.size)
    return _SegmentColumns(cols, n_episodes, seen_lo, seen_hi)


def _warn_threshold_outside(threshold: _Threshold, segmented: _SegmentColumns) -> None:
    """Warn when a given threshold lies outside a signal's range (no episode is split by it)."""
    if threshold.source != "given":
        return
    for t, lo, hi in zip(threshold.values, segmented.seen_lo, segmented.seen_hi, strict=True):
        if math.isfinite(lo) and not (lo < t < hi):
            logger.warning(
                "--gripper-threshold %.6g is outside the gripper signal's range [%.6g, %.6g]:"
                " every frame is on one side of it, so no episode is split. Leave it out (the"
                " midpoint is used) or pick a value inside the range",
                t,
                lo,
                hi,
            )


def _sorted_segments_table(cols: dict[str, list[np.ndarray]], info: dict[str, Any]) -> pa.Table:
    """The segments table sorted by (episode, segment), with ``info`` as its metadata."""
    arrays = {k: np.concatenate(v) for k, v in cols.items()}
    order = np.lexsort((arrays["segment_index"], arrays["episode_index"]))
    return pa.Table.from_arrays(
        [pa.array(arrays[f.name][order], type=f.type) for f in SEGMENTS_SCHEMA],
        schema=SEGMENTS_SCHEMA.with_metadata({METADATA_KEY: json.dumps(info).encode()}),
    )


def closed_side_text(threshold: float, invert: bool, polarity: str = "") -> str:
    """Which side of the threshold is closed, in words: ``closed = below 0.42 (open =
    larger, where 9 of 10 episodes start)``."""
    side, other = ("below", "larger") if invert else ("above", "smaller")
    return f"closed = {side} {threshold:.6g} (open = {other}{', ' + polarity if polarity else ''})"


def _signals_info(plan: _Plan, threshold: _Threshold) -> list[dict[str, Any]]:
    """Per signal: its spec, threshold, range, closed side and where that came from."""
    return [
        {
            "spec": str(spec),
            "threshold": threshold.values[i],
            "signal_range": threshold.signal_ranges[i] if threshold.signal_ranges else None,
            "closed": "below" if threshold.inverts[i] else "above",
            "polarity": threshold.polarity[i],
        }
        for i, spec in enumerate(plan.specs)
    ]


def segment_dataset(
    reader: EpisodeReader,
    config: SegmentationConfig | None = None,
    *,
    progress: ProgressFactory | None = None,
) -> pa.Table:
    """Segment every episode of ``reader``; see the module docstring for the table.

    ``progress``, if given, is a tqdm-like factory (``tqdm.tqdm`` fits) called as
    ``progress(desc=..., total=..., unit="ep")``; the bar is advanced once per episode.
    Without a ``threshold`` the dataset is read once for the signal range (signals are kept
    in memory up to 64M frames, so the second pass does not read again). With several
    signals (two hands), every signal's flips cut.
    """
    config = config or SegmentationConfig()
    plan = _plan(reader, config)
    logger.info("%s", plan.reason)
    for spec in plan.specs:
        _check_column(reader, spec)

    threshold = _choose_threshold(reader, plan, config, progress)
    if threshold.cache is not None:
        source: Iterable[_SignalBlock] = threshold.cache
    else:
        source = _episode_signals(reader, plan.specs, progress, "segment")
    segmented = _segment_signals(source, threshold, int(config.min_hold))
    if segmented.n_episodes == 0:
        raise EpisodeDataError(f"dataset {reader.root} has no episodes to segment")
    _warn_threshold_outside(threshold, segmented)
    signals = _signals_info(plan, threshold)
    for item in signals:
        logger.info(
            "%s: %s",
            item["spec"],
            closed_side_text(item["threshold"], item["closed"] == "below", item["polarity"]),
        )

    info = {
        "gripper": join_specs(plan.specs),
        "reason": plan.reason,
        "threshold": threshold.values[0],
        "threshold_source": threshold.source,
        "signal_range": threshold.signal_ranges[0] if threshold.signal_ranges else None,
        "invert": threshold.inverts[0],
        "min_hold": int(config.min_hold),
        "config": asdict(config),
        "signals": signals,
    }
    table = _sorted_segments_table(segmented.cols, info)
    logger.info("%d episodes -> %d segments", segmented.n_episodes, table.num_rows)
    return table


def segmentation_info(table: pa.Table) -> dict[str, Any]:
    """The settings recorded in a segments table (empty dict if it has none)."""
    meta = table.schema.metadata or {}
    raw = meta.get(METADATA_KEY)
    return dict(json.loads(raw)) if raw else {}


def validate_segments(
    table: pa.Table, *, reader: EpisodeReader | None = None, source: str = "segments table"
) -> pa.Table:
    """Check a segments table: columns, order, contiguous coverage of each episode.

    With ``reader``, also check that the episodes are the dataset's and each episode's last
    segment ends at its length. Returns the table cast to :data:`SEGMENTS_SCHEMA`
    (metadata kept).
    """
    missing = [f.name for f in SEGMENTS_SCHEMA if f.name not in table.column_names]
    if missing:
        raise EpisodeDataError(
            f"{source} lacks column(s) {', '.join(missing)}; "
            f"it has {', '.join(table.column_names)}."
            " Write it with `sieve segment`"
        )
    meta = table.schema.metadata
    table = table.select([f.name for f in SEGMENTS_SCHEMA])
    if table.num_rows == 0:
        raise EpisodeDataError(f"{source} has no rows")
    if any(table.column(f.name).null_count for f in SEGMENTS_SCHEMA):
        raise EpisodeDataError(f"{source} has null values")
    table = table.cast(SEGMENTS_SCHEMA.with_metadata(meta) if meta else SEGMENTS_SCHEMA)
    ep, seg, start, end = (
        table.column(name).to_numpy()
        for name in ("episode_index", "segment_index", "start_frame", "end_frame")
    )
    if np.any(end <= start):
        row = int(np.flatnonzero(end <= start)[0])
        raise EpisodeDataError(
            f"{source}: episode {ep[row]} segment {seg[row]} is empty or reversed "
            f"(start {start[row]}, end {end[row]})"
        )
    first = np.concatenate(([True], ep[1:] != ep[:-1]))
    if np.any(np.diff(ep) < 0):
        raise EpisodeDataError(f"{source} is not sorted by (episode_index, segment_index)")
    expected_seg = np.arange(len(ep)) - np.maximum.accumulate(
        np.where(first, np.arange(len(ep)), 0)
    )
    bad = (seg != expected_seg) | (first & (start != 0))
    bad[1:] |= ~first[1:] & (start[1:] != end[:-1])
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise EpisodeDataError(
            f"{source}: episode {ep[row]} segment {seg[row]} breaks contiguity (segments must "
            "be numbered 0.. and cover the episode from frame 0 without gaps)"
        )
    if reader is not None:
        episodes = ep[first]
        known = np.asarray(reader.episode_indices)
        if not np.array_equal(episodes, known):
            unknown = np.setdiff1d(episodes, known)
            absent = np.setdiff1d(known, episodes)
            raise EpisodeDataError(
                f"{source} does not match dataset {reader.root}: "
                f"{len(unknown)} unknown episode(s) {unknown[:5].tolist()}, "
                f"{len(absent)} episode(s) without segments {absent[:5].tolist()}; "
                "re-run `sieve segment` on this dataset"
            )
        last = np.concatenate((np.flatnonzero(first)[1:] - 1, [len(ep) - 1]))
        for row in last:
            length = reader.episode_length(int(ep[row]))
            if int(end[row]) != length:
                raise EpisodeDataError(
                    f"{source}: episode {ep[row]} segments end at frame {end[row]} but the "
                    f"episode has {length} frames; re-run `sieve segment` on this dataset"
                )
    return table


def write_segments(table: pa.Table, path: str | os.PathLike[str]) -> Path:
    """Write a segments table to ``path`` atomically (a temp file beside it, then rename)."""
    path = Path(path)
    table = validate_segments(table, source="segments table to write")
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)
    return path


def read_segments(path: str | os.PathLike[str], *, reader: EpisodeReader | None = None) -> pa.Table:
    """Read and validate a ``segments.parquet`` written by :func:`write_segments`."""
    path = Path(path)
    if not path.is_file():
        raise EpisodeDataError(
            f"segments file {path} does not exist; write it with `sieve segment`"
        )
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowInvalid) as exc:
        raise EpisodeDataError(f"cannot read segments file {path}: {exc}") from exc
    if reader is not None and reader.restricted_from is not None:
        # --episodes / --exclude-episodes: the file may cover the whole dataset
        keep = np.isin(table.column("episode_index").to_numpy(), reader.episode_indices)
        table = table.filter(pa.array(keep))
    return validate_segments(table, reader=reader, source=str(path))

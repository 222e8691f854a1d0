"""Which column carries the end-effector signal, and how to turn it into one value per frame.

SIEVE segments every episode at grasp/release flips of the end effector
(docs/method.md, section 1).
The signal is named with a *gripper spec*, the value of ``--gripper``::

    action[-1]                      last dimension of the action (a parallel gripper command)
    observation.state[7]            one dimension of the state
    observation.state[7:13,29:35]   several dimensions (a dexterous hand): reduced by their mean
    gripper                         a scalar column, or every dimension of a vector column
    actions[12]|actions[25]         two signals (two hands): each one's flips cut segments

Indices follow Python: negative indices count from the end, ``a:b`` excludes ``b`` and
either end may be left out (``7:``). They are resolved against the column's width when the
signal is read, so ``action[-1]`` works for any action size.

Where no spec is given, :func:`detect_gripper` looks for "gripper" in the feature keys and in
their per-dimension ``names`` (action features first: a commanded gripper flips cleanly,
a measured opening lags), then for dimensions named like a hand or a finger, of which it
keeps one per arm, the one whose motion shows grasps best (:mod:`sieve.stages.end_effector`).
The default threshold is the midpoint of the signal's range over the
whole dataset, :func:`dataset_signal_range`, streamed one episode at a time.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from sieve.errors import ConfigError, EpisodeDataError

if TYPE_CHECKING:
    from sieve.io.protocol import EpisodeReader

__all__ = [
    "SIGNAL_SEPARATOR",
    "GripperDetection",
    "GripperSpec",
    "IndexRange",
    "dataset_signal_range",
    "detect_gripper",
    "extract_signal",
    "feature_dim_names",
    "join_specs",
    "likely_signals",
    "midpoint_threshold",
    "parse_gripper_spec",
    "parse_gripper_specs",
]

logger = logging.getLogger(__name__)

_KEYWORD = "gripper"
#: Separates several end-effector signals in one spec (see parse_gripper_specs).
SIGNAL_SEPARATOR = "|"
_SPEC_RE = re.compile(r"^\s*(?P<column>[^\[\]\s][^\[\]]*?)\s*(?:\[(?P<index>[^\[\]]*)\])?\s*$")
_INT_RE = re.compile(r"^[+-]?\d+$")


@dataclass(frozen=True)
class IndexRange:
    """A Python-style slice ``start:stop`` (stop excluded); ``None`` leaves that end open."""

    start: int | None
    stop: int | None

    def __str__(self) -> str:
        return (
            f"{'' if self.start is None else self.start}:{'' if self.stop is None else self.stop}"
        )


IndexItem = int | IndexRange


@dataclass(frozen=True)
class GripperSpec:
    """A column and, optionally, which of its dimensions form the end-effector signal.

    ``indices=None`` takes the whole column (a scalar column, or the mean of every dimension
    of a vector column). ``str(spec)`` gives back the text :func:`parse_gripper_spec` reads.
    """

    column: str
    indices: tuple[IndexItem, ...] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.column, str) or not self.column.strip():
            raise ConfigError(f"gripper column must be a non-empty string, got {self.column!r}")
        if any(ch in self.column for ch in "[]"):
            raise ConfigError(f"gripper column must not contain brackets, got {self.column!r}")
        if self.indices is None:
            return
        if not isinstance(self.indices, tuple) or not self.indices:
            raise ConfigError(
                f"gripper indices must be a non-empty tuple or None, got {self.indices!r}"
            )
        for item in self.indices:
            if isinstance(item, IndexRange):
                for end in (item.start, item.stop):
                    if end is not None and (isinstance(end, bool) or not isinstance(end, int)):
                        raise ConfigError(f"gripper index range {item} must hold integers")
            elif isinstance(item, bool) or not isinstance(item, int):
                raise ConfigError(
                    f"gripper index must be an int or IndexRange, got {item!r} in {self.indices!r}"
                )

    def __str__(self) -> str:
        if self.indices is None:
            return self.column
        return f"{self.column}[{','.join(str(i) for i in self.indices)}]"

    def resolve(self, width: int, *, episode_index: int | None = None) -> np.ndarray:
        """The column positions this spec selects from a column ``width`` dimensions wide."""
        if self.indices is None:
            return np.arange(width, dtype=np.int64)
        where = "" if episode_index is None else f" in episode {episode_index}"
        out: list[int] = []
        for item in self.indices:
            if isinstance(item, IndexRange):
                if (item.start is not None and not -width <= item.start <= width) or (
                    item.stop is not None and not -width <= item.stop <= width
                ):
                    raise EpisodeDataError(
                        f"gripper spec {self}: range {item} is out of range for column "
                        f"{self.column!r}{where}, which has width {width} "
                        f"(valid indices 0..{width - 1} or -{width}..-1)"
                    )
                picked = range(width)[slice(item.start, item.stop)]
                if len(picked) == 0:
                    raise EpisodeDataError(
                        f"gripper spec {self}: range {item} selects no dimension of column "
                        f"{self.column!r}{where} (width {width})"
                    )
                out.extend(picked)
            else:
                if not -width <= item < width:
                    raise EpisodeDataError(
                        f"gripper spec {self}: index {item} is out of range for column "
                        f"{self.column!r}{where}, which has width {width} "
                        f"(valid indices 0..{width - 1} or -{width}..-1)"
                    )
                out.append(item % width)
        # Keep the order given, drop repeats: a dimension named twice is not counted twice.
        return np.asarray(list(dict.fromkeys(out)), dtype=np.int64)


def parse_gripper_spec(text: str | GripperSpec) -> GripperSpec:
    """Parse ``--gripper`` text such as ``observation.state[7:13,29:35]``."""
    if isinstance(text, GripperSpec):
        return text
    if not isinstance(text, str):
        raise ConfigError(f"gripper spec must be a string, got {text!r}")
    match = _SPEC_RE.match(text)
    if match is None:
        raise ConfigError(
            f"cannot parse gripper spec {text!r}; expected COLUMN or COLUMN[INDICES], e.g. "
            "'action[-1]', 'observation.state[7]', 'observation.state[7:13,29:35]'"
        )
    column, index_text = match["column"], match["index"]
    if index_text is None:
        return GripperSpec(column)
    items: list[IndexItem] = []
    for raw in index_text.split(","):
        part = raw.strip()
        if _INT_RE.match(part):
            items.append(int(part))
            continue
        ends = part.split(":")
        if len(ends) == 2 and all(not e.strip() or _INT_RE.match(e.strip()) for e in ends):
            start, stop = (int(e) if e.strip() else None for e in ends)
            items.append(IndexRange(start, stop))
            continue
        raise ConfigError(
            f"cannot parse index {part!r} in gripper spec {text!r}; use integers and "
            "start:stop ranges separated by commas, e.g. 'observation.state[7:13,29:35]'"
        )
    return GripperSpec(column, tuple(items))


def parse_gripper_specs(text: str | GripperSpec | Sequence[GripperSpec]) -> tuple[GripperSpec, ...]:
    """One or several signals: ``|`` separates the end effectors whose flips all cut
    segments, e.g. ``'actions[5]|actions[11]'`` (a left and a right hand)."""
    if isinstance(text, GripperSpec):
        return (text,)
    if isinstance(text, str):
        parts = text.split(SIGNAL_SEPARATOR)
        if len(parts) > 1 and not all(p.strip() for p in parts):
            raise ConfigError(
                f"cannot parse gripper spec {text!r}: an empty signal around "
                f"{SIGNAL_SEPARATOR!r}; e.g. 'actions[5]|actions[11]'"
            )
        return tuple(parse_gripper_spec(p) for p in parts)
    specs = (
        tuple(p for p in text if isinstance(p, GripperSpec)) if isinstance(text, Sequence) else ()
    )
    if specs and len(specs) == len(text):
        return specs
    raise ConfigError(f"gripper spec must be a string, got {text!r}")


def join_specs(specs: Iterable[GripperSpec]) -> str:
    """The text :func:`parse_gripper_specs` reads back."""
    return SIGNAL_SEPARATOR.join(str(s) for s in specs)


def extract_signal(
    episode_data: Mapping[str, np.ndarray],
    spec: GripperSpec | str,
    *,
    episode_index: int | None = None,
) -> np.ndarray:
    """The end-effector signal of one episode: ``(T,)`` float64, the mean of the chosen dims.

    Raises :class:`EpisodeDataError` when the column is missing (listing the numeric columns
    that are there), an index is out of range (giving the column's width) or the signal holds
    NaN/inf (naming the episode and the first bad frame).
    """
    spec = parse_gripper_spec(spec)
    where = "" if episode_index is None else f" in episode {episode_index}"
    if spec.column not in episode_data:
        numeric = [
            k
            for k, v in episode_data.items()
            if np.asarray(v).dtype.kind in "biuf" and np.asarray(v).ndim >= 1
        ]
        raise EpisodeDataError(
            f"gripper column {spec.column!r} not found{where}; numeric columns: "
            f"{', '.join(numeric) if numeric else '(none)'}. Pass e.g. --gripper "
            f"'{numeric[0] if numeric else 'action'}[-1]'"
        )
    values = np.asarray(episode_data[spec.column])
    if values.dtype.kind not in "biuf":
        raise EpisodeDataError(
            f"gripper column {spec.column!r}{where} is not numeric (dtype {values.dtype})"
        )
    if values.ndim == 0:
        raise EpisodeDataError(f"gripper column {spec.column!r}{where} is a scalar, not per-frame")
    matrix = values.reshape(values.shape[0], -1)
    idx = spec.resolve(matrix.shape[1], episode_index=episode_index)
    chosen = matrix[:, idx].astype(np.float64, copy=False)
    signal = chosen[:, 0].copy() if chosen.shape[1] == 1 else chosen.mean(axis=1)
    finite = np.isfinite(chosen).all(axis=1)
    if not finite.all():
        frame = int(np.flatnonzero(~finite)[0])
        bad = chosen[frame][~np.isfinite(chosen[frame])][0]
        raise EpisodeDataError(
            f"gripper signal {spec}{where} is {bad} at frame {frame} "
            f"({int((~finite).sum())} non-finite frame(s)); clean the data, pick another "
            "column with --gripper, or leave the episode out with --exclude-episodes"
            + (f" {episode_index}" if episode_index is not None else "")
        )
    return signal


@dataclass(frozen=True)
class GripperDetection:
    """The outcome of :func:`detect_gripper`: the signal(s), why, and which side is closed.

    ``more`` holds the signals of further end effectors (the other hand of a two-handed
    robot): each one's flips cut segments too. ``closed_when`` gives per signal
    (``spec`` first) ``"above"`` or ``"below"`` the threshold, or ``"data"`` to infer it
    from the episodes' starts; empty means ``"above"`` for every signal (a format's
    convention, e.g. RLDS).
    """

    spec: GripperSpec
    reason: str
    more: tuple[GripperSpec, ...] = ()
    closed_when: tuple[str, ...] = ()

    @property
    def specs(self) -> tuple[GripperSpec, ...]:
        """Every signal, ``spec`` first."""
        return (self.spec, *self.more)

    @property
    def polarities(self) -> tuple[str, ...]:
        """``closed_when`` with one entry per signal."""
        return self.closed_when or ("above",) * len(self.specs)


def feature_dim_names(names: Any, width: int) -> list[str] | None:
    """Per-dimension names of a LeRobot feature, or ``None`` when they are not usable.

    LeRobot stores ``names`` as a list (``["x", "y", "gripper"]``), a dict of one list
    (``{"motors": [...]}``, common in v2.x conversions) or nested lists; anything whose
    flattened length is not the feature's width is ignored.
    """
    if names is None:
        return None
    if isinstance(names, Mapping):
        lists = [v for v in names.values() if isinstance(v, list | tuple)]
        flat = [str(x) for lst in lists for x in _flatten(lst)]
    elif isinstance(names, list | tuple):
        flat = [str(x) for x in _flatten(names)]
    else:
        return None
    return flat if len(flat) == width else None


def _flatten(items: Iterable[Any]) -> Iterable[Any]:
    for item in items:
        if isinstance(item, list | tuple):
            yield from _flatten(item)
        else:
            yield item


def _width(shape: tuple[int, ...]) -> int:
    return int(np.prod(shape)) if shape else 1


def detect_gripper(reader: EpisodeReader, *, min_hold: int = 5) -> GripperDetection:
    """Choose the end-effector signal(s) from the dataset's feature names and motion.

    In order: a dataset format's own convention (the reader's ``gripper_convention``); a
    feature whose per-dimension names contain "gripper" (action features first, then the
    others in their order in ``info.json``); a feature whose key contains "gripper"; then
    the dimensions named like a hand, a finger or a claw (:mod:`sieve.stages.end_effector`),
    of which the one per arm whose motion on a sample of episodes shows grasps best
    (flips that hold ``min_hold`` frames). Several "gripper" dimensions in one feature are
    averaged, as before (a warning says so). Nothing found: a :class:`ConfigError` whose
    suggestions are the dataset's own dimensions that move most like a gripper.
    """
    known = reader.gripper_convention()
    if known is not None:  # a dataset format's own convention (RLDS / Open X-Embodiment)
        return GripperDetection(parse_gripper_spec(known.spec), known.reason)
    columns = list(reader.numeric_columns)
    ordered = sorted(columns, key=lambda c: (not c.startswith("action"), columns.index(c)))
    found = _detect_gripper_per_arm(reader, ordered, min_hold)
    if found is None:
        found = _detect_by_gripper_name(reader, ordered)
    if found is None:
        found = _detect_by_motion(reader, ordered, min_hold)
    return found


@dataclass(frozen=True)
class _ArmGripper:
    """The "gripper"-named dimensions of one arm in one column (``indices`` None: the
    whole column, found by its key)."""

    side: str
    column: str
    indices: tuple[int, ...] | None
    labels: tuple[str, ...]

    @property
    def spec(self) -> GripperSpec:
        return GripperSpec(self.column, self.indices)


def _grippers_by_arm(reader: EpisodeReader, ordered: list[str]) -> list[_ArmGripper]:
    """Per arm (left, right), the first column of ``ordered`` with a dimension named like a
    gripper on that arm (``left_gripper``), or whose key is (``action.left_gripper``)."""
    from sieve.stages.end_effector import name_side

    found: dict[str, _ArmGripper] = {}
    for column in ordered:
        info = reader.features[column]
        width = _width(tuple(info.shape))
        key_side = name_side(column)
        dim_names = feature_dim_names(info.names, width) or []
        by_side: dict[str, list[int]] = {}
        for i, name in enumerate(dim_names):
            side = name_side(name) or key_side
            if _KEYWORD in name.lower() and side is not None:
                by_side.setdefault(side, []).append(i)
        for side, hits in by_side.items():
            labels = tuple(dim_names[i] for i in hits)
            found.setdefault(side, _ArmGripper(side, column, tuple(hits), labels))
        if not by_side and _KEYWORD in column.lower() and key_side is not None:
            found.setdefault(key_side, _ArmGripper(key_side, column, None, (column,)))
    return [found[side] for side in ("left", "right") if side in found]


def _detect_gripper_per_arm(
    reader: EpisodeReader, ordered: list[str], min_hold: int
) -> GripperDetection | None:
    """A bimanual robot whose grippers are named per arm (``left_gripper``,
    ``right_gripper``): one signal per arm whose motion shows grasps (both arms' flips cut
    segments), not their mean. None unless two arms have one."""
    from sieve.stages.end_effector import MIN_SCORE, MIN_SHARE, name_polarity, score_motion

    arms = _grippers_by_arm(reader, ordered)
    if len(arms) < 2:
        return None
    data, offsets = _sample(reader, list(dict.fromkeys(arm.column for arm in arms)))
    scores = []
    for arm in arms:
        values = data[arm.column]
        signal = values if arm.indices is None else values[:, list(arm.indices)]
        scores.append(score_motion(signal.mean(axis=1), offsets, min_hold)[0])
    top = max(m.score for m in scores)
    used = [k for k, m in enumerate(scores) if m.score >= max(MIN_SCORE, MIN_SHARE * top)]
    used = used or list(range(len(arms)))  # named grippers, none shows grasps: all of them
    parts = [
        f"{arms[k].side} arm {arms[k].spec} {', '.join(map(repr, arms[k].labels))}:"
        f" {scores[k].flips:.1f} flips per episode, bimodality {scores[k].bimodality:.2f}"
        for k in used
    ]
    notes = "".join(
        f"; the {arms[k].side} arm shows no grasps ({arms[k].spec}:"
        f" {scores[k].flips:.1f} flips per episode)"
        for k in range(len(arms))
        if k not in used
    )
    if len(used) > 1:
        notes += "; every one's flips cut segments"
    specs = tuple(arms[k].spec for k in used)
    reason = (
        f"using {join_specs(specs)} (a gripper named per arm, one signal per arm, over"
        f" {int(offsets.size - 1)} sampled episodes: {'; '.join(parts)}{notes})"
    )
    polarity = []
    for k in used:
        said = {name_polarity(label) for label in arms[k].labels}
        polarity.append(said.pop() if len(said) == 1 and None not in said else "data")
    return GripperDetection(specs[0], reason, more=specs[1:], closed_when=tuple(map(str, polarity)))


def _detect_by_gripper_name(reader: EpisodeReader, ordered: list[str]) -> GripperDetection | None:
    """A dimension or a feature key named "gripper" (the detection of SIEVE <= 0.3)."""
    from sieve.stages.end_effector import name_polarity

    for column in ordered:
        info = reader.features[column]
        width = _width(tuple(info.shape))
        dim_names = feature_dim_names(info.names, width)
        if not dim_names:
            continue
        hits = [i for i, n in enumerate(dim_names) if _KEYWORD in n.lower()]
        if not hits:
            continue
        spec = GripperSpec(column, tuple(hits))
        named = ", ".join(repr(dim_names[i]) for i in hits)
        reason = f"using {spec} (feature names contain {_KEYWORD!r}: {named})"
        if len(hits) > 1:
            logger.warning(
                "%d dimensions of %s are named like a gripper (%s); their mean is the signal. "
                "Pass --gripper to choose one.",
                len(hits),
                column,
                named,
            )
        said = {name_polarity(dim_names[i]) for i in hits}
        polarity = said.pop() if len(said) == 1 and None not in said else "data"
        return GripperDetection(spec, reason, closed_when=(str(polarity),))
    for column in ordered:
        if _KEYWORD in column.lower():
            spec = GripperSpec(column)
            width = _width(tuple(reader.features[column].shape))
            extra = "" if width == 1 else f", mean of its {width} dimensions"
            return GripperDetection(
                spec,
                f"using {spec} (feature key contains {_KEYWORD!r}{extra})",
                closed_when=(name_polarity(column) or "data",),
            )
    return None


#: Episodes read to score the candidate dimensions' motion (spread over the dataset).
SAMPLE_EPISODES = 24
# Features wider than this (an image stored as numbers) are not searched for a gripper.
_MAX_WIDTH = 512


def _sample(reader: EpisodeReader, columns: list[str]) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The columns of up to :data:`SAMPLE_EPISODES` episodes spread over the dataset, one
    after the other (``(frames, width)`` float64 each), and the episodes' row offsets."""
    from sieve.io.protocol import iter_blocks

    eps = np.asarray(reader.episode_indices)
    if eps.size == 0:
        return {c: np.zeros((0, 1)) for c in columns}, np.zeros(1, np.int64)
    picks = np.unique(np.linspace(0, eps.size - 1, min(eps.size, SAMPLE_EPISODES)).round())
    parts: dict[str, list[np.ndarray]] = {c: [] for c in columns}
    lengths: list[np.ndarray] = []
    for block in iter_blocks(reader, columns, episodes=eps[picks.astype(np.int64)].tolist()):
        lengths.append(block.lengths)
        for c in columns:
            values = np.asarray(block.columns[c])
            parts[c].append(values.reshape(values.shape[0], -1).astype(np.float64))
    offsets = np.concatenate(([0], np.cumsum(np.concatenate(lengths)))).astype(np.int64)
    keep = np.diff(offsets) > 0  # an empty episode has nothing to score
    data = {c: np.concatenate(v) for c, v in parts.items()}
    return data, np.concatenate(([0], np.cumsum(np.diff(offsets)[keep]))).astype(np.int64)


def _described(
    reader: EpisodeReader, ordered: list[str]
) -> list[tuple[str, int, list[str] | None]]:
    """``(key, width, per-dimension names)`` of the columns a gripper may be in."""
    out = []
    for column in ordered:
        info = reader.features[column]
        width = _width(tuple(info.shape))
        if width <= _MAX_WIDTH:
            out.append((column, width, feature_dim_names(info.names, width)))
    return out


def _detect_by_motion(reader: EpisodeReader, ordered: list[str], min_hold: int) -> GripperDetection:
    """Per arm, the hand/finger-named dimension whose motion shows grasps best."""
    from sieve.stages.end_effector import best_per_side, find_candidates, score_motion

    described = _described(reader, ordered)
    cands = find_candidates(described)
    scores: list[Any] = []
    offsets = np.zeros(1, np.int64)
    if cands:
        data, offsets = _sample(reader, list(dict.fromkeys(c.column for c in cands)))
        scores = [score_motion(data[c.column][:, [c.index]], offsets, min_hold)[0] for c in cands]
        chosen = best_per_side(cands, scores)
        if chosen:
            idle = sorted({str(c.side) for c in cands if c.side} - {str(c.side) for c, _ in chosen})
            return _motion_detection(chosen, int(offsets.size - 1), len(cands), idle)
    raise _no_signal_error(reader, ordered, described, bool(cands), min_hold)


def _motion_detection(
    chosen: list[Any], n_sampled: int, n_cands: int, idle: list[str]
) -> GripperDetection:
    from sieve.stages.end_effector import name_polarity

    specs = tuple(GripperSpec(c.column, (c.index,)) for c, _ in chosen)
    parts = [
        f"{c.side + ' arm' if c.side else 'end effector'} {c.where} {c.label!r}: "
        f"{m.flips:.1f} flips per episode, bimodality {m.bimodality:.2f}"
        for c, m in chosen
    ]
    notes = "".join(f"; the {side} arm shows no grasps" for side in idle)
    if len(specs) > 1:
        notes += "; every one's flips cut segments"
    reason = (
        f"using {join_specs(specs)} (of {n_cands} dimensions named like a hand, finger or "
        f"gripper, the one per arm whose motion over {n_sampled} sampled episodes shows grasps"
        f" best: {'; '.join(parts)}{notes})"
    )
    polarity = tuple(name_polarity(c.label) or "data" for c, _ in chosen)
    return GripperDetection(specs[0], reason, more=specs[1:], closed_when=polarity)


def _no_signal_error(
    reader: EpisodeReader,
    ordered: list[str],
    described: list[tuple[str, int, list[str] | None]],
    had_candidates: bool,
    min_hold: int,
) -> ConfigError:
    """No end effector found: the error, with the dimensions that move most like one."""
    ranked = _ranked_dimensions(reader, described, min_hold)[:3]
    columns = list(reader.numeric_columns)
    shown = ", ".join(f"{c} {list(reader.features[c].shape)}" for c in columns) or "(none)"
    why = (
        "the dimensions named like a hand or finger show no grasps"
        if had_candidates
        else "and none is named like a hand, finger or claw"
    )
    text = (
        f"no end-effector signal found in {reader.root}: no feature key or per-dimension name "
        f"contains {_KEYWORD!r}, {why}. Numeric columns: {shown}."
    )
    if ranked:
        best = [_ranked_text(cand, score) for cand, score in ranked]
        text += (
            f" The dimensions that move most like a gripper: {', '.join(best)}. Pass one, e.g."
            f" --gripper '{ranked[0][0].where}', or several (two hands) joined with"
            f" '{SIGNAL_SEPARATOR}'"
        )
    else:
        example = next(
            (c for c in ordered if c.startswith("action")), columns[0] if columns else "action"
        )
        text += f" No dimension flips between two values; pass one, e.g. --gripper '{example}[0]'"
    return ConfigError(text)


def _ranked_dimensions(
    reader: EpisodeReader, described: list[tuple[str, int, list[str] | None]], min_hold: int
) -> list[tuple[Any, Any]]:
    """Every dimension of ``described`` that flips at all, as (candidate, motion score),
    the one that moves most like a gripper first (scored on a sample of episodes)."""
    from sieve.stages.end_effector import Candidate, score_motion

    cands: list[Candidate] = []
    scores: list[Any] = []
    if described:
        data, offsets = _sample(reader, [key for key, _, _ in described])
        for key, width, names in described:
            cands += [
                Candidate(key, i, names[i] if names else f"{key}[{i}]", None) for i in range(width)
            ]
            scores += score_motion(data[key], offsets, min_hold)
    order = sorted(
        (i for i in range(len(cands)) if scores[i].score > 0), key=lambda i: -scores[i].score
    )
    return [(cands[i], scores[i]) for i in order]


def _ranked_text(cand: Any, score: Any) -> str:
    return (
        f"{cand.where} ({cand.label!r}: {score.flips:.1f} flips per episode, "
        f"bimodality {score.bimodality:.2f})"
    )


def likely_signals(
    reader: EpisodeReader,
    *,
    min_hold: int = 5,
    exclude: str | Sequence[GripperSpec] = (),
    limit: int = 3,
) -> list[str]:
    """The dimensions of ``reader`` that move most like a gripper on a sample of episodes
    (not those ``exclude`` reads, a spec as ``--gripper`` takes), best first, each described
    as ``action[3] ('kRightHandIndex': 2.0 flips per episode, bimodality 0.91)``: what a
    warning or an error suggests for ``--gripper``."""
    columns = list(reader.numeric_columns)
    ordered = sorted(columns, key=lambda c: (not c.startswith("action"), columns.index(c)))
    described = _described(reader, ordered)
    widths = {key: width for key, width, _ in described}
    skip: set[tuple[str, int]] = set()
    for spec in parse_gripper_specs(exclude) if exclude else ():
        if spec.column in widths:
            try:
                picked = spec.resolve(widths[spec.column])
            except EpisodeDataError:
                continue
            skip.update((spec.column, int(i)) for i in picked)
    ranked = _ranked_dimensions(reader, described, min_hold)
    kept = [(c, m) for c, m in ranked if (c.column, c.index) not in skip]
    return [_ranked_text(c, m) for c, m in kept[:limit]]


def dataset_signal_range(
    reader: EpisodeReader, spec: GripperSpec | str, *, progress: Any = None
) -> tuple[float, float]:
    """(min, max) of the end-effector signal over every frame of the dataset, streamed.

    ``progress``: an optional tqdm-like factory, ``progress(desc=..., total=..., unit=...)``.
    """
    spec = parse_gripper_spec(spec)
    lo, hi = np.inf, -np.inf
    bar = progress(desc="gripper range", total=reader.num_episodes, unit="ep") if progress else None
    try:
        for ep, data in reader.iter_episodes(columns=[spec.column]):
            signal = extract_signal(data, spec, episode_index=int(ep))
            if signal.size:
                lo, hi = min(lo, float(signal.min())), max(hi, float(signal.max()))
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    if not np.isfinite(lo):
        raise EpisodeDataError(f"dataset {reader.root} has no frames to read {spec} from")
    return lo, hi


def midpoint_threshold(lo: float, hi: float) -> float:
    """The default threshold: the middle of the dataset's signal range."""
    if lo == hi:
        logger.warning(
            "the gripper signal is constant (%g) over the whole dataset: no episode will be split",
            lo,
        )
    return 0.5 * (lo + hi)

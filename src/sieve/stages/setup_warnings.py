"""Warnings about a setup that probably went wrong, computed after the primitives.

A selection can finish without an error and still rest on a bad setup. Three checks look
for the usual ones; each warning that fires is a :class:`SetupWarning` (``code``, a one-line
``message`` and the ``fix``) that ``sieve select`` prints in its summary, ``selection.json``
lists under ``"warnings"`` and the report shows in a box. They only report: no selection
changes because of them.

``one-segment``     more than half of the episodes have a single segment: the end-effector
                    signal probably does not show the grasps (a thumb's rotation, an idle
                    hand). The message names the signal and the dataset's dimensions that
                    move most like a gripper.
``k-edge``          the K search chose the smallest or the largest K it tried (the smallest
                    only where it is above 2, since K = 1 is never searched): the best K may
                    lie outside the range.
``session-blocks``  the primitives follow contiguous blocks of episode indices (recording
                    sessions) more than chance allows: each episode's histogram of
                    primitives is split at up to three changepoints along the episode
                    index, and the normalised mutual information between a segment's
                    primitive and its episode's block is compared with the same
                    computation on episodes in shuffled order. With a task per episode the
                    split is made within each task, so tasks recorded one after the other
                    do not count as sessions. Where the task text is there but does not
                    group the episodes (a string of its own per episode, many empty), the
                    structural task scopes (sieve.stages.task_scopes) stand in for the
                    tasks: where the blocks of the whole pool show the primitives, the
                    split is made again within each scope, and only that score counts. A
                    per-episode field that names a session or a recording time
                    (``session``, ``date``, ``recorded_at``, ...), where the reader gives
                    episode metadata, is scored the same way.

The session check reads at most :data:`SESSION_SAMPLE` episodes (a seeded sample, kept in
index order) and a few shuffles of them, so it takes a fraction of a second at any size.
"""

from __future__ import annotations

import logging
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from sieve.io.protocol import EpisodeReader

__all__ = [
    "SESSION_SAMPLE",
    "BlockScore",
    "SetupChecks",
    "SetupWarning",
    "block_score",
    "field_score",
    "k_edge_warning",
    "one_segment_warning",
    "session_fields",
    "session_hit",
    "session_warning",
    "setup_checks",
]

log = logging.getLogger(__name__)

#: Share of one-segment episodes above which ``one-segment`` fires.
ONE_SEGMENT_SHARE = 0.5
#: Episodes the session check reads at most (a seeded sample in index order).
SESSION_SAMPLE = 4000
#: Shuffles of the sample that make the chance level.
SESSION_SHUFFLES = 8
#: Blocks of episode indices searched (changepoints + 1).
MAX_BLOCKS = 4
#: ``session-blocks`` fires where the mutual information is at least this much above the
#: shuffled episodes' ...
SESSION_EXCESS = 0.15
#: ... and at least this many times theirs.
SESSION_RATIO = 2.0
_SESSION_FIELD_RE = re.compile(r"(session|date|day|time|recorded|recording|operator|batch)")


@dataclass(frozen=True)
class SetupWarning:
    """One warning: a short code, a one-line message and what to do about it."""

    code: str
    message: str
    fix: str

    def to_dict(self) -> dict[str, str]:
        return {"code": self.code, "message": self.message, "fix": self.fix}

    def line(self) -> str:
        """The summary line: the message, then the fix."""
        return f"{self.message}; {self.fix}"


# ---- one segment per episode ---------------------------------------------------------------


def one_segment_warning(
    segments_per_episode: np.ndarray, signal: str | None, alternatives: Sequence[str] = ()
) -> SetupWarning | None:
    """``one-segment`` when more than half of the episodes have one segment."""
    counts = np.asarray(segments_per_episode)
    if counts.size == 0:
        return None
    single = int((counts == 1).sum())
    if single <= ONE_SEGMENT_SHARE * counts.size:
        return None
    used = f"the end-effector signal {signal}" if signal else "the end-effector signal"
    message = (
        f"{single} of {counts.size} episodes have one segment: {used} probably does not show"
        " the grasps"
    )
    if alternatives:
        fix = (
            f"the dimensions that move most like a gripper are {', '.join(alternatives)};"
            " pass one with --gripper (two hands: 'a|b')"
        )
    else:
        fix = "name the signal that opens and closes with --gripper (two hands: 'a|b')"
    return SetupWarning("one-segment", message, fix)


# ---- K on the edge of its range ------------------------------------------------------------


def k_edge_warning(
    k: int, k_curve: Sequence[Mapping[str, Any]], searched: bool
) -> SetupWarning | None:
    """``k-edge`` when the search chose the smallest (above 2) or the largest K it tried."""
    ks = sorted({int(row["k"]) for row in k_curve})
    if not searched or len(ks) < 3:
        return None
    lo, hi = ks[0], ks[-1]
    if int(k) == hi:
        side, wider = "largest", f"{lo}:{2 * hi}"
    elif int(k) == lo and lo > 2:
        side, wider = "smallest", f"2:{hi}"
    else:
        return None
    return SetupWarning(
        "k-edge",
        f"K = {k} is the {side} K searched ({lo} to {hi}): the best K may lie outside the range",
        f"search a wider range, e.g. --k-range {wider}",
    )


# ---- primitives that follow recording sessions ---------------------------------------------


@dataclass(frozen=True)
class BlockScore:
    """How well a grouping of episodes predicts the primitives, against chance."""

    source: str  # "episode blocks" or the metadata field's name
    nmi: float  # normalised mutual information of (primitive, group)
    chance: float  # its mean over shuffled episodes
    chance_max: float
    blocks: list[tuple[int, int]]  # episode-index ranges (first, last) of the blocks
    episodes: int  # episodes scored (the sample)
    seconds: float

    @property
    def excess(self) -> float:
        return self.nmi - self.chance

    def to_dict(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "nmi": round(self.nmi, 4),
            "chance": round(self.chance, 4),
            "chance_max": round(self.chance_max, 4),
            "blocks": [list(b) for b in self.blocks],
            "episodes": self.episodes,
        }


def _nmi(a: np.ndarray, b: np.ndarray) -> float:
    """Normalised mutual information (arithmetic mean of the entropies) of two labelings."""
    a = np.unique(a, return_inverse=True)[1]
    b = np.unique(b, return_inverse=True)[1]
    na, nb = int(a.max()) + 1, int(b.max()) + 1
    if na < 2 or nb < 2:
        return 0.0
    joint = np.bincount(a * nb + b, minlength=na * nb).reshape(na, nb) / a.size
    pa, pb = joint.sum(axis=1), joint.sum(axis=0)
    nz = joint > 0
    mi = float((joint[nz] * np.log(joint[nz] / np.outer(pa, pb)[nz])).sum())
    ha = -float((pa[pa > 0] * np.log(pa[pa > 0])).sum())
    hb = -float((pb[pb > 0] * np.log(pb[pb > 0])).sum())
    return max(0.0, mi / (0.5 * (ha + hb))) if ha + hb > 0 else 0.0


def _histograms(labels: np.ndarray, counts: np.ndarray, k: int) -> np.ndarray:
    """Each episode's share of segments per primitive, ``(episodes, k)``."""
    owner = np.repeat(np.arange(counts.size), counts)
    hist = np.bincount(owner * k + labels, minlength=counts.size * k).reshape(counts.size, k)
    shares: np.ndarray = hist / np.maximum(counts, 1)[:, None]
    return shares


def _split_points(x: np.ndarray, max_blocks: int, min_size: int) -> list[int]:
    """Greedy changepoints of the rows of ``x`` (binary segmentation on the squared error
    around each block's mean), in the order found."""
    n = x.shape[0]
    cum = np.vstack([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    cum2 = np.concatenate([[0.0], np.cumsum((x * x).sum(axis=1))])

    def sse(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        s = cum[b] - cum[a]
        out: np.ndarray = cum2[b] - cum2[a] - (s * s).sum(axis=1) / np.maximum(b - a, 1)
        return out

    cuts: list[int] = []
    for _ in range(max_blocks - 1):
        bounds = [0, *sorted(cuts), n]
        best_gain, best_cut = 0.0, -1
        for a, b in pairwise(bounds):
            cand = np.arange(a + min_size, b - min_size + 1)
            if cand.size == 0:
                continue
            whole = sse(np.array([a]), np.array([b]))[0]
            gain = whole - sse(np.full(cand.size, a), cand) - sse(cand, np.full(cand.size, b))
            i = int(np.argmax(gain))
            if gain[i] > best_gain:
                best_gain, best_cut = float(gain[i]), int(cand[i])
        if best_cut < 0:
            break
        cuts.append(best_cut)
    return cuts


def _block_nmis(
    labels: np.ndarray, counts: np.ndarray, groups: list[np.ndarray], k: int, min_size: int
) -> tuple[list[float], list[list[int]]]:
    """Per number of blocks (2, 3, ...): the NMI of (primitive, block) with each group of
    episode positions split into that many blocks along its order, and the cuts."""
    hist = _histograms(labels, counts, k)
    cuts_per_group = [_split_points(hist[g], MAX_BLOCKS, min_size) for g in groups]
    out: list[float] = []
    for blocks in range(2, MAX_BLOCKS + 1):
        block = np.full(counts.size, -1, np.int64)  # -1: in no group (a task too small)
        for gi, (g, cuts) in enumerate(zip(groups, cuts_per_group, strict=True)):
            local = np.searchsorted(np.sort(cuts[: blocks - 1]), np.arange(g.size), side="right")
            block[g] = gi * MAX_BLOCKS + local
        seg_block = np.repeat(block, counts)
        scored = seg_block >= 0
        out.append(_nmi(labels[scored], seg_block[scored]))
    return out, cuts_per_group


def _segment_rows(starts: np.ndarray, episodes: np.ndarray) -> np.ndarray:
    """The segment rows of the episode positions ``episodes``, in that order."""
    lengths = starts[episodes + 1] - starts[episodes]
    first = np.repeat(starts[episodes] - np.concatenate([[0], np.cumsum(lengths)[:-1]]), lengths)
    return first + np.arange(int(lengths.sum()))


def _sample(n: int, seed: int) -> np.ndarray:
    if n <= SESSION_SAMPLE:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, SESSION_SAMPLE, replace=False))


def _subset(
    labels: np.ndarray, offsets: np.ndarray, positions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The segment labels and segment counts of the episode positions ``positions``."""
    counts = np.diff(offsets)[positions]
    return labels[_segment_rows(offsets, positions)], counts


def block_score(
    labels: np.ndarray,
    offsets: np.ndarray,
    episodes: np.ndarray,
    *,
    num_primitives: int,
    task_id: np.ndarray | None = None,
    seed: int = 0,
) -> BlockScore | None:
    """How well contiguous blocks of episode indices predict the primitives (see the module
    docstring); None when the pool is too small to tell (fewer than 20 episodes)."""
    t0 = time.perf_counter()
    n = int(episodes.size)
    if n < 20:
        return None
    pos = _sample(n, seed)
    lab, counts = _subset(np.asarray(labels, np.int64), np.asarray(offsets, np.int64), pos)
    tasks = np.zeros(pos.size, np.int64) if task_id is None else np.asarray(task_id)[pos]
    groups = [np.flatnonzero(tasks == t) for t in np.unique(tasks)]
    groups = [g for g in groups if g.size >= 20]
    if not groups:  # every task too small to split: blocks would only find the tasks
        return None
    min_size = max(3, pos.size // 20)
    nmis, cuts = _block_nmis(lab, counts, groups, num_primitives, min_size)
    rng = np.random.default_rng(seed + 1)
    starts = np.concatenate([[0], np.cumsum(counts)])
    chance = []
    for _ in range(SESSION_SHUFFLES):
        order = rng.permutation(pos.size)
        shuffled = lab[_segment_rows(starts, order)]
        c_nmis, _ = _block_nmis(
            shuffled, counts[order], _groups_in(order, groups), num_primitives, min_size
        )
        chance.append(c_nmis)
    table = np.asarray(chance)
    best = int(np.argmax(np.asarray(nmis) - table.mean(axis=0)))
    ep = np.asarray(episodes)[pos]
    blocks = _blocks_of(ep, groups[0], cuts[0][: best + 1]) if len(groups) == 1 else []
    return BlockScore(
        "episode blocks",
        float(nmis[best]),
        float(table[:, best].mean()),
        float(table[:, best].max()),
        blocks,
        int(pos.size),
        time.perf_counter() - t0,
    )


def _groups_in(order: np.ndarray, groups: list[np.ndarray]) -> list[np.ndarray]:
    """``groups`` (positions) after the positions are put in ``order``: a shuffle that
    keeps every episode in its task."""
    where = np.empty(order.size, np.int64)
    where[order] = np.arange(order.size)
    return [np.sort(where[g]) for g in groups]


def _blocks_of(episodes: np.ndarray, group: np.ndarray, cuts: list[int]) -> list[tuple[int, int]]:
    bounds = [0, *sorted(cuts), group.size]
    return [(int(episodes[group[a]]), int(episodes[group[b - 1]])) for a, b in pairwise(bounds)]


def field_score(
    labels: np.ndarray,
    offsets: np.ndarray,
    values: Sequence[Any],
    name: str,
    *,
    seed: int = 0,
) -> BlockScore | None:
    """How well a per-episode field (a session id, a recording date) predicts the
    primitives, against the field shuffled over the episodes; None when it has fewer than
    2 or more than half as many values as episodes."""
    t0 = time.perf_counter()
    n = len(values)
    codes = np.unique(np.asarray([str(v) for v in values], dtype=object), return_inverse=True)[1]
    distinct = int(codes.max()) + 1 if n else 0
    if n < 20 or not 2 <= distinct <= n // 2:
        return None
    pos = _sample(n, seed)
    lab, counts = _subset(np.asarray(labels, np.int64), np.asarray(offsets, np.int64), pos)
    group = codes[pos]
    nmi = _nmi(lab, np.repeat(group, counts))
    rng = np.random.default_rng(seed + 2)
    chance = [_nmi(lab, np.repeat(rng.permutation(group), counts)) for _ in range(SESSION_SHUFFLES)]
    return BlockScore(
        name,
        nmi,
        float(np.mean(chance)),
        float(np.max(chance)),
        [],
        int(pos.size),
        time.perf_counter() - t0,
    )


def session_fields(metadata: Sequence[Mapping[str, Any]]) -> dict[str, list[Any]]:
    """The per-episode metadata fields (one mapping per episode) named like a session or a
    recording time, with a scalar value in every episode."""
    if not metadata:
        return {}
    names = [k for k in metadata[0] if _SESSION_FIELD_RE.search(str(k).lower())]
    out: dict[str, list[Any]] = {}
    for name in names:
        values = [m.get(name) for m in metadata]
        if all(isinstance(v, str | int | float) and not isinstance(v, bool) for v in values):
            out[str(name)] = values
    return out


def session_hit(scores: Sequence[BlockScore]) -> BlockScore | None:
    """The strongest score that clears both thresholds (what ``session-blocks`` reports),
    or None."""
    hits = [
        s
        for s in scores
        if s.excess >= SESSION_EXCESS and s.nmi >= SESSION_RATIO * s.chance and s.nmi > s.chance_max
    ]
    return max(hits, key=lambda s: s.excess) if hits else None


def session_warning(scores: Sequence[BlockScore]) -> SetupWarning | None:
    """``session-blocks`` for the strongest score that clears both thresholds."""
    top = session_hit(scores)
    if top is None:
        return None
    if top.source == "episode blocks":
        where = "contiguous blocks of episode indices"
        if top.blocks:
            where += " (" + ", ".join(f"{a}-{b}" for a, b in top.blocks) + ")"
    else:
        where = f"the episodes' {top.source!r} field"
    message = (
        f"the primitives follow {where} more than their motion: normalised mutual information"
        f" {top.nmi:.2f} against {top.chance:.2f} by chance. Recording sessions probably"
        " differ by a constant pose offset (an idle joint, a recalibrated arm) that the"
        " proprio features encode"
    )
    fix = (
        "select each session on its own (--episodes A-B), describe columns without the"
        " offset joints (--state/--action), or use a video encoder (--encoder)"
    )
    return SetupWarning("session-blocks", message, fix)


# ---- all of them ---------------------------------------------------------------------------


@dataclass
class SetupChecks:
    """The warnings of a run and the numbers behind them (``selection.json``)."""

    warnings: list[SetupWarning]
    numbers: dict[str, Any]
    session_scores: list[BlockScore] = field(default_factory=list)
    """Every session score computed (episode blocks, metadata fields)."""

    @property
    def session_blocks(self) -> BlockScore | None:
        """The score behind ``session-blocks``, where that warning fired."""
        return session_hit(self.session_scores)

    def session_score(self, source: str) -> BlockScore | None:
        """The score of ``source`` (``"episode blocks"`` or a field's name), if computed."""
        return next((s for s in self.session_scores if s.source == source), None)

    def info(self) -> dict[str, Any]:
        return {"warnings": [w.to_dict() for w in self.warnings], "setup_checks": self.numbers}


def _signal_of(segments: Any) -> tuple[str | None, int]:
    """The end-effector spec a segments table was cut with, and its min_hold."""
    if segments is None:
        return None, 5
    from sieve.stages.segmentation import segmentation_info

    info = segmentation_info(segments)
    return (str(info["gripper"]) if info.get("gripper") else None), int(info.get("min_hold") or 5)


def _alternatives(reader: EpisodeReader | None, signal: str | None, min_hold: int) -> list[str]:
    if reader is None:
        return []
    from sieve.stages.gripper import likely_signals

    try:
        return likely_signals(reader, min_hold=min_hold, exclude=signal or ())
    except Exception as exc:  # a suggestion must never fail the run
        log.debug("no --gripper suggestions: %s", exc)
        return []


def _metadata_scores(
    reader: EpisodeReader | None,
    labels: np.ndarray,
    offsets: np.ndarray,
    episodes: np.ndarray,
    seed: int,
) -> list[BlockScore]:
    """Scores of the per-episode metadata fields named like a session, where the reader
    gives episode metadata (``episode_metadata(ep)``: RLDS ``episode_metadata``, LeRobot's
    session and date fields of ``meta/episodes``)."""
    if reader is None or not len(episodes):
        return []
    try:
        # the fields are those of the first episode's metadata (session_fields): none there,
        # none to read (a LeRobot dataset without session fields gives none)
        if not reader.episode_metadata(int(episodes[0])):
            return []
        metadata = [reader.episode_metadata(int(e)) for e in episodes]
    except Exception as exc:  # metadata is optional: without it the check is skipped
        log.debug("no episode metadata for the session check: %s", exc)
        return []
    fields = session_fields(metadata)
    scores = [field_score(labels, offsets, v, name, seed=seed) for name, v in fields.items()]
    return [s for s in scores if s is not None]


def _blocks_within(
    labels: np.ndarray,
    offsets: np.ndarray,
    episodes: np.ndarray,
    num_primitives: int,
    task_id: np.ndarray | None,
    structure: Callable[[np.ndarray], np.ndarray] | None,
    seed: int,
) -> tuple[BlockScore | None, str]:
    """The episode-blocks score and what its blocks were split within: ``"tasks"``, the
    ``"pool"`` or ``"N structural scopes"`` (see :func:`setup_checks`)."""

    def score(groups: np.ndarray | None) -> BlockScore | None:
        return block_score(
            labels, offsets, episodes, num_primitives=num_primitives, task_id=groups, seed=seed
        )

    if structure is None:
        return score(task_id), "pool" if task_id is None else "tasks"
    whole = score(None)
    if whole is None or session_hit([whole]) is None:
        return whole, "pool"
    # the scopes of the episodes the check scores (block_score's sample) are all it reads
    positions = _sample(int(np.asarray(episodes).size), seed)
    scopes = np.full(np.asarray(episodes).size, -1, np.int64)
    scopes[positions] = np.asarray(structure(positions), np.int64)
    found = int(np.unique(scopes[positions]).size)
    log.info(
        "session check: the primitives follow blocks of the whole pool (NMI %.2f against"
        " %.2f); the task text does not group the episodes, so the blocks are split again"
        " within the %d structural task scopes",
        whole.nmi,
        whole.chance,
        found,
    )
    return score(scopes), f"{found} structural scopes"


def setup_checks(
    labels: np.ndarray,
    offsets: np.ndarray,
    episodes: np.ndarray,
    *,
    k: int,
    k_curve: Sequence[Mapping[str, Any]],
    searched: bool,
    num_primitives: int,
    segments: Any = None,
    reader: EpisodeReader | None = None,
    task_id: np.ndarray | None = None,
    structure: Callable[[np.ndarray], np.ndarray] | None = None,
    seed: int = 0,
) -> SetupChecks:
    """Every check of this module on a run's primitives (``labels`` per segment, episode
    ``i`` owning rows ``offsets[i]:offsets[i + 1]``). ``segments`` (the segments table)
    names the end-effector signal; ``reader`` gives the ``--gripper`` suggestions and any
    episode metadata; ``task_id`` keeps the session check within tasks. ``structure``
    (given where the task text does not group the episodes, in place of ``task_id``) gives
    the structural task scopes of the episode positions it is handed (the check's sample),
    asked for only where the blocks of the whole pool would fire."""
    counts = np.diff(np.asarray(offsets, np.int64))
    signal, min_hold = _signal_of(segments)
    found: list[SetupWarning | None] = []
    single = float((counts == 1).mean()) if counts.size else 0.0
    if single > ONE_SEGMENT_SHARE:
        found.append(one_segment_warning(counts, signal, _alternatives(reader, signal, min_hold)))
    found.append(k_edge_warning(k, k_curve, searched))
    scores: list[BlockScore] = []
    blocks, within = _blocks_within(
        labels, offsets, episodes, num_primitives, task_id, structure, seed
    )
    if blocks is not None:
        scores.append(blocks)
    scores += _metadata_scores(reader, labels, offsets, episodes, seed)
    found.append(session_warning(scores))
    warnings = [w for w in found if w is not None]
    for w in warnings:
        log.info("setup warning (%s): %s", w.code, w.line())
    numbers = {
        "one_segment_share": round(single, 4),
        "signal": signal,
        "session": [s.to_dict() for s in scores],
        "session_within": within,
    }
    return SetupChecks(warnings, numbers, scores)

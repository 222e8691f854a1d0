"""``--dataset-split exposure``: how many episodes each dataset of a mixture keeps.

Datasets are scopes above tasks. Each dataset is first selected on its own terms with the
count it is guaranteed (:func:`sieve.pipeline.mixture.guaranteed_counts`: half its
proportional count by default, its ``floor``, or all of it with ``keep_all``). What is left
of the budget goes to one greedy of the exposure objective over the buckets of every
dataset, continuing from what the guaranteed selections already keep
(:func:`sieve.stages.scoped_allocation.cross_scope_fill`, the same fill that moves budget
across tasks with ``--task-floor``): a dataset whose episodes repeat what is already kept
gains little from more episodes, one that adds primitives and transitions gains much. The
same tiers as inside one dataset: clean episodes of common buckets first, then rare ones,
then the episodes the quality guard flagged. A dataset that reaches its ``cap`` is held
there and the rest goes to the others.

The greedy decides *how many* episodes each dataset keeps; *which* ones is then the
dataset's own selection of that count (a separate ``sieve select DATASET --budget
COUNT``), so every dataset's run folder is exactly such a run.

The buckets of the greedy are (dataset, the dataset's own bucket, pattern) triples. With
primitives per dataset (:data:`PER_DATASET`), a pattern is the dataset's own pattern and
every primitive and transition is a term of that dataset alone. With shared primitives,
the pattern is made of primitive ids clustered over the union of the datasets' segment
features (:mod:`sieve.pipeline.mixture_primitives`), so a primitive two datasets both show
is one term.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sieve.errors import ConfigError

__all__ = [
    "ExposureSettings",
    "RunStructure",
    "exposure_counts",
    "read_run_structure",
    "term_coverage",
]


@dataclass(frozen=True)
class RunStructure:
    """One dataset's selection as its run folder records it (``episodes.parquet``)."""

    episodes: np.ndarray  # (N,) int64 episode indices, sorted
    offsets: np.ndarray  # (N+1,) int64 segment offsets of the episodes
    labels: np.ndarray  # (S,) int64 the dataset's own primitive id of every segment
    num_primitives: int
    bucket: np.ndarray  # (N,) int64 the run's bucket of every episode
    selected: np.ndarray  # (N,) bool kept by the run
    flagged: np.ndarray | None  # (N,) bool flagged by the quality guard, where it ran

    @property
    def num_episodes(self) -> int:
        return int(self.episodes.size)


@dataclass(frozen=True)
class ExposureSettings:
    """The objective's options, as the datasets' runs used them (their ``config``)."""

    weights: str = "paper"
    primitive_terms: bool = True
    transitions: bool = True
    min_support: float = 0.0
    quality_budget: bool = False
    backend: str = "auto"

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> ExposureSettings:
        """From a ``selection.json`` ``config`` entry."""
        return cls(
            weights=str(config.get("weights", "paper")),
            primitive_terms=bool(config.get("primitive_terms", True)),
            transitions=bool(config.get("transitions", True)),
            min_support=float(config.get("min_support", 0.0)),
            quality_budget=bool(config.get("quality_budget", False)),
            backend=str(config.get("allocation_backend", "auto")),
        )


def read_run_structure(folder: str | Path) -> tuple[RunStructure, dict[str, Any]]:
    """A ``sieve select`` run folder's structure and its ``selection.json``.

    Refuses a folder of a baseline method (no patterns): the exposure split needs a SIEVE
    method (``--method sieve``, ``sieve-plus``, ...).
    """
    import pyarrow.parquet as pq

    folder = Path(folder)
    selection = json.loads((folder / "selection.json").read_text(encoding="utf-8"))
    table = pq.read_table(folder / "episodes.parquet")
    missing = [c for c in ("pattern", "bucket", "selected") if c not in table.column_names]
    if missing or "k" not in selection:
        raise ConfigError(
            f"{folder}: method {selection.get('method')!r} records no patterns ({missing});"
            " --dataset-split exposure needs a SIEVE method (sieve, sieve-plus, ...)"
        )
    order = np.argsort(table.column("episode_index").to_numpy(), kind="stable")
    table = table.take(order)
    pattern = table.column("pattern").combine_chunks()
    lengths = np.asarray(pattern.value_lengths().to_numpy(zero_copy_only=False), dtype=np.int64)
    flagged = None
    if "quality_flag" in table.column_names:
        flagged = np.asarray(table.column("quality_flag").to_numpy(), dtype=bool)
    structure = RunStructure(
        episodes=np.asarray(table.column("episode_index").to_numpy(), dtype=np.int64),
        offsets=np.r_[0, np.cumsum(lengths)].astype(np.int64),
        labels=np.asarray(pattern.flatten().to_numpy(), dtype=np.int64),
        num_primitives=int(selection["k"]),
        bucket=np.asarray(table.column("bucket").to_numpy(), dtype=np.int64),
        selected=np.asarray(table.column("selected").to_numpy(), dtype=bool),
        flagged=flagged,
    )
    return structure, selection


@dataclass(frozen=True)
class _Union:
    """Every dataset's episodes side by side (dataset after dataset)."""

    labels: np.ndarray  # (S,) global primitive id of every segment
    offsets: np.ndarray  # (N+1,)
    num_primitives: int
    dataset: np.ndarray  # (N,) dataset of every episode position
    bucket: np.ndarray  # (N,) (dataset, own bucket, pattern) bucket of every position
    selected: np.ndarray  # (N,) bool
    flagged: np.ndarray | None


def _union(
    runs: Sequence[RunStructure],
    shared: Sequence[np.ndarray] | None,
    num_shared: int,
    use_flags: bool,
) -> tuple[_Union, Any]:
    """The datasets' episodes as one pool, and its patterns (global primitive ids: the
    dataset's own ids shifted past the previous datasets', or the ``shared`` ones)."""
    from sieve.stages.patterns import build_patterns

    if shared is None:
        shifts = np.cumsum([0, *[r.num_primitives for r in runs]])
        labels = np.concatenate([r.labels + shifts[i] for i, r in enumerate(runs)])
        num_primitives = int(shifts[-1])
    else:
        labels = np.concatenate([np.asarray(s, dtype=np.int64) for s in shared])
        num_primitives = int(num_shared)
    lengths = np.concatenate([np.diff(r.offsets) for r in runs])
    offsets = np.r_[0, np.cumsum(lengths)].astype(np.int64)
    n = int(lengths.size)
    patterns = build_patterns(labels, offsets, np.arange(n), num_primitives=num_primitives)
    dataset = np.repeat(np.arange(len(runs)), [r.num_episodes for r in runs])
    own = np.concatenate([r.bucket for r in runs])
    keys = np.stack([dataset, own, patterns.bucket_of_episode], axis=1)
    bucket = np.unique(keys, axis=0, return_inverse=True)[1].reshape(-1).astype(np.int64)
    flagged = None
    if use_flags and all(r.flagged is not None for r in runs):
        flagged = np.concatenate([r.flagged for r in runs if r.flagged is not None])
    union = _Union(
        labels=labels,
        offsets=offsets,
        num_primitives=num_primitives,
        dataset=dataset,
        bucket=bucket,
        selected=np.concatenate([r.selected for r in runs]),
        flagged=flagged,
    )
    return union, patterns


def exposure_counts(
    runs: Sequence[RunStructure],
    total: int,
    *,
    caps: Sequence[int | None],
    settings: ExposureSettings,
    shared: Sequence[np.ndarray] | None = None,
    num_shared: int = 0,
) -> list[int]:
    """Episodes per dataset: what each run keeps (its guaranteed count), plus the rest of
    ``total`` spent by the exposure greedy over every dataset's buckets.

    ``caps``: the most episodes a dataset may keep (None: its size). A dataset the greedy
    takes past its cap is held at the cap, and the greedy is run again for what is left
    over the others (at most once per dataset). ``shared``: per dataset, the shared
    primitive id of every segment (in the order of its ``labels``), ids below
    ``num_shared``; None: primitives per dataset.
    """
    from sieve.stages.scoped_allocation import cross_scope_fill

    start = [int(r.selected.sum()) for r in runs]
    rest = int(total) - sum(start)
    if rest < 0:
        raise ConfigError(
            f"the datasets' guaranteed selections keep {sum(start)} episodes, more than the"
            f" budget of {total}"
        )
    union, patterns = _union(runs, shared, num_shared, settings.quality_budget)
    num_b = int(union.bucket.max()) + 1
    kept = np.bincount(union.bucket[union.selected], minlength=num_b)
    bucket_dataset = np.zeros(num_b, dtype=np.int64)
    bucket_dataset[union.bucket] = union.dataset
    limit = [
        r.num_episodes if c is None else min(int(c), r.num_episodes)
        for r, c in zip(runs, caps, strict=True)
    ]
    held = np.zeros(len(runs), dtype=bool)
    while True:
        fixed = sum(limit[i] - start[i] for i in np.flatnonzero(held))
        added = cross_scope_fill(
            patterns,
            union.bucket,
            kept[union.bucket],
            union.dataset,
            rest - fixed,
            min_support=settings.min_support,
            flagged=union.flagged,
            weights=settings.weights,
            primitives=settings.primitive_terms,
            transitions=settings.transitions,
            backend=settings.backend,
            held=held[bucket_dataset],
        )
        gained = np.bincount(bucket_dataset, weights=added, minlength=len(runs)).astype(int)
        counts = [limit[i] if held[i] else start[i] + int(gained[i]) for i in range(len(runs))]
        over = [i for i in range(len(runs)) if not held[i] and counts[i] > limit[i]]
        if not over:
            break
        held[over] = True
    if sum(counts) != total:
        raise ConfigError(
            f"the exposure split could place {sum(counts)} of {total} episodes: the datasets'"
            " caps and sizes hold fewer; raise the caps or lower --budget"
        )
    return counts


def _episode_terms(
    labels: np.ndarray, offsets: np.ndarray, keep: np.ndarray
) -> tuple[set[int], set[tuple[int, int]]]:
    """The primitives and transitions the episodes with ``keep`` show (a one-segment
    episode's transition is ``(c, END)``, END = -1, as in the patterns)."""
    lengths = np.diff(offsets)
    seg_keep = np.repeat(keep, lengths)
    prims = set(np.unique(labels[seg_keep]).tolist())
    episode = np.repeat(np.arange(lengths.size), lengths)
    inner = np.flatnonzero((episode[:-1] == episode[1:]) & seg_keep[:-1])
    pairs = {(int(labels[j]), int(labels[j + 1])) for j in inner}
    single = np.flatnonzero(keep & (lengths == 1))
    pairs |= {(int(labels[offsets[e]]), -1) for e in single}
    return prims, pairs


def term_coverage(
    runs: Sequence[RunStructure],
    shared: Sequence[np.ndarray],
    num_shared: int,
    kept: Sequence[np.ndarray],
    names: Sequence[str],
) -> dict[str, Any]:
    """Which datasets supply each shared primitive and transition, in the whole pool
    (``before``) and among the kept episodes (``after``; ``kept``: per dataset a bool per
    episode), and per dataset how many terms it alone supplies."""
    before = [
        _episode_terms(s, r.offsets, np.ones(r.num_episodes, dtype=bool))
        for r, s in zip(runs, shared, strict=True)
    ]
    after = [_episode_terms(s, r.offsets, k) for r, s, k in zip(runs, shared, kept, strict=True)]
    terms: list[dict[str, Any]] = []
    every_prim = sorted(set().union(*(b[0] for b in before)))
    for prim in every_prim:
        row: dict[str, Any] = {"kind": "primitive", "primitive": int(prim)}
        row["before"] = [n for n, t in zip(names, before, strict=True) if prim in t[0]]
        row["after"] = [n for n, t in zip(names, after, strict=True) if prim in t[0]]
        terms.append(row)
    every_pair = sorted(set().union(*(b[1] for b in before)))
    for pair in every_pair:
        row = {"kind": "transition", "from": pair[0], "to": None if pair[1] == -1 else pair[1]}
        row["before"] = [n for n, t in zip(names, before, strict=True) if pair in t[1]]
        row["after"] = [n for n, t in zip(names, after, strict=True) if pair in t[1]]
        terms.append(row)
    per_dataset = {}
    for name in names:
        per_dataset[name] = {
            "only_here_before": sum(1 for t in terms if t["before"] == [name]),
            "only_here_after": sum(1 for t in terms if t["after"] == [name]),
        }
    return {
        "num_primitives": int(num_shared),
        "terms": terms,
        "datasets": per_dataset,
        "lost": sum(1 for t in terms if not t["after"]),
    }

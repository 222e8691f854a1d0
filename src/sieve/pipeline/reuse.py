"""One dataset's structure found once and selected at several budgets, in one process.

Everything :func:`sieve.pipeline.run.select_from_dataset` does before the budget matters
(segmentation, encoding, the quality stage's reading, PCA, the K search and clustering,
task scopes, setup checks, ``--proprio-features auto``'s switch) depends on the dataset,
its episodes and the options, never on the budget. ``--dataset-split exposure`` selects
each dataset twice, first with its guaranteed count and then with the count the exposure
greedy gave it (:mod:`sieve.cli._mixture_exposure`); inside :func:`reuse_structure` the
second run takes what the first one found instead of finding it again, so it costs the
allocation and the tables alone. The result is the same: the same inputs go through the
same stages (the byte-for-byte tests compare such a folder with a separate run).

Outside :func:`reuse_structure` nothing is kept: a single ``sieve select`` never holds
anything beyond its run. Inside, an entry is handed out once and dropped (a third run of
the same dataset finds it again), and every entry is dropped when the block ends.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["keep", "reuse_key", "reuse_structure", "take"]

_KEPT: ContextVar[dict[str, Any] | None] = ContextVar("sieve_reuse_structure", default=None)


@contextmanager
def reuse_structure() -> Iterator[None]:
    """Inside the block, a run keeps what it found for a later run of the same dataset."""
    token = _KEPT.set({})
    try:
        yield
    finally:
        _KEPT.reset(token)


def reuse_key(reader: Any, config: Any, segmentation: Any, embedding_cache: Any) -> str | None:
    """What the found structure depends on, as one string; None outside
    :func:`reuse_structure` (nothing is kept then)."""
    if _KEPT.get() is None:
        return None
    episodes = np.asarray(reader.episode_indices, dtype=np.int64)
    cache = None if embedding_cache is None else str(Path(embedding_cache).resolve())
    parts = (
        str(Path(reader.root).resolve()),
        reader.fingerprint(),
        hashlib.sha256(episodes.tobytes()).hexdigest(),
        repr(config),
        repr(segmentation),
        cache,
    )
    return "\n".join(str(p) for p in parts)


def keep(key: str | None, value: Any) -> None:
    """Keep ``value`` under ``key`` (nothing outside :func:`reuse_structure`)."""
    kept = _KEPT.get()
    if kept is not None and key is not None:
        kept[key] = value


def take(key: str | None) -> Any:
    """The value kept under ``key``, removed from the keep; None if there is none."""
    kept = _KEPT.get()
    if kept is None or key is None:
        return None
    return kept.pop(key, None)

"""Helpers shared by the baseline methods: budget checks, reading per-frame arrays from a
dataset, turning episode scores into a selection, building the per-episode table."""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from sieve.errors import ConfigError, EpisodeDataError

if TYPE_CHECKING:
    import torch

    from sieve.io.protocol import DatasetReader
    from sieve.methods.base import SelectionInput

__all__: list[str] = []

log = logging.getLogger(__name__)


def check_budget(budget: int, n: int, *, method: str) -> int:
    """Validate an episode count against the pool size; returns it as ``int``."""
    if isinstance(budget, bool) or not isinstance(budget, (int, np.integer)):
        raise ConfigError(
            f"{method}: budget must be an episode count (int), got {budget!r}; convert a "
            "fraction with sieve.pipeline.run.resolve_budget(budget, num_episodes)"
        )
    if not 0 <= int(budget) <= n:
        raise ConfigError(f"{method}: budget must be in [0, {n}] (the pool size), got {budget}")
    return int(budget)


def pool_indices(data: SelectionInput, *, method: str) -> np.ndarray:
    eps = np.asarray(data.episode_indices, dtype=np.int64)
    if eps.ndim != 1:
        raise ConfigError(f"{method}: episode_indices must be 1-D, got shape {eps.shape}")
    if eps.size and np.any(np.diff(eps) <= 0):
        raise ConfigError(f"{method}: episode_indices must be sorted and unique")
    return eps


@dataclass
class EpisodeArrays:
    """Per-frame arrays of every pool episode, concatenated (frame-major)."""

    episode_indices: np.ndarray  # (n_episodes,) int64
    lengths: np.ndarray  # (n_episodes,) int64
    columns: dict[str, np.ndarray]  # name -> (n_frames, d) float32

    @property
    def starts(self) -> np.ndarray:
        return np.concatenate([[0], np.cumsum(self.lengths)[:-1]]).astype(np.int64)

    @property
    def frame_episode(self) -> np.ndarray:
        """Position (0..n_episodes-1) of the episode each frame belongs to."""
        return np.repeat(np.arange(len(self.lengths)), self.lengths)

    def episode_slices(self) -> Iterator[slice]:
        for s, n in zip(self.starts.tolist(), self.lengths.tolist(), strict=True):
            yield slice(s, s + n)


def with_data_columns(
    config: Any, reader: DatasetReader | None, asked: tuple[str | None, str | None]
) -> Any:
    """``config`` (a baseline's options) with ``state_key`` and ``action_key`` set: those
    ``asked`` (``--method-opt``, or ``--state`` / ``--action``), else the first usual name
    the dataset has, as the proprio encoder chooses (``observation.state`` or ``state``,
    ..., ``action`` or ``actions``, ...). A name the dataset lacks is kept as asked, so
    :func:`read_columns` reports it with the dataset's columns."""
    from dataclasses import replace

    from sieve.encoders.proprio import DEFAULT_COLUMNS, state_action_columns

    numeric = list(reader.numeric_columns) if reader is not None else []
    found = state_action_columns(numeric, *asked) if numeric else (None, None)
    state, action = (
        a if a is not None else (f if f is not None else d)
        for a, f, d in zip(asked, found, DEFAULT_COLUMNS, strict=True)
    )
    return replace(config, state_key=state, action_key=action)


def read_columns(
    data: SelectionInput, columns: Sequence[str], *, method: str, min_length: int = 1
) -> EpisodeArrays:
    """Read ``columns`` of every pool episode as float32 ``(T, d)`` arrays."""
    reader = data.reader
    if reader is None:
        raise ConfigError(
            f"{method} needs the dataset's per-frame data: select from a dataset path "
            "(sieve select DATASET ...), not from a features file alone"
        )
    available = set(reader.features)
    for col in columns:
        if available and col not in available:
            numeric = ", ".join(reader.numeric_columns or sorted(available))
            raise ConfigError(
                f"{method}: the dataset has no column {col!r}; numeric columns: {numeric}. "
                "Name it with --state COLUMN / --action COLUMN (or --method-opt"
                " state_key=... / action_key=...)"
            )
    eps = pool_indices(data, method=method)
    parts: dict[str, list[np.ndarray]] = {c: [] for c in columns}
    lengths = np.zeros(len(eps), dtype=np.int64)
    for i, ep in enumerate(eps.tolist()):
        arrays = reader.read_episode(ep, list(columns))
        length = None
        for col in columns:
            arr = np.asarray(arrays[col], dtype=np.float32)
            if arr.ndim == 1:
                arr = arr[:, None]
            arr = arr.reshape(arr.shape[0], -1)
            if length is None:
                length = arr.shape[0]
            elif arr.shape[0] != length:
                raise EpisodeDataError(
                    f"episode {ep}: column {col!r} has {arr.shape[0]} frames, expected {length}"
                )
            if not np.all(np.isfinite(arr)):
                raise EpisodeDataError(
                    f"episode {ep}: column {col!r} contains NaN or inf; fix the data or leave"
                    f" the episode out with --exclude-episodes {ep}"
                )
            parts[col].append(arr)
        if length is None or length < min_length:
            raise EpisodeDataError(
                f"episode {ep} has {length or 0} frames; {method} needs at least {min_length}"
            )
        lengths[i] = length
    cols = {
        c: (np.concatenate(v, axis=0) if v else np.zeros((0, 1), np.float32))
        for c, v in parts.items()
    }
    return EpisodeArrays(episode_indices=eps, lengths=lengths, columns=cols)


def standardize(x: np.ndarray) -> np.ndarray:
    """Per-dimension z-score (constant dimensions become 0)."""
    x64 = x.astype(np.float64)
    mean = x64.mean(axis=0)
    std = x64.std(axis=0)
    std[std < 1e-8] = 1.0
    out: np.ndarray = ((x64 - mean) / std).astype(np.float32)
    return out


def episode_means(values: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Mean of a per-frame value within each episode (frame-major concatenation)."""
    frame_ep = np.repeat(np.arange(len(lengths)), lengths)
    sums = np.bincount(frame_ep, weights=values.astype(np.float64), minlength=len(lengths))
    out: np.ndarray = sums / np.maximum(lengths, 1)
    return out


def top_by_keys(keys: Sequence[np.ndarray], budget: int) -> tuple[np.ndarray, np.ndarray]:
    """Order positions by descending ``keys[0]``, then ``keys[1]``, ... then ascending position.

    Returns ``(rank, chosen)``: the 0-based rank of every position and a boolean mask of the
    ``budget`` best."""
    n = len(keys[0])
    # np.lexsort sorts by the LAST key first, ascending: negate for descending order.
    order = np.lexsort([np.arange(n)] + [-np.asarray(k, dtype=np.float64) for k in reversed(keys)])
    rank = np.empty(n, dtype=np.int64)
    rank[order] = np.arange(n)
    chosen = rank < budget
    return rank, chosen


def episode_table(episode_indices: np.ndarray, selected: np.ndarray, **columns: Any) -> Any:
    """``pa.Table`` with episode_index, selected and any further per-episode columns."""
    import pyarrow as pa

    data: dict[str, Any] = {
        "episode_index": pa.array(np.asarray(episode_indices, dtype=np.int64)),
        "selected": pa.array(np.asarray(selected, dtype=bool)),
    }
    for name, values in columns.items():
        data[name] = pa.array(np.asarray(values))
    return pa.table(data)


def require_torch(method: str) -> Any:
    from sieve._deps import require

    return require("torch", extra="baselines", purpose=f"the {method} baseline")


@contextlib.contextmanager
def torch_seeded(seed: int) -> Iterator[torch.Generator]:
    """Seed torch for one block without touching the caller's global RNG state.

    Yields a ``torch.Generator`` for explicit draws; parameter initialisation inside the
    block uses the (forked, re-seeded) global generator."""
    import torch

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        gen = torch.Generator().manual_seed(seed + 1)
        yield gen


def torch_seed_from(rng: np.random.Generator) -> int:
    return int(rng.integers(0, 2**31 - 1))

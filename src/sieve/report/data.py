"""Load a run directory (``sieve select --out DIR``) and derive what the report shows.

The files are the ones ARCHITECTURE.md lists under "Output files": ``selection.json``,
``episodes.parquet``, ``segments.parquet`` (methods that find primitives) and, optionally,
``timings.json``. Everything here is plain Python/numpy/pyarrow; no plotting.
"""

from __future__ import annotations

import base64
import gzip
import itertools
import json
import logging
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sieve.errors import SieveError

__all__ = [
    "END",
    "Coverage",
    "ReportError",
    "RunData",
    "coverage",
    "episode_table_blob",
    "load_run",
    "pattern_label",
    "transitions_of",
]

log = logging.getLogger(__name__)

SELECTION_FILE = "selection.json"
EPISODES_FILE = "episodes.parquet"
SEGMENTS_FILE = "segments.parquet"
TIMINGS_FILE = "timings.json"

END = -1
"""Stands for the terminal state in a transition ``(c, END)`` of a one-segment episode."""

# Columns of episodes.parquet in the order the table shows them; others follow.
_KNOWN_COLUMNS = (
    "episode_index",
    "pattern",
    "num_segments",
    "bucket",
    "bucket_size",
    "bucket_budget",
    "rank",
    "distance",
    "similarity",
    "score",
    "selected",
)


class ReportError(SieveError):
    """A run directory that cannot be reported on (missing or inconsistent files)."""


@dataclass
class RunData:
    """The contents of one run directory, validated."""

    run_dir: Path
    selection: dict[str, Any]
    episodes: pa.Table
    """One row per episode, sorted by ``episode_index``; has at least ``selected``."""
    segments: pa.Table | None
    """One row per segment with ``primitive``, or None when the method found no primitives."""
    timings: dict[str, float] = field(default_factory=dict)
    patterns: list[tuple[int, ...]] | None = None
    """Composition pattern of each episode (row order of ``episodes``), when known."""

    @property
    def episode_index(self) -> np.ndarray:
        return np.asarray(self.episodes.column("episode_index").to_numpy(), dtype=np.int64)

    @property
    def selected(self) -> np.ndarray:
        return np.asarray(
            self.episodes.column("selected").to_numpy(zero_copy_only=False), dtype=bool
        )

    @property
    def method(self) -> str:
        return str(self.selection.get("method", "unknown"))

    @property
    def num_episodes(self) -> int:
        return int(self.episodes.num_rows)

    @property
    def num_selected(self) -> int:
        return int(self.selected.sum())

    @property
    def k(self) -> int | None:
        k = self.selection.get("k")
        if k is not None:
            return int(k)
        if self.segments is not None and self.segments.num_rows:
            return int(np.max(self.segments.column("primitive").to_numpy())) + 1
        return None

    @property
    def k_curve(self) -> list[dict[str, float]]:
        curve = self.selection.get("k_curve") or []
        return [dict(point) for point in curve]

    @property
    def seed(self) -> Any:
        return self.selection.get("seed")

    def dataset_path(self) -> Path | None:
        """The dataset path recorded in selection.json (``dataset`` as a path or a mapping)."""
        ds = self.selection.get("dataset")
        if isinstance(ds, dict):
            ds = ds.get("path") or ds.get("root")
        if not ds:
            return None
        path = Path(str(ds))
        # a relative path is taken from the working directory first, then the run directory
        if not path.is_absolute() and not path.exists() and (self.run_dir / path).exists():
            path = self.run_dir / path
        return path

    def dataset_fingerprint(self) -> str | None:
        ds = self.selection.get("dataset")
        if isinstance(ds, dict) and ds.get("fingerprint"):
            return str(ds["fingerprint"])
        return None


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ReportError(f"{path} is not valid JSON ({exc}); re-run `sieve select`") from exc
    if not isinstance(data, dict):
        raise ReportError(f"{path} must hold a JSON object, found {type(data).__name__}")
    return data


def _read_parquet(path: Path) -> pa.Table:
    try:
        return pq.read_table(path)
    except (OSError, pa.ArrowInvalid) as exc:
        raise ReportError(
            f"{path} cannot be read as parquet ({exc}); re-run `sieve select`"
        ) from exc


def _require_columns(table: pa.Table, path: Path, columns: tuple[str, ...]) -> None:
    missing = [c for c in columns if c not in table.column_names]
    if missing:
        raise ReportError(
            f"{path} lacks column(s) {', '.join(missing)} (has {', '.join(table.column_names)});"
            " it was not written by `sieve select` of this version: re-run it"
        )


def load_run(run_dir: str | Path) -> RunData:
    """Read and check a run directory; raises :class:`ReportError` naming the file at fault."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ReportError(
            f"run directory {run_dir} does not exist: pass the --out DIR of `sieve select`"
        )
    sel_path = run_dir / SELECTION_FILE
    if not sel_path.is_file():
        raise ReportError(
            f"{run_dir} has no {SELECTION_FILE}: pass the --out DIR of a finished `sieve select`"
        )
    selection = _read_json(sel_path)
    ep_path = run_dir / EPISODES_FILE
    if not ep_path.is_file():
        raise ReportError(
            f"{run_dir} has no {EPISODES_FILE}: re-run `sieve select --out {run_dir}`"
        )
    episodes = _read_parquet(ep_path)
    _require_columns(episodes, ep_path, ("episode_index", "selected"))
    episodes = episodes.sort_by("episode_index")
    ep_idx = episodes.column("episode_index").to_numpy()
    if len(ep_idx) > 1 and np.any(np.diff(ep_idx) == 0):
        dup = int(ep_idx[np.flatnonzero(np.diff(ep_idx) == 0)[0]])
        raise ReportError(f"{ep_path} lists episode {dup} twice; re-run `sieve select`")
    if episodes.column("selected").null_count:
        raise ReportError(f"{ep_path}: column 'selected' has nulls; re-run `sieve select`")

    listed = selection.get("selected_episodes")
    if listed is not None:
        kept = ep_idx[np.asarray(episodes.column("selected").to_numpy(zero_copy_only=False), bool)]
        if len(listed) != len(kept) or not np.array_equal(np.asarray(listed, np.int64), kept):
            raise ReportError(
                f"{sel_path} lists {len(listed)} selected episodes but {ep_path} marks "
                f"{len(kept)}; the two files come from different runs: re-run `sieve select`"
            )

    segments = None
    seg_path = run_dir / SEGMENTS_FILE
    if seg_path.is_file():
        segments = _read_parquet(seg_path)
        _require_columns(
            segments,
            seg_path,
            ("episode_index", "segment_index", "start_frame", "end_frame", "primitive"),
        )
        segments = segments.sort_by(
            [("episode_index", "ascending"), ("segment_index", "ascending")]
        )
        unknown = np.setdiff1d(segments.column("episode_index").to_numpy(), ep_idx)
        if len(unknown):
            raise ReportError(
                f"{seg_path} has segments of episode {int(unknown[0])}, which {ep_path} does "
                "not list; the files come from different runs: re-run `sieve select`"
            )

    timings: dict[str, float] = {}
    for source in (selection.get("timings") or {}, _timings_file(run_dir)):
        for stage, seconds in source.items():
            if isinstance(seconds, int | float) and not isinstance(seconds, bool):
                timings[str(stage)] = float(seconds)

    run = RunData(
        run_dir=run_dir, selection=selection, episodes=episodes, segments=segments, timings=timings
    )
    run.patterns = _patterns(run)
    return run


def _timings_file(run_dir: Path) -> dict[str, Any]:
    path = run_dir / TIMINGS_FILE
    if not path.is_file():
        return {}
    data = _read_json(path)
    nested = data.get("timings")
    return nested if isinstance(nested, dict) else data


def _patterns(run: RunData) -> list[tuple[int, ...]] | None:
    """Each episode's pattern from episodes.parquet, else rebuilt from segments.parquet."""
    if "pattern" in run.episodes.column_names:
        col = run.episodes.column("pattern")
        if pa.types.is_list(col.type) or pa.types.is_large_list(col.type):
            return [tuple(int(x) for x in p) if p is not None else () for p in col.to_pylist()]
        # a pattern written as text, e.g. "3-1-4"
        return [_parse_pattern(p) for p in col.to_pylist()]
    if run.segments is None:
        return None
    eps = run.segments.column("episode_index").to_numpy()
    prims = run.segments.column("primitive").to_numpy()
    by_ep: dict[int, list[int]] = {}
    for e, c in zip(eps.tolist(), prims.tolist(), strict=True):
        by_ep.setdefault(e, []).append(c)
    return [tuple(by_ep.get(int(e), ())) for e in run.episode_index.tolist()]


def _parse_pattern(value: Any) -> tuple[int, ...]:
    if value is None:
        return ()
    text = str(value).strip("[]() ")
    parts = [p for p in text.replace(",", "-").replace(" ", "-").split("-") if p]
    return tuple(int(p) for p in parts)


def pattern_label(pattern: tuple[int, ...]) -> str:
    """``(3, 1, 4)`` -> ``"3-1-4"`` (the spelling the table search understands)."""
    return "-".join(str(c) for c in pattern) if pattern else "(none)"


def transitions_of(pattern: tuple[int, ...]) -> list[tuple[int, int]]:
    """Adjacent pairs of a pattern; a one-segment pattern has the one pair ``(c, END)``."""
    if len(pattern) == 1:
        return [(pattern[0], END)]
    return list(itertools.pairwise(pattern))


@dataclass
class Coverage:
    """How many episodes expose each primitive / transition, before and after selection."""

    primitives: list[int]
    primitive_before: list[int]
    primitive_after: list[int]
    transitions: list[tuple[int, int]]
    transition_before: list[int]
    transition_after: list[int]
    patterns_before: list[tuple[tuple[int, ...], int]]
    """All patterns with their episode counts, most common first (ties: smaller pattern)."""
    patterns_after: dict[tuple[int, ...], int]


def coverage(run: RunData) -> Coverage | None:
    """Exposure counts; None when the run has no patterns (e.g. a random baseline)."""
    if run.patterns is None:
        return None
    selected = run.selected
    prim_b: Counter[int] = Counter()
    prim_a: Counter[int] = Counter()
    tr_b: Counter[tuple[int, int]] = Counter()
    tr_a: Counter[tuple[int, int]] = Counter()
    pat_b: Counter[tuple[int, ...]] = Counter(run.patterns)
    pat_a: Counter[tuple[int, ...]] = Counter(
        p for p, s in zip(run.patterns, selected.tolist(), strict=True) if s
    )
    # Count per unique pattern, then weight by how many episodes have it (fast for 100K).
    for pattern, n_before in pat_b.items():
        n_after = pat_a.get(pattern, 0)
        for c in set(pattern):
            prim_b[c] += n_before
            prim_a[c] += n_after
        for t in set(transitions_of(pattern)):
            tr_b[t] += n_before
            tr_a[t] += n_after
    k = run.k
    prims = sorted(set(prim_b) | (set(range(k)) if k else set()))
    trans = sorted(tr_b, key=lambda t: (-tr_b[t], t))
    return Coverage(
        primitives=prims,
        primitive_before=[prim_b.get(c, 0) for c in prims],
        primitive_after=[prim_a.get(c, 0) for c in prims],
        transitions=trans,
        transition_before=[tr_b[t] for t in trans],
        transition_after=[tr_a.get(t, 0) for t in trans],
        patterns_before=sorted(pat_b.items(), key=lambda kv: (-kv[1], kv[0])),
        patterns_after=dict(pat_a),
    )


def _column_values(col: pa.ChunkedArray, name: str) -> list[Any] | None:
    """A column as a JSON-friendly list, or None for columns the table cannot show."""
    t = col.type
    if pa.types.is_boolean(t):
        return [None if v is None else int(v) for v in col.to_pylist()]
    if pa.types.is_integer(t):
        return list(col.to_pylist())
    if pa.types.is_floating(t):
        arr = col.to_numpy(zero_copy_only=False).astype(np.float64)
        out: list[Any] = []
        for v in arr.tolist():
            if math.isnan(v) or math.isinf(v):
                out.append(None)
            else:
                out.append(float(f"{v:.6g}"))
        return out
    if pa.types.is_string(t) or pa.types.is_large_string(t):
        return list(col.to_pylist())
    log.debug("episode table: leaving out column %s of type %s", name, t)
    return None


def episode_table_blob(run: RunData) -> tuple[str, dict[str, Any]]:
    """The per-episode table as gzip+base64 JSON (decoded lazily in the browser).

    Column-oriented: ``{"n": N, "columns": [names], "data": {name: [values]},
    "patterns": [labels]}``; the ``pattern`` column holds indices into ``patterns``.
    Returns the blob and a small summary (rows, raw and compressed bytes).
    """
    names = [c for c in _KNOWN_COLUMNS if c in run.episodes.column_names]
    names += [c for c in run.episodes.column_names if c not in names]
    data: dict[str, list[Any]] = {}
    labels: list[str] = []
    for name in names:
        if name == "pattern":
            continue
        values = _column_values(run.episodes.column(name), name)
        if values is not None:
            data[name] = values
    if run.patterns is not None:
        index: dict[tuple[int, ...], int] = {}
        ids = []
        for p in run.patterns:
            pid = index.get(p)
            if pid is None:
                pid = index[p] = len(index)
            ids.append(pid)
        labels = [pattern_label(p) for p in index]
        data["pattern"] = ids
    columns = [c for c in names if c in data]
    if "pattern" in data and "pattern" not in columns:
        columns.insert(1, "pattern")
    payload = {"n": run.num_episodes, "columns": columns, "data": data, "patterns": labels}
    raw = json.dumps(payload, separators=(",", ":"), allow_nan=False).encode()
    packed = gzip.compress(raw, compresslevel=6, mtime=0)
    blob = base64.b64encode(packed).decode("ascii")
    return blob, {"rows": run.num_episodes, "raw_bytes": len(raw), "gzip_bytes": len(packed)}

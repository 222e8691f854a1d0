"""Per-episode fields of ``meta/episodes`` that name a recording session or time.

LeRobot writes no such field itself, but recordings made over several days often carry
one, added by the recording script or a conversion: a ``session`` or ``session_id``, a
``date``, ``recorded_at``, ``recording_date``, an ``operator``. The session check of
``sieve select`` (``session-blocks``, :mod:`sieve.stages.setup_warnings`) scores each one
against the primitives, so the reader hands them over as episode metadata
(:meth:`sieve.io.lerobot.reader.LeRobotReader.episode_metadata`).

Which columns: a top-level column of the episodes table (v3.0: ``meta/episodes/*/*.parquet``;
v2.x: a key of each line of ``meta/episodes.jsonl``) whose name holds one of
:data:`SESSION_WORDS`; LeRobot's own columns (``episode_index``, ``tasks``, ``length``,
the ``data/``, ``videos/``, ``stats/`` and ``meta/`` columns) never count. Values: a
string, a whole number or a number as it is; a date or a time of day becomes its calendar
date (``2024-05-01T10:32:11`` -> ``2024-05-01``), since a session is a day's recording and
a time to the second names every episode apart; anything else (lists, nulls) is left out
for that episode.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import re
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from sieve.io.lerobot import layout

__all__ = ["SESSION_WORDS", "is_session_field", "read_session_fields", "session_value"]

log = logging.getLogger(__name__)

#: Words in a column name that make it a session field.
SESSION_WORDS = ("session", "date", "day", "recorded", "recording", "operator", "batch")
_SESSION_RE = re.compile("|".join(SESSION_WORDS))
_LEROBOT_COLUMNS = frozenset(
    {"episode_index", "tasks", "length", "dataset_from_index", "dataset_to_index"}
)


def is_session_field(name: str) -> bool:
    """Whether an episodes-table column named ``name`` is a session field."""
    text = str(name)
    if "/" in text or text in _LEROBOT_COLUMNS:
        return False
    return _SESSION_RE.search(text.lower()) is not None


def session_value(value: Any) -> str | int | float | None:
    """One episode's value as the session check compares it (see the module docstring)."""
    if isinstance(value, bool) or value is None:
        return None
    if isinstance(value, dt.datetime):
        return value.date().isoformat()
    if isinstance(value, dt.date):
        return value.isoformat()
    if isinstance(value, str):
        text = value.strip()
        if "T" in text or " " in text:
            try:
                return dt.datetime.fromisoformat(text).date().isoformat()
            except ValueError:
                return text
        return text
    if isinstance(value, int | float):
        return value
    return None


def read_session_fields(root: Path, version: str) -> dict[int, dict[str, Any]]:
    """Episode -> its session fields, for the dataset at ``root`` (empty when it has none).

    Metadata is optional here: an episodes file that cannot be read gives no fields (the
    reader has read the same files already and named any problem)."""
    try:
        if version == layout.CODEBASE_V3:
            return _from_parquet(root / layout.EPISODES_DIR_V3)
        return _from_jsonl(root / layout.EPISODES_JSONL)
    except (OSError, ValueError, TypeError, KeyError) as exc:
        log.debug("no session fields in %s: %s", root, exc)
        return {}


def _from_parquet(ep_dir: Path) -> dict[int, dict[str, Any]]:
    out: dict[int, dict[str, Any]] = {}
    for path in sorted(ep_dir.glob("chunk-*/file-*.parquet")):
        names = [n for n in pq.read_schema(path).names if is_session_field(n)]
        if not names:
            continue
        table = pq.read_table(path, columns=["episode_index", *names])
        episodes = table.column("episode_index").to_pylist()
        columns = {n: table.column(n).to_pylist() for n in names}
        for i, ep in enumerate(episodes):
            row = {n: session_value(columns[n][i]) for n in names}
            out[int(ep)] = {n: v for n, v in row.items() if v is not None}
    return out


def _from_jsonl(path: Path) -> dict[int, dict[str, Any]]:
    out: dict[int, dict[str, Any]] = {}
    if not path.is_file():
        return out
    for line in path.read_text(encoding="utf-8").splitlines():
        if not line.strip():
            continue
        row = json.loads(line)
        if not isinstance(row, dict) or "episode_index" not in row:
            continue
        fields = {str(k): session_value(v) for k, v in row.items() if is_session_field(str(k))}
        out[int(row["episode_index"])] = {k: v for k, v in fields.items() if v is not None}
    return out

"""Write a selection to disk: ``selection.json``, ``episodes.parquet``, ``segments.parquet``.

Every selection method (SIEVE, its ablations, the baselines) writes its output through
:func:`write_selection`, so the files look the same whoever produced them.

Files in the output directory:

- ``selection.json``: ``selected_episodes`` (sorted ints), ``method``, ``budget`` (as given),
  ``budget_episodes``, ``seed``, ``k``, ``k_curve`` ([{k, J, R, score}]), ``config``,
  ``version``, ``dataset`` (``{"path", "fingerprint"}`` or null), ``num_episodes``,
  ``pattern_distribution`` (``{"before": [...], "after": [...]}`` or null), plus any extra
  JSON-able keys the method put in :attr:`MethodResult.info`. The same inputs and seed
  give a byte-identical file: keys are sorted and no wall-clock time is stored in it.
- ``timings.json``: wall-clock seconds per stage (these vary from run to run, so they live
  apart from ``selection.json``; ``selection.json`` names the file under ``timings_file``).
- ``episodes.parquet``: one row per pool episode (the method's ``episodes`` table).
- ``segments.parquet``: one row per segment, when the method produced one.
- ``<name>.parquet`` for each of the method's ``extra_tables``.

Atomicity: every file is first written into a hidden temporary directory inside the
output directory and then moved into place with :func:`os.replace`. The previous run's
``selection.json`` and ``report.html`` are removed before anything is moved and the new
``selection.json`` is moved last, so a ``selection.json`` on disk always belongs to a
complete set of files and never sits beside another run's report; an interrupted run
leaves no ``selection.json`` (and no temporary directory behind, unless the process is
killed outright). ``sieve select`` stages its other files (``skipped.json``) with them
(:func:`stage_dir`, :func:`commit_staged`).
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from sieve._version import __version__
from sieve.errors import ConfigError
from sieve.io.atomic import TEMP_SENTINEL, parse_temp_name, remove_tree
from sieve.io.json_text import dumps_indented
from sieve.io.output_guard import (
    MARKER,
    RESUMABLE,
    Marker,
    claim,
    invalidate,
    make_temp_dir,
    write_marker,
)

if TYPE_CHECKING:
    from sieve.methods.base import MethodResult

__all__ = [
    "EPISODES_FILE",
    "REPORT_FILE",
    "SEGMENTS_FILE",
    "SELECTION_FILE",
    "TIMINGS_FILE",
    "commit_staged",
    "read_selection",
    "stage_dir",
    "task_counts",
    "to_jsonable",
    "write_selection",
]

log = logging.getLogger(__name__)

SELECTION_FILE = "selection.json"
TIMINGS_FILE = "timings.json"
EPISODES_FILE = "episodes.parquet"
SEGMENTS_FILE = "segments.parquet"
#: The run's report (``sieve.report`` writes it): it describes the selection beside it.
REPORT_FILE = "report.html"


def to_jsonable(obj: Any) -> Any:
    """Convert numpy scalars/arrays, tuples, dataclass-like objects and paths to JSON types.

    Non-finite floats become ``None`` (JSON has no NaN/inf).
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        value = float(obj)
        return value if math.isfinite(value) else None
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "biu" or (obj.dtype.kind == "f" and np.isfinite(obj).all()):
            return obj.tolist()  # already JSON types, nested as the array is
        return [to_jsonable(v) for v in obj.tolist()]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, Mapping):
        if type(obj) is dict and set(map(type, obj)) == {str} and _plain(obj.values()):
            return dict(obj)
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        if _plain(obj):
            return list(obj)
        return [to_jsonable(v) for v in obj]
    if hasattr(obj, "__dataclass_fields__"):
        return {f: to_jsonable(getattr(obj, f)) for f in obj.__dataclass_fields__}
    raise TypeError(f"cannot store {type(obj).__name__} in selection.json: {obj!r}")


#: Values that :func:`to_jsonable` returns as they are (floats too, when finite).
_PLAIN = frozenset({str, int, float, bool, type(None)})


def _plain(values: Iterable[Any]) -> bool:
    """Whether every value is a JSON scalar already: ``str``, ``int``, ``bool``, ``None``
    or a finite ``float`` (exact types: numpy's scalars are converted one by one)."""
    values = list(values)
    types = set(map(type, values))
    if not types <= _PLAIN:
        return False
    return float not in types or all(math.isfinite(v) for v in values if type(v) is float)


def _dumps(obj: Any) -> str:
    """``obj`` as indented JSON with sorted keys (the json module's text, written by its C
    encoder: :mod:`sieve.io.json_text`)."""
    return dumps_indented(to_jsonable(obj)) + "\n"


def _check_episodes_table(table: pa.Table, selected: np.ndarray) -> None:
    names = set(table.column_names)
    for column in ("episode_index", "selected"):
        if column not in names:
            raise ConfigError(
                f"the method's episodes table has no {column!r} column "
                f"(columns: {table.column_names}); every method must provide it"
            )
    eps = np.asarray(table.column("episode_index").to_numpy(), dtype=np.int64)
    if eps.size and np.any(np.diff(eps) <= 0):
        raise ConfigError("the method's episodes table must be sorted by unique episode_index")
    flags = np.asarray(table.column("selected").to_numpy(zero_copy_only=False), dtype=bool)
    if not np.array_equal(np.sort(eps[flags]), np.sort(selected)):
        raise ConfigError(
            "the method's episodes table 'selected' column disagrees with its selected episodes"
        )


def write_selection(
    out_dir: str | os.PathLike[str],
    result: MethodResult,
    *,
    method: str,
    budget: float | int,
    seed: int,
    config: Mapping[str, Any],
    dataset: Mapping[str, Any] | str | os.PathLike[str] | None = None,
    timings: Mapping[str, float] | None = None,
    budget_episodes: int | None = None,
    tasks: Mapping[int, str] | None = None,
) -> Path:
    """Write ``result`` into ``out_dir`` atomically and return the ``selection.json`` path.

    ``budget`` is the budget as the user gave it (fraction or count); ``budget_episodes``
    the resolved number of episodes (default: the number selected). ``dataset`` is a dict
    (``path``, ``fingerprint``, ...), a path, or ``None`` when the input was not a dataset.
    ``config`` must be JSON-able (it is stored verbatim, sorted). ``timings`` (stage ->
    seconds) go to ``timings.json``. ``tasks`` (episode -> task text, from the dataset) adds
    a ``task`` column to ``episodes.parquet`` and ``tasks`` (episodes per task before and
    after, see :func:`task_counts`) to ``selection.json``; a task that keeps less than a
    quarter of its proportional share is logged as a warning.
    """
    out = Path(out_dir)
    selected = np.unique(np.asarray(result.selected, dtype=np.int64))
    if selected.size != np.asarray(result.selected).size:
        raise ConfigError("the method selected some episodes more than once")
    _check_episodes_table(result.episodes, selected)
    num_episodes = result.episodes.num_rows
    episodes_table, task_summary = _add_tasks(result, selected, tasks)
    if isinstance(dataset, (str, os.PathLike)):
        dataset = {"path": str(dataset)}

    doc = _selection_doc(result.info)
    doc.update(
        {
            "selected_episodes": selected,
            "method": method,
            "budget": budget,
            "budget_episodes": int(selected.size if budget_episodes is None else budget_episodes),
            "seed": int(seed),
            "config": config,
            "version": __version__,
            "dataset": dataset,
            "num_episodes": int(num_episodes),
            "timings_file": TIMINGS_FILE,
        }
    )
    if task_summary is not None:
        doc["tasks"] = task_summary
    selection_text = _dumps(doc)
    timings_text = _dumps({k: float(v) for k, v in (timings or {}).items()})

    tables = _selection_tables(result, episodes_table)
    final = _write_files(out, tables, timings_text=timings_text, selection_text=selection_text)
    # into a staging folder (sieve select): the move into the run folder is logged instead
    level = logging.DEBUG if parse_temp_name(out.name) is not None else logging.INFO
    log.log(level, "wrote %s (%d of %d episodes selected)", final, selected.size, num_episodes)
    return final


def _add_tasks(
    result: MethodResult, selected: np.ndarray, tasks: Mapping[int, str] | None
) -> tuple[pa.Table, list[dict[str, Any]] | None]:
    """The episodes table (with a ``task`` column when ``tasks`` is given and it has none)
    and the episodes per task before and after (None without ``tasks``). Warns about
    starved tasks."""
    episodes_table = result.episodes
    task_summary = None
    if tasks is not None:
        pool = np.asarray(episodes_table.column("episode_index").to_numpy(), dtype=np.int64)
        names = [tasks.get(e, "") for e in pool.tolist()]
        if "task" not in episodes_table.column_names:
            episodes_table = episodes_table.append_column("task", pa.array(names, pa.string()))
        kept = np.isin(pool, selected)
        task_summary = task_counts(names, kept)
        _warn_starved(episodes_table, kept, result.info, task_summary)
    return episodes_table, task_summary


def _selection_doc(info: Mapping[str, Any]) -> dict[str, Any]:
    """The start of ``selection.json``: defaults for ``k``, ``k_curve`` and
    ``pattern_distribution``, overridden by the method's ``info``."""
    doc: dict[str, Any] = {
        "k": None,
        "k_curve": [],
        "pattern_distribution": None,
    }
    doc.update(to_jsonable(dict(info)))
    return doc


def _selection_tables(result: MethodResult, episodes_table: pa.Table) -> dict[str, pa.Table]:
    """File name -> table of every parquet file of the selection (refuses an extra table
    whose name is reserved or not a plain file name)."""
    tables: dict[str, pa.Table] = {EPISODES_FILE: episodes_table}
    if result.segments is not None:
        tables[SEGMENTS_FILE] = result.segments
    for name, table in result.extra_tables.items():
        file = f"{name}.parquet"
        if file in tables or "/" in name or name.startswith("."):
            raise ConfigError(f"extra table name {name!r} is reserved or not a plain file name")
        tables[file] = table
    return tables


def _write_files(
    out: Path, tables: dict[str, pa.Table], *, timings_text: str, selection_text: str
) -> Path:
    """Write every file into a temporary directory in ``out``, then move them into place
    (:func:`commit_staged`). Returns the path of the new ``selection.json``."""
    claim(out, [*tables, TIMINGS_FILE, SELECTION_FILE])
    tmp = make_temp_dir(out, "sieve")
    try:
        for file, table in tables.items():
            pq.write_table(table, tmp / file, compression="zstd")
        (tmp / TIMINGS_FILE).write_text(timings_text, encoding="utf-8")
        (tmp / SELECTION_FILE).write_text(selection_text, encoding="utf-8")
        return commit_staged(out, tmp)
    finally:
        remove_tree(tmp)


def stage_dir(out: str | os.PathLike[str], command: str = "select") -> Path:
    """A staging folder inside the run folder ``out`` (a SIEVE temporary, swept if the run
    is killed): write a whole run's files into it (:func:`write_selection` accepts it as
    its ``out_dir``), then move them in together with :func:`commit_staged`."""
    tmp = make_temp_dir(out, "sieve")
    try:
        write_marker(tmp, Marker("run", command, []))
    except BaseException:
        remove_tree(tmp)
        raise
    return tmp


def commit_staged(out: str | os.PathLike[str], staged: Path, replaces: Iterable[str] = ()) -> Path:
    """Move the files of one run from ``staged`` into the run folder ``out``.

    First every name is listed in ``out``'s marker (a user's file with one of these names
    is refused before anything changes). Then the files of the previous run are
    invalidated: its ``selection.json``, then its ``report.html``, then the other
    ``replaces`` (the previous run's entries). Then the new files move in, ``selection.json``
    last. So at every instant the folder holds the whole previous run, or no
    ``selection.json`` and no report, or the new files with ``selection.json`` the last to
    appear; a report, written after it, describes the selection beside it. Returns the
    path of the new ``selection.json``.
    """
    out = Path(out)
    names = sorted(
        p.name
        for p in staged.iterdir()
        if p.name not in (MARKER, TEMP_SENTINEL) and parse_temp_name(p.name) is None
    )
    if SELECTION_FILE not in names:
        raise ConfigError(f"{staged} holds no {SELECTION_FILE}: nothing to move into {out}")
    claim(out, names)
    keep = set(RESUMABLE)
    invalidate(out, [SELECTION_FILE, REPORT_FILE, *(n for n in replaces if n not in keep)])
    for name in names:
        if name != SELECTION_FILE:
            os.replace(staged / name, out / name)
    final = out / SELECTION_FILE
    os.replace(staged / SELECTION_FILE, final)
    log.debug("moved %s into %s", ", ".join(names), out)
    return final


def _warn_starved(
    episodes_table: pa.Table,
    kept: np.ndarray,
    info: Mapping[str, Any],
    counted: list[dict[str, Any]],
) -> None:
    """One warning line for the tasks (``counted``: their :func:`task_counts`) or,
    where the run made its own scopes, the scopes, that keep less than a quarter of their
    proportional share. A group whose share is under one episode cannot be starved and is
    not counted."""
    what = "tasks"
    if "scope" in episodes_table.column_names and isinstance(info.get("scopes"), list):
        label = {int(r["scope"]): str(r.get("task", r["scope"])) for r in info["scopes"]}
        scope = episodes_table.column("scope").to_numpy()
        counted = task_counts([label.get(int(s), str(s)) for s in scope], kept)
        what = "task scopes"
    rows = [r for r in counted if r["proportional"] >= 1.0]
    starved = [r for r in rows if r["starved"]]
    if starved:
        shown = ", ".join(
            f"{r['task']!r} ({r['selected']} of {r['episodes']}, share {r['proportional']:.1f})"
            for r in starved[:5]
        )
        more = f" and {len(starved) - 5} more" if len(starved) > 5 else ""
        log.warning(
            "%d of %d %s keep less than a quarter of their proportional share: %s%s"
            " (selection.json lists every task)",
            len(starved),
            len(rows),
            what,
            shown,
            more,
        )


def task_counts(tasks: list[str], selected: np.ndarray) -> list[dict[str, Any]]:
    """Episodes per task before and after a selection.

    ``tasks[i]`` is the task of pool episode i, ``selected[i]`` whether it was kept. Each
    row: ``task``, ``episodes``, ``selected``, ``proportional`` (the task's share of the
    kept episodes if every task kept the same fraction) and ``starved`` (kept less than a
    quarter of that), sorted by task.
    """
    keep = np.asarray(selected, dtype=bool)
    total, kept = len(tasks), int(keep.sum())
    names, task_id = _grouped(tasks)
    counts = np.bincount(task_id, minlength=len(names))
    kept_counts = np.bincount(task_id[keep], minlength=len(names))
    rows = []
    for task, n, k in zip(names, counts.tolist(), kept_counts.tolist(), strict=True):
        proportional = n * kept / total if total else 0.0
        rows.append(
            {
                "task": task,
                "episodes": n,
                "selected": k,
                "proportional": round(proportional, 3),
                "starved": bool(k < proportional / 4),
            }
        )
    return rows


def _grouped(tasks: list[str]) -> tuple[list[str], np.ndarray]:
    """``np.unique(tasks, return_inverse=True)`` of a list of strings: the distinct texts
    sorted and each one's position among them. Numbered by pyarrow's hashing and only the
    distinct texts sorted (1,000,000 episodes of 303,030 tasks: a tenth of the time)."""
    try:
        encoded = pc.dictionary_encode(pa.array(tasks, pa.string()))
    except (pa.ArrowInvalid, pa.ArrowTypeError, UnicodeEncodeError):  # as numpy groups them
        names, ids = np.unique(np.asarray(tasks, dtype=object), return_inverse=True)
        return names.tolist(), ids.reshape(-1)
    distinct = encoded.dictionary.to_pylist()
    order = sorted(range(len(distinct)), key=distinct.__getitem__)
    rank = np.empty(len(distinct), dtype=np.int64)
    rank[order] = np.arange(len(distinct), dtype=np.int64)
    ids = encoded.indices.to_numpy(zero_copy_only=False)
    return [distinct[i] for i in order], rank[ids]


def read_selection(out_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Load ``selection.json`` from ``out_dir`` (or the file path itself)."""
    path = Path(out_dir)
    if path.is_dir():
        path = path / SELECTION_FILE
    if not path.is_file():
        raise ConfigError(f"no selection found at {path}: run `sieve select ... --out DIR` first")
    try:
        data = json.loads(path.read_text(encoding="utf-8-sig"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ConfigError(
            f"{path} is not a valid selection.json ({type(exc).__name__}: {exc}); is it"
            " truncated? Run `sieve select ... --out DIR` again"
        ) from None
    if not isinstance(data, dict):
        raise ConfigError(
            f"{path} is not a selection.json written by `sieve select` (not a JSON object);"
            " run `sieve select ... --out DIR` again"
        )
    return data

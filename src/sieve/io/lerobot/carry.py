"""The files of a LeRobot dataset that ``sieve export`` does not interpret, carried over.

Other tools keep their own files in a LeRobot dataset: GR00T reads ``meta/modality.json``,
some datasets hold per-episode scores or annotations. An export keeps them so that the
subset is usable as it was:

- Files the export writes itself are not carried (``meta/info.json``, the stats, the
  episode and task tables of either format, ``meta/sieve_export.json``), nor the per-frame
  folders ``data/``, ``videos/`` and ``images/`` (or wherever ``info.json``'s
  ``data_path`` and ``video_path`` templates point), nor hidden entries (a name starting
  with ``.``: ``.cache/``, ``.gitattributes``, SIEVE's own marker).
- A JSON Lines file whose every line is an object with an integer ``episode_index``, or a
  parquet table with an integer ``episode_index`` column (SIEVE's own
  ``meta/sieve_labels.parquet``, per-episode scores), is per-episode: it is cut to the kept
  episodes and their ``episode_index`` renumbered (the other fields are left as they are).
  It is listed as ``subset_by_episode``.
- Every other file is copied byte for byte and listed as ``copied_as_is``: SIEVE cannot
  tell what in it refers to episodes, so it may still name the original indices.
- A symlink is followed only to a file inside the dataset (for a Hugging Face snapshot,
  inside its repository folder, whose ``blobs/`` the snapshot links into); a link out of
  the dataset, a linked folder and anything that is not a plain file are not copied and
  are listed as ``not_copied`` with the reason. A name that cannot be a path component
  (:mod:`sieve.io.names`) stops the export.
"""

from __future__ import annotations

import io
import json
import logging
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sieve.io import names
from sieve.io.lerobot import layout
from sieve.io.storage import input_locations, real_path

__all__ = ["CarriedFiles", "carry_files", "subset_jsonl", "subset_parquet"]

logger = logging.getLogger(__name__)

#: files under ``meta/`` that the export writes itself (for either format)
_WRITTEN_META = {
    layout.INFO_PATH,
    layout.STATS_PATH,
    layout.EPISODES_JSONL,
    layout.TASKS_JSONL,
    layout.EPISODES_STATS_JSONL,
    layout.TASKS_PARQUET,
    layout.SIEVE_EXPORT_PATH,
}
#: folders whose content the export writes itself (or does not export: ``images/``)
_WRITTEN_DIRS = {"data", "videos", "images", layout.EPISODES_DIR_V3}


@dataclass
class CarriedFiles:
    """What :func:`carry_files` did, by relative path."""

    copied_as_is: list[str] = field(default_factory=list)
    subset_by_episode: list[str] = field(default_factory=list)
    #: ``{"path", "reason"}`` for each entry left out
    not_copied: list[dict[str, str]] = field(default_factory=list)

    def as_json(self) -> dict[str, Any]:
        return {
            "copied_as_is": self.copied_as_is,
            "subset_by_episode": self.subset_by_episode,
            "not_copied": self.not_copied,
        }


def _template_dirs(info: Mapping[str, Any]) -> set[str]:
    """The first folder of the data and video path templates (``data``, ``videos``, ...)."""
    out = set()
    for key in ("data_path", "video_path"):
        template = info.get(key)
        if isinstance(template, str) and "/" in template:
            head = template.split("/", 1)[0]
            if "{" not in head:
                out.add(head)
    return out


def _entries(root: Path, skip_dirs: set[str]) -> Iterator[tuple[str, os.DirEntry[str]]]:
    """(relative path, entry) of everything under ``root`` that may be carried, depth first,
    in name order; linked folders are yielded, not entered."""
    stack = [""]
    while stack:
        rel_dir = stack.pop()
        with os.scandir(root / rel_dir if rel_dir else root) as it:
            entries = sorted(it, key=lambda e: e.name)
        subdirs = []
        for entry in entries:
            if entry.name.startswith("."):
                continue
            rel = f"{rel_dir}/{entry.name}" if rel_dir else entry.name
            names.check_component(entry.name, "the file name", root / rel_dir)
            if rel in skip_dirs or rel in _WRITTEN_META:
                continue
            if entry.is_dir(follow_symlinks=False):
                subdirs.append(rel)
            else:
                yield rel, entry
        stack.extend(reversed(subdirs))


def _inside(target: Path, places: list[Path]) -> bool:
    return any(target == p or p in target.parents for p in places)


def subset_jsonl(content: bytes, renumber: dict[int, int]) -> bytes | None:
    """``content`` cut to the lines whose ``episode_index`` is in ``renumber``, renumbered;
    None when it is not JSON Lines with an integer ``episode_index`` on every line."""
    try:
        lines = content.decode("utf-8").splitlines()
    except UnicodeDecodeError:
        return None
    out = []
    rows = 0
    for line in lines:
        if not line.strip():
            continue
        rows += 1
        try:
            row = json.loads(line)
        except (ValueError, RecursionError):
            return None
        index = row.get("episode_index") if isinstance(row, dict) else None
        if not isinstance(index, int) or isinstance(index, bool):
            return None
        if index in renumber:
            row["episode_index"] = renumber[index]
            out.append(json.dumps(row) + "\n")
    return "".join(out).encode() if rows else None


def subset_parquet(content: bytes, renumber: dict[int, int]) -> bytes | None:
    """``content`` (a parquet file) cut to the rows whose ``episode_index`` is in
    ``renumber``, renumbered; None when it is not parquet with an integer ``episode_index``
    column without missing values."""
    try:
        table = pq.read_table(pa.BufferReader(content))
    except (pa.ArrowException, OSError, ValueError):
        return None
    if "episode_index" not in table.column_names:
        return None
    column = table.column("episode_index")
    if not pa.types.is_integer(column.type) or column.null_count:
        return None
    old = column.to_numpy().astype(np.int64)
    keep = np.flatnonzero(np.isin(old, np.fromiter(renumber, np.int64, len(renumber))))
    new = np.array([renumber[int(e)] for e in old[keep]], dtype=np.int64)
    table = table.take(pa.array(keep))
    position = table.column_names.index("episode_index")
    table = table.set_column(position, table.field(position), pa.array(new, column.type))
    sink = io.BytesIO()
    pq.write_table(table, sink)
    return sink.getvalue()


def carry_files(root: Path, info: Mapping[str, Any], kept: list[int], writer: Any) -> CarriedFiles:
    """Hand every file of the dataset at ``root`` that the export does not write to
    ``writer`` (its ``copy_file`` / ``add_meta_file``); ``kept[new] = original`` episode."""
    result = CarriedFiles()
    places = [loc.path for loc in input_locations(root, walk=False) if loc.is_dir]
    renumber = {old: new for new, old in enumerate(kept)}
    for rel, entry in _entries(root, _WRITTEN_DIRS | _template_dirs(info)):
        source = Path(entry.path)
        if entry.is_symlink():
            target = real_path(source)
            if target.is_dir():
                result.not_copied.append({"path": rel, "reason": "a linked folder"})
                continue
            if not _inside(target, places):
                result.not_copied.append({"path": rel, "reason": "a link out of the dataset"})
                continue
            source = target
        if not source.is_file():
            result.not_copied.append({"path": rel, "reason": "not a plain file"})
            continue
        subset = None
        if rel.endswith(".jsonl"):
            subset = subset_jsonl(source.read_bytes(), renumber)
        elif rel.endswith(".parquet"):
            subset = subset_parquet(source.read_bytes(), renumber)
        if subset is not None:
            writer.add_meta_file(rel, subset)
            result.subset_by_episode.append(rel)
        else:
            writer.copy_file(rel, source)
            result.copied_as_is.append(rel)
    for item in result.not_copied:
        logger.warning("not copying %s from %s: %s", item["path"], root, item["reason"])
    return result

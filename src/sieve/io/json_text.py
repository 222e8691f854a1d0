"""Indented, key-sorted JSON text at the speed of the C encoder.

``json.dumps(obj, sort_keys=True, indent=2)`` runs the json module's pure-Python encoder
(its C encoder serves only ``indent=None``). A ``selection.json`` at 1,000,000 episodes
holds 500,000 selected episode ids and about 300,000 per-task rows, and that encoder took
most of the time spent writing the run. :func:`dumps_indented` writes the same text, byte
for byte, with the C encoder doing the work: a list or mapping whose items are all
scalars is encoded in one call, with the separator between items set to the comma, the
newline and the indentation that ``indent`` would have put there (the C encoder puts the
separator only between items, so the text between the brackets is exactly the indented
one). Containers of containers are walked here, one level at a time.
"""

from __future__ import annotations

import functools
import json
from typing import Any

__all__ = ["dumps_indented"]

#: The exact types the C encoder writes as scalars (subclasses such as numpy's take the
#: walk below, which hands them to the json module as it would have).
_SCALARS = frozenset({str, int, float, bool, type(None)})

_INDENT = 2


def dumps_indented(obj: Any) -> str:
    """``json.dumps(obj, sort_keys=True, indent=2, allow_nan=False)``, the same text.

    The keys of every mapping must be strings (as :func:`json.dumps` with ``sort_keys``
    needs them comparable; SIEVE's documents are made JSON-able first)."""
    return _encode(obj, 0)


@functools.cache
def _flat(level: int) -> json.JSONEncoder:
    """The C encoder writing one container at ``level`` with the items indented."""
    return json.JSONEncoder(
        sort_keys=True,
        allow_nan=False,
        separators=(",\n" + " " * (_INDENT * (level + 1)), ": "),
    )


def _encode(obj: Any, level: int) -> str:
    if isinstance(obj, dict):
        if not obj:
            return "{}"
        inner = " " * (_INDENT * (level + 1))
        if set(map(type, obj.values())) <= _SCALARS:
            text = _flat(level).encode(obj)
        else:
            parts = [
                f"{json.dumps(key)}: {_encode(value, level + 1)}"
                for key, value in sorted(obj.items())
            ]
            text = "{" + (",\n" + inner).join(parts) + "}"
        return "{\n" + inner + text[1:-1] + "\n" + " " * (_INDENT * level) + "}"
    if isinstance(obj, list | tuple):
        if not obj:
            return "[]"
        inner = " " * (_INDENT * (level + 1))
        if set(map(type, obj)) <= _SCALARS:
            text = _flat(level).encode(list(obj))
        elif (columns := _columns(obj)) is not None:
            text = "[" + (",\n" + inner).join(_encode_records(columns, level + 1)) + "]"
        else:
            text = "[" + (",\n" + inner).join(_encode(v, level + 1) for v in obj) + "]"
        return "[\n" + inner + text[1:-1] + "\n" + " " * (_INDENT * level) + "]"
    return json.dumps(obj, allow_nan=False)


def _columns(rows: list[Any] | tuple[Any, ...]) -> list[tuple[str, list[Any]]] | None:
    """``(key, values)`` per key, sorted, when ``rows`` are mappings with the same keys and
    scalar values only (a table: the per-task rows of ``selection.json``); else None."""
    first = rows[0]
    if not isinstance(first, dict) or not first or set(map(type, rows)) != {dict}:
        return None
    if set(map(len, rows)) != {len(first)}:
        return None
    columns = []
    for key in sorted(first):
        try:
            values = [r[key] for r in rows]
        except KeyError:  # the same number of keys, not the same keys
            return None
        if not set(map(type, values)) <= _SCALARS:
            return None
        columns.append((key, values))
    return columns


#: Each item of a list alone: nothing the encoder writes holds a raw newline (strings
#: escape it), so splitting on one separates the items.
_COLUMN = json.JSONEncoder(allow_nan=False, separators=("\n", ": "))


def _encode_records(columns: list[tuple[str, list[Any]]], level: int) -> list[str]:
    """The text of each row of a table (see :func:`_columns`) at ``level``: a column at a
    time through the C encoder, then each row filled into one template."""
    inner = " " * (_INDENT * (level + 1))
    template = (
        "{\n"
        + ",\n".join(inner + json.dumps(key).replace("%", "%%") + ": %s" for key, _ in columns)
        + "\n"
        + " " * (_INDENT * level)
        + "}"
    )
    cells = [_COLUMN.encode(values)[1:-1].split("\n") for _, values in columns]
    return [template % row for row in zip(*cells, strict=True)]

"""What the benchmark scripts share: printing their table and writing it to ``--out``
whole or not at all."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def write_out(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename, so a killed run
    never leaves half a table."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def emit(lines: list[str], out: Path | None) -> None:
    """Print the table ``lines`` and, when ``out`` is given, write them there too."""
    text = "\n".join(lines) + "\n"
    print(text)
    if out is not None:
        write_out(out, text)


def print_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    """Print a markdown table: the header, its rule, then one line per row."""
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for r in rows:
        print("| " + " | ".join(str(c) for c in r) + " |")

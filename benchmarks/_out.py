"""What the benchmark scripts share: printing their table and writing it to ``--out``
whole or not at all (the functions live in :mod:`sieve.bench.tables`, which the
scripts under ``research/`` use too)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from sieve.bench.tables import emit_lines as emit
from sieve.bench.tables import markdown_table

__all__ = ["emit", "print_table"]


def print_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    """Print a markdown table: the header, its rule, then one line per row."""
    print(markdown_table(header, rows))

"""Helpers of the safety tests: tree digests and one-line error checks."""

from __future__ import annotations

import hashlib
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

# SIEVE's temporaries (see sieve.io.output_guard): what a finished or rerun command must not leave.
TEMP_NAME = re.compile(r"^\..+\.(tmp|old)-\d+|^\.sieve-tmp-|\.tmp$")


def tree_digest(root: Path) -> dict[str, str]:
    """Every file and directory under ``root``: relative path -> content hash and mode."""
    out: dict[str, str] = {}
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root).as_posix()
        mode = oct(path.stat().st_mode & 0o7777)
        if path.is_file():
            out[rel] = hashlib.sha256(path.read_bytes()).hexdigest()[:16] + " " + mode
        else:
            out[rel] = "dir " + mode
    return out


def leftovers(*dirs: Path) -> list[str]:
    """SIEVE temporaries found anywhere under ``dirs``."""
    found = []
    for d in dirs:
        if not d.exists():
            continue
        for path in d.rglob("*"):
            if TEMP_NAME.search(path.name):
                found.append(str(path))
    return found


def error_lines(stderr: str, command: str) -> list[str]:
    """Lines of ``stderr`` that are the CLI's error message for ``command``."""
    return [line for line in stderr.splitlines() if line.startswith(f"sieve {command}: error:")]


def one_error(capsys: Any, command: str) -> str:
    """The one error line ``command`` printed since the last read of ``capsys`` (asserted to
    be exactly one, with no traceback)."""
    err = capsys.readouterr().err
    lines = error_lines(err, command)
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def edit_vector_column(path: Path, column: str, edit: Callable[[np.ndarray], np.ndarray]) -> None:
    """Rewrite one fixed-size vector column of a parquet file: ``edit`` maps its flat
    float32 values to new ones (a NaN, noise, ...); everything else is kept."""
    table = pq.read_table(path)
    values = table.column(column).combine_chunks()
    flat = np.asarray(values.flatten().to_numpy(), dtype=np.float32).copy()
    new = pa.FixedSizeListArray.from_arrays(pa.array(edit(flat)), len(flat) // len(values))
    pq.write_table(table.set_column(table.column_names.index(column), column, new), path)

"""The shape of the code that reviews keep: no function in ``src/`` longer than 80 lines."""

from __future__ import annotations

import ast
from pathlib import Path

import sieve

ROOT = Path(sieve.__file__).parent
MAX_LINES = 80


def _long_functions(root: Path, limit: int) -> list[str]:
    found = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = (node.end_lineno or node.lineno) - node.lineno + 1
                if length > limit:
                    found.append(f"{path.relative_to(root)}:{node.lineno} {node.name} ({length})")
    return found


def test_no_function_is_longer_than_80_lines() -> None:
    assert _long_functions(ROOT, MAX_LINES) == []


def test_a_long_function_would_be_found(tmp_path: Path) -> None:
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES))
    (tmp_path / "mod.py").write_text(f"def too_long():\n{body}\n")
    assert _long_functions(tmp_path, MAX_LINES) == [f"mod.py:1 too_long ({MAX_LINES + 1})"]

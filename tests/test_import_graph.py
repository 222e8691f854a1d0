"""No import circle among SIEVE's modules, counting the imports inside functions too (a
lazy import hides a circle from the import system, not from the design), and every module
imports on its own in a fresh interpreter (a circle through a package's ``__init__``
shows only then)."""

from __future__ import annotations

import ast
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import sieve

ROOT = Path(sieve.__file__).parent


def _modules() -> dict[str, Path]:
    out = {}
    for path in ROOT.rglob("*.py"):
        parts = ["sieve", *path.relative_to(ROOT).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                name = node.module or ""
                if node.level:
                    base = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
                    base = base[: len(base) - node.level + 1]
                    name = ".".join([*base, *([node.module] if node.module else [])])
                subs = [f"{name}.{a.name}" for a in node.names if f"{name}.{a.name}" in mods]
                targets = subs or [name]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            graph[mod] |= {t for t in targets if t in mods and t != mod}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    state: dict[str, int] = {}
    found: list[list[str]] = []

    def visit(node: str, stack: list[str]) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                found.append([*stack[stack.index(nxt) :], nxt])
            elif not state.get(nxt):
                visit(nxt, stack)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if not state.get(node):
            visit(node, [])
    return found


def test_no_import_circle() -> None:
    mods = _modules()
    assert "sieve.pipeline.run" in mods
    assert "sieve.stages.allocation" in _graph(mods)["sieve.pipeline.run"]  # the graph is real
    assert _cycles(_graph(mods)) == []


def test_a_circle_would_be_found() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]


def test_a_function_level_import_is_an_edge() -> None:
    graph = _graph(_modules())
    # sieve.io.lerobot.export opens a dataset path with sieve.io.dispatch, inside a function
    assert "sieve.io.dispatch" in graph["sieve.io.lerobot.export"]


# modules that need an optional dependency this environment may not have
_OPTIONAL = {
    "sieve.stages._allocation_numba": "numba",
    "sieve.stages._quality_numba": "numba",
}


def _imports_alone(module: str) -> tuple[str, str]:
    proc = subprocess.run(
        [sys.executable, "-c", f"import {module}"], capture_output=True, text=True, check=False
    )
    if proc.returncode == 0:
        return module, ""
    lines = proc.stderr.strip().splitlines()
    return module, lines[-1] if lines else f"exit {proc.returncode}"


def test_every_module_imports_alone_in_a_fresh_interpreter() -> None:
    import importlib.util

    mods = sorted(
        m
        for m in _modules()
        if m != "sieve.__main__"  # runs the program
        and not (m in _OPTIONAL and importlib.util.find_spec(_OPTIONAL[m]) is None)
    )
    with ThreadPoolExecutor(max_workers=4) as pool:
        failures = [f"{m}: {err}" for m, err in pool.map(_imports_alone, mods) if err]
    assert failures == []


# what a paper stage may import: other stages, the errors, optional dependencies, the
# thread count (a leaf on threadpoolctl), the reader protocol and the atomic write (a
# leaf on the standard library); never the pipeline, the CLI or a concrete reader
_STAGE_MAY_IMPORT = (
    "sieve.stages",
    "sieve.errors",
    "sieve._deps",
    "sieve._threads",
    "sieve.io.protocol",
    "sieve.io.atomic",
)


def _stage_violations(graph: dict[str, set[str]]) -> list[str]:
    return sorted(
        f"{mod} imports {target}"
        for mod, targets in graph.items()
        if mod.startswith("sieve.stages")
        for target in targets
        if not target.startswith(_STAGE_MAY_IMPORT)
    )


def test_stages_import_no_pipeline_cli_or_concrete_reader() -> None:
    graph = _graph(_modules())
    assert "sieve.stages.criterion" in graph["sieve.stages.primitives"]  # the graph is real
    assert _stage_violations(graph) == []


def test_a_stage_importing_the_pipeline_would_be_found() -> None:
    graph = {"sieve.stages.patterns": {"sieve.pipeline.run", "sieve.errors"}}
    assert _stage_violations(graph) == ["sieve.stages.patterns imports sieve.pipeline.run"]

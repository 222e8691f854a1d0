"""0.2's import paths still work in 0.3, as the very same modules, with a DeprecationWarning."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

import sieve
from sieve import _old_paths


@pytest.mark.parametrize("old", sorted(_old_paths.MOVED))
def test_every_old_path_names_an_existing_module(old: str) -> None:
    importlib.import_module(_old_paths.MOVED[old])


def test_old_paths_are_the_same_module_objects() -> None:
    # a fresh interpreter: the old names must not be cached by another test's import
    code = (
        "import warnings\n"
        "with warnings.catch_warnings(record=True) as caught:\n"
        "    warnings.simplefilter('always')\n"
        "    import sieve.primitives as old\n"
        "    from sieve.lerobot.writer import LeRobotV3Writer\n"
        "    from sieve import plus\n"
        "import sieve.stages.primitives as new\n"
        "import sieve.io.lerobot.writer as writer\n"
        "import sieve.stages.scoped_allocation as scoped\n"
        "assert old is new, (old, new)\n"
        "assert LeRobotV3Writer is writer.LeRobotV3Writer\n"
        "assert plus is scoped\n"
        "assert new.__name__ == 'sieve.stages.primitives'\n"
        "messages = [str(w.message) for w in caught if w.category is DeprecationWarning]\n"
        "print('\\n'.join(messages))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert "sieve.primitives moved to sieve.stages.primitives in 0.3" in out
    assert "sieve.lerobot.writer moved to sieve.io.lerobot.writer" in out
    assert "sieve.plus moved to sieve.stages.scoped_allocation" in out


def test_new_path_maps_children_of_moved_packages() -> None:
    assert _old_paths.new_path("sieve.lerobot.writer") == "sieve.io.lerobot.writer"
    assert _old_paths.new_path("sieve.rlds") == "sieve.io.rlds"
    assert _old_paths.new_path("sieve.io.lerobot.writer") is None
    assert _old_paths.new_path("sieve.stages.primitives") is None
    assert _old_paths.new_path("sieve.features") is None  # still the package's name


def test_the_features_package_keeps_its_public_name() -> None:
    from sieve.features import SegmentFeatures
    from sieve.features.table import SegmentFeatures as moved

    assert SegmentFeatures is moved is sieve.SegmentFeatures


def test_an_unknown_name_is_still_an_import_error() -> None:
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("sieve.no_such_module")


def test_the_deprecation_shims_live_only_in_old_paths() -> None:
    """No module but ``_old_paths`` (and ``sieve/__init__``, which installs it) reaches for
    it, and no module but ``sieve/__init__`` (its lazy public names) has a module-level
    ``__getattr__``: a moved name is resolved by the finder, not by the module it left."""
    import ast
    from pathlib import Path

    root = Path(sieve.__file__).parent
    importers, getattrs = [], []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (
                node.module == "sieve._old_paths"
                or (node.module == "sieve" and any(a.name == "_old_paths" for a in node.names))
            ):
                importers.append(rel)
        getattrs += [
            rel for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "__getattr__"
        ]
    assert importers == ["__init__.py"]
    assert getattrs == ["__init__.py"]


def test_a_moved_name_warns_at_the_caller_and_its_module_loads_as_before() -> None:
    import inspect

    import sieve.io.lerobot
    import sieve.io.lerobot.reader

    with pytest.warns(DeprecationWarning, match="open_dataset moved") as caught:
        _ = sieve.io.lerobot.reader.open_dataset
    assert caught[0].filename == __file__
    # the module's own loader still answers for its source and its package path
    assert "def open_lerobot" in inspect.getsource(sieve.io.lerobot.reader)
    assert sieve.io.lerobot.__spec__.submodule_search_locations
    assert "__getattr__" in vars(sieve.io.lerobot.reader)

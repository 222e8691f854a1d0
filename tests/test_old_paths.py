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

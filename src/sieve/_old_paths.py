"""Import paths that moved in 0.3, still importable until 0.4 with a DeprecationWarning.

0.3 grouped the modules by role (``stages/``, ``io/``, ``features/``, ``pipeline/``; see
docs/ARCHITECTURE.md). An old path such as ``sieve.primitives`` or ``sieve.lerobot.writer``
is resolved by a finder on ``sys.meta_path`` to the module at its new path: the very same
module object, so classes, monkeypatching and ``isinstance`` behave as before. The finder
answers only for the names in :data:`MOVED` and below them, and is installed by
``import sieve``.

A name that moved out of a module that stayed (:data:`MOVED_ATTRIBUTES`) is found the same
way: when such a module is imported, the finder lets the other finders locate it and, once
it has run, gives it a module ``__getattr__`` that resolves the old name with a warning. The
modules themselves hold no deprecation code.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
import warnings
from collections.abc import Sequence
from typing import Any

# old module or package -> its new path
MOVED: dict[str, str] = {
    "sieve.gripper": "sieve.stages.gripper",
    "sieve.segmentation": "sieve.stages.segmentation",
    "sieve.reduction": "sieve.stages.reduction",
    "sieve.kmeans": "sieve.stages.kmeans",
    "sieve.criterion": "sieve.stages.criterion",
    "sieve.primitives": "sieve.stages.primitives",
    "sieve.patterns": "sieve.stages.patterns",
    "sieve.allocation": "sieve.stages.allocation",
    "sieve._allocation_numba": "sieve.stages._allocation_numba",
    "sieve.within_bucket": "sieve.stages.within_bucket",
    "sieve.coverage": "sieve.stages.coverage",
    "sieve.quality": "sieve.stages.episode_quality",
    "sieve.task_scopes": "sieve.stages.task_scopes",
    "sieve.plus": "sieve.stages.scoped_allocation",
    "sieve.feature_stream": "sieve.features.stream",
    "sieve.reader_protocol": "sieve.io.protocol",
    "sieve.readers": "sieve.io.dispatch",
    "sieve.storage": "sieve.io.storage",
    "sieve.outputs": "sieve.io.output_guard",
    "sieve.atomic": "sieve.io.atomic",
    "sieve.inputs": "sieve.io.input_checks",
    "sieve.hub": "sieve.io.hub",
    "sieve.datasets": "sieve.io.embedded",
    "sieve.results": "sieve.io.selection_files",
    "sieve.selection": "sieve.pipeline.run",
    "sieve.selection_config": "sieve.pipeline.config",
    "sieve.variants": "sieve.pipeline.variants",
    "sieve.memory": "sieve.pipeline.memory",
    "sieve.lerobot": "sieve.io.lerobot",
    "sieve.rlds": "sieve.io.rlds",
}


# (old module, name) -> the module the name lives in now
MOVED_ATTRIBUTES: dict[tuple[str, str], str] = {
    ("sieve.io.lerobot", "open_dataset"): "sieve.io.dispatch",
    ("sieve.io.lerobot.reader", "open_dataset"): "sieve.io.dispatch",
}


def moved_attribute(module: str, name: str) -> Any:
    """``module.name`` where the name moved in 0.3, found with a DeprecationWarning (the
    module's ``__getattr__`` from :func:`_give_moved_attributes` calls this).
    ``open_dataset`` moved to :mod:`sieve.io.dispatch`: it opens RLDS too, which builds on
    the LeRobot reader, so it cannot live beside that reader without an import circle."""
    target = MOVED_ATTRIBUTES.get((module, name))
    if target is None:
        raise AttributeError(f"module {module!r} has no attribute {name!r}")
    warnings.warn(
        f"{module}.{name} moved to {target}.{name} (also sieve.{name}); the old name goes in 0.4",
        DeprecationWarning,
        stacklevel=3,
    )
    return getattr(importlib.import_module(target), name)


def new_path(name: str) -> str | None:
    """The module path that replaced ``name``, or None when ``name`` did not move."""
    if name in MOVED:
        return MOVED[name]
    head, dot, _ = name.rpartition(".")
    while dot:
        if head in MOVED:
            return f"{MOVED[head]}.{name[len(head) + 1 :]}"
        head, dot, _ = head.rpartition(".")
    return None


class _Alias(importlib.abc.Loader):
    """Loads an old name as the module at its new path (same object, under both names)."""

    def __init__(self, target: str) -> None:
        self.target = target

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        return types.ModuleType(spec.name)  # a placeholder, replaced in exec_module

    def exec_module(self, module: types.ModuleType) -> None:
        sys.modules[module.__name__] = importlib.import_module(self.target)


def _attribute_hosts() -> frozenset[str]:
    """The modules some of whose names moved elsewhere."""
    return frozenset(module for module, _ in MOVED_ATTRIBUTES)


def _give_moved_attributes(module: types.ModuleType) -> None:
    """A module ``__getattr__`` (PEP 562) on ``module`` that finds its moved names."""
    name = module.__name__

    def __getattr__(attribute: str) -> Any:
        return moved_attribute(name, attribute)

    module.__getattr__ = __getattr__  # type: ignore[method-assign]


class _ThenMovedAttributes(importlib.abc.Loader):
    """The module's own loader, and then :func:`_give_moved_attributes`; everything else
    (``is_package``, ``get_source``, resources ...) is the own loader's."""

    def __init__(self, loader: importlib.abc.Loader) -> None:
        self.loader = loader

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType | None:
        return self.loader.create_module(spec)

    def exec_module(self, module: types.ModuleType) -> None:
        self.loader.exec_module(module)
        _give_moved_attributes(module)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.loader, name)


class _OldPathFinder(importlib.abc.MetaPathFinder):
    def find_spec(
        self,
        fullname: str,
        path: Sequence[str] | None,
        target: types.ModuleType | None = None,
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname in _attribute_hosts():
            return self._host_spec(fullname, path, target)
        new = new_path(fullname)
        if new is None:
            return None
        warnings.warn(
            f"{fullname} moved to {new} in 0.3; the old path goes in 0.4",
            DeprecationWarning,
            stacklevel=2,
        )
        return importlib.machinery.ModuleSpec(fullname, _Alias(new))

    def _host_spec(
        self, fullname: str, path: Sequence[str] | None, target: types.ModuleType | None
    ) -> importlib.machinery.ModuleSpec | None:
        """The spec the other finders give ``fullname``, its loader wrapped."""
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(fullname, path, target)
            if spec is not None:
                if spec.loader is not None:
                    spec.loader = _ThenMovedAttributes(spec.loader)
                return spec
        return None


def install() -> None:
    """Put the finder first on ``sys.meta_path`` (once): an old subpackage's children must
    not be found again, as new modules, through the new package's ``__path__``. ``import
    sieve`` runs this before any module of :data:`MOVED_ATTRIBUTES` can be imported."""
    if not any(isinstance(f, _OldPathFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _OldPathFinder())

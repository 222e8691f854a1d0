"""Optional dependencies: import them lazily with one clear message when missing."""

from __future__ import annotations

import importlib
from types import ModuleType

from sieve.errors import MissingDependencyError

__all__ = ["require"]


def require(module: str, *, extra: str, purpose: str) -> ModuleType:
    """Import ``module`` or raise :class:`MissingDependencyError` naming the extra.

    >>> np = require("numpy", extra="core", purpose="arrays")
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingDependencyError(
            f"{module} is required for {purpose}: pip install 'sieve-vla[{extra}]'"
            f" (import failed: {exc})"
        ) from exc

"""Process-wide memory settings for the selection's large array passes.

numpy asks the kernel to back every array of 4 MB or more with transparent huge pages
(``madvise(MADV_HUGEPAGE)``). On many virtual machines that advice is slow: when the host
backs guest memory lazily (memory ballooning with free-page reporting, as in Firecracker
micro-VMs), each new 2 MB page makes the host fault in all of its 4 KB pages at once, so a
freshly allocated array costs several milliseconds per megabyte the first time it is
touched. The selection allocates and frees arrays of tens of megabytes at every stage, and
on this project's development VM the advice cost seconds per run (``docs/scale.md``:
ranking within buckets at 10,000 episodes took 2.4 s with it and 0.17 s without).

:func:`without_huge_page_advice` switches the advice off for the duration of a selection and
restores it afterwards. A user who set numpy's own switch, the environment variable
``NUMPY_MADVISE_HUGEPAGE``, keeps their choice: nothing is changed then.

:func:`release_free_memory` hands memory that has been freed back to the operating system.
Both allocators a selection uses keep freed memory for reuse: glibc's malloc (numpy's
arrays below its mmap threshold, which grows to 32 MB after the first large frees) and
Arrow's memory pool (the decoded columns). Neither reuses the other's, and a stage's
arrays rarely have the sizes of the last stage's, so without it the memory held after a
stage is what it used at its peak. At 1M episodes the encoder's blocks were 2 GB of such
memory, held through every later stage. It is called between stages and between the
encoder's passes.
"""

from __future__ import annotations

import ctypes
import functools
import logging
import os
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["HUGE_PAGE_ENV", "release_free_memory", "without_huge_page_advice"]

logger = logging.getLogger(__name__)

#: numpy's environment switch for the advice; when set, the user's value is kept.
HUGE_PAGE_ENV = "NUMPY_MADVISE_HUGEPAGE"


def _setter() -> Callable[[bool], bool] | None:
    """numpy's ``_set_madvise_hugepage`` (returns the previous value), if this numpy has it."""
    try:
        from numpy._core import multiarray  # numpy >= 2
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core import multiarray  # type: ignore[no-redef]
    setter = getattr(multiarray, "_set_madvise_hugepage", None)
    return setter if callable(setter) else None


@contextmanager
def without_huge_page_advice() -> Iterator[bool]:
    """Turn numpy's huge-page advice off inside the block; yields whether it changed
    anything (False when ``NUMPY_MADVISE_HUGEPAGE`` is set or numpy lacks the switch)."""
    setter = None if os.environ.get(HUGE_PAGE_ENV) is not None else _setter()
    if setter is None:
        yield False
        return
    before = bool(setter(False))
    try:
        yield before
    finally:
        setter(before)


@functools.cache
def _malloc_trim() -> Any:
    """glibc's ``malloc_trim`` where the C library has it (Linux with glibc), else None."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        trim = ctypes.CDLL(None).malloc_trim
    except (AttributeError, OSError):  # pragma: no cover - musl and other C libraries
        return None
    trim.argtypes = [ctypes.c_size_t]
    trim.restype = ctypes.c_int
    return trim


def release_free_memory() -> None:
    """Give freed memory back to the operating system (see the module docstring): glibc's
    free lists (``malloc_trim``) and Arrow's pool (``release_unused``). Values are not
    touched; where neither is available this does nothing."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)
    pyarrow = sys.modules.get("pyarrow")
    if pyarrow is not None:
        pyarrow.default_memory_pool().release_unused()

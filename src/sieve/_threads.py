"""How many threads a stage may use for numpy work it splits itself.

Numeric libraries take their thread count from the environment (``OMP_NUM_THREADS``,
``OPENBLAS_NUM_THREADS``) or from :func:`threadpoolctl.threadpool_limits`; a stage that
runs independent pieces in its own threads (numpy releases the GIL inside its loops)
follows the same limit, so a user who asked for one thread gets one.
"""

from __future__ import annotations

import os

__all__ = ["numeric_threads"]


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - platforms without affinity
        return os.cpu_count() or 1


def numeric_threads() -> int:
    """The BLAS's current thread limit, at most the cores this process may use (at
    least 1). Without a BLAS that threadpoolctl can see: the cores."""
    from threadpoolctl import threadpool_info

    limits = [int(lib.get("num_threads") or 0) for lib in threadpool_info()]
    limits = [n for n in limits if n > 0]
    cores = _cores()
    return max(1, min([cores, *limits]))

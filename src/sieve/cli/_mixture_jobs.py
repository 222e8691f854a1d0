"""The datasets of a mixture selected in worker processes (``sieve select --jobs N``).

With the proportional split every dataset is selected as a run of its own with its own
count (:mod:`sieve.cli._mixture`): no run depends on another. ``--jobs N`` runs up to N of
them at once, each in a worker process of its own (spawned: a fresh interpreter that
shares nothing with the others but the arguments it is handed). Each run writes its
folder exactly as it would alone, so the selections are the same byte for byte; the
runs' printed summaries come back to the parent, which prints them in the datasets' order.
What changes is the time (the runs share the machine's cores) and the memory (up to N
runs' peaks at once). Progress bars are off in the workers (several would overwrite one
another); their log lines reach stderr as they happen.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import io
import multiprocessing
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor

__all__ = ["run_in_workers"]


def _start_worker(verbose: int) -> None:
    from sieve.cli._term import configure_logging

    configure_logging(verbose)


def _run_captured(
    run_one: Callable[[argparse.Namespace], int], sub: argparse.Namespace
) -> tuple[int, str]:
    """``run_one(sub)`` in a worker: its exit code and what it printed."""
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = run_one(sub)
    return code, printed.getvalue()


def run_in_workers(
    run_one: Callable[[argparse.Namespace], int],
    subs: Sequence[argparse.Namespace],
    jobs: int,
    verbose: int,
) -> Iterator[tuple[int, str]]:
    """``(exit code, printed output)`` of ``run_one`` on every one of ``subs``, in their
    order, up to ``jobs`` running at once in spawned worker processes. An error a run
    raises is raised here, once the runs before it are given, and the runs not started
    yet are dropped."""
    quiet = []
    for sub in subs:
        sub = copy.copy(sub)
        sub.no_progress = True
        quiet.append(sub)
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(
        max_workers=max(1, min(jobs, len(quiet))),
        mp_context=context,
        initializer=_start_worker,
        initargs=(verbose,),
    )
    futures: list[Future[tuple[int, str]]] = []
    try:
        futures = [pool.submit(_run_captured, run_one, sub) for sub in quiet]
        for future in futures:
            yield future.result()
    finally:
        for future in futures:
            future.cancel()
        pool.shutdown(wait=True, cancel_futures=True)

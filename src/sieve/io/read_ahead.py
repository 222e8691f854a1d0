"""Reading the next blocks of a dataset while a stage works on the current one.

A stage that walks a dataset block by block (segmentation, the proprio encoder, the
quality stage) alternates between waiting for the reader (opening a parquet file and
parsing its footer, decoding row groups: work pyarrow does without holding the GIL) and
computing on the block (numpy). :func:`read_ahead` runs the reading generator in one
background thread, up to ``depth`` blocks ahead, so the two overlap. The blocks arrive in
the order the generator makes them, each exactly as it would be without the thread, so
results do not depend on ``depth``; an error the reader raises reaches the stage at the
block where it happened. ``depth = 0`` reads in the caller's thread. The streamed
features file (:mod:`sieve.features.stream`) reads its row groups ahead the same way.

:func:`map_ahead` is the same with several threads, each making a whole unit (the LeRobot
reader's units are data files: parsing a file's footer is single-threaded in pyarrow, so
files with many row groups, or the file-per-episode layout of LeRobot v2.x, read faster
from several threads).
"""

from __future__ import annotations

import queue
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

__all__ = ["READ_AHEAD_BLOCKS", "map_ahead", "read_ahead"]

#: Blocks read ahead by default (each about a million frames: tens of megabytes).
READ_AHEAD_BLOCKS = 2

T = TypeVar("T")
U = TypeVar("U")
_END = object()


def read_ahead(items: Iterator[T], depth: int = READ_AHEAD_BLOCKS) -> Iterator[T]:
    """The items of ``items``, made by a background thread up to ``depth`` ahead.

    The thread stops (after the item it is making) when the caller stops early, and
    ``items`` is closed then. An exception raised by ``items`` is raised here, after the
    items made before it.
    """
    if depth <= 0:
        yield from items
        return
    slots: queue.Queue[tuple[bool, object]] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def hand_over(entry: tuple[bool, object]) -> bool:
        while not stop.is_set():
            try:
                slots.put(entry, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not hand_over((True, item)):
                    return
            hand_over((True, _END))
        except BaseException as exc:  # handed to the consumer, raised there
            hand_over((False, exc))

    worker = threading.Thread(target=produce, name="sieve-read-ahead", daemon=True)
    worker.start()
    try:
        while True:
            ok, item = slots.get()
            if not ok:
                assert isinstance(item, BaseException)
                raise item
            if item is _END:
                return
            yield item  # type: ignore[misc]
    finally:
        stop.set()
        worker.join()
        close = getattr(items, "close", None)
        if close is not None:
            close()


def map_ahead(work: Callable[[U], T], units: Iterable[U], workers: int) -> Iterator[T]:
    """``work(unit)`` of every unit, computed by ``workers`` threads, yielded in the units'
    order; at most ``workers`` units are in hand at a time. An exception ``work`` raises
    is raised here at its unit's place; the units after it are cancelled."""
    pending: deque[Future[T]] = deque()
    source = iter(units)
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="sieve-read") as pool:
        try:
            for unit in source:
                pending.append(pool.submit(work, unit))
                if len(pending) >= workers:
                    break
            while pending:
                done = pending.popleft().result()
                for unit in source:
                    pending.append(pool.submit(work, unit))
                    break
                yield done
        finally:
            for future in pending:
                future.cancel()

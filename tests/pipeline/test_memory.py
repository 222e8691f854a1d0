"""numpy's huge-page advice is off while a selection runs, and restored afterwards; freed
memory goes back to the operating system between stages."""

from __future__ import annotations

import sys

import numpy as np
import pytest

import sieve.pipeline.run as selection
from sieve.pipeline import memory
from sieve.pipeline.memory import HUGE_PAGE_ENV, without_huge_page_advice


def _advice_now(setter) -> bool:
    """The current setting (the setter returns the previous value; put it back)."""
    current = bool(setter(True))
    setter(current)
    return current


def test_advice_is_off_inside_and_restored(monkeypatch):
    monkeypatch.delenv(HUGE_PAGE_ENV, raising=False)
    setter = memory._setter()
    assert setter is not None  # numpy >= 1.20 has the switch
    before = bool(setter(True))
    try:
        with without_huge_page_advice() as changed:
            assert changed is True
            assert _advice_now(setter) is False
        assert _advice_now(setter) is True
        setter(False)  # already off: stays off, and stays off after
        with without_huge_page_advice() as changed:
            assert changed is False
            assert _advice_now(setter) is False
        assert _advice_now(setter) is False
    finally:
        setter(before)


def test_the_users_own_switch_is_left_alone(monkeypatch):
    setter = memory._setter()
    before = bool(setter(True))
    try:
        monkeypatch.setenv(HUGE_PAGE_ENV, "1")
        with without_huge_page_advice() as changed:
            assert changed is False
            assert _advice_now(setter) is True
    finally:
        setter(before)


def test_a_selection_runs_without_the_advice(monkeypatch):
    monkeypatch.delenv(HUGE_PAGE_ENV, raising=False)
    setter = memory._setter()
    before = bool(setter(True))
    seen: list[bool] = []
    real = selection.rank_within_buckets

    def spy(*args, **kwargs):
        seen.append(_advice_now(setter))
        return real(*args, **kwargs)

    monkeypatch.setattr(selection, "rank_within_buckets", spy)
    rng = np.random.default_rng(0)
    values = (rng.normal(size=(60, 8)) + np.repeat(np.arange(3), 20)[:, None] * 5).astype(
        np.float32
    )
    episode = np.repeat(np.arange(30), 2)
    segment = np.tile(np.arange(2), 30)
    try:
        run = selection.select_from_arrays(values, episode, segment, 10)
        assert run.selected.size == 10
        assert seen == [False]
        assert _advice_now(setter) is True  # restored after the run
    finally:
        setter(before)


def _resident_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20


@pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="reads /proc/self/statm; glibc's malloc_trim"
)
def test_release_free_memory_gives_freed_heap_back() -> None:
    """Freed small arrays stay with glibc's malloc (resident) until it is asked to trim;
    the last one alive pins the heap's top, so only a trim of the free chunks inside it
    gives the memory back."""
    from sieve.pipeline.memory import _malloc_trim, release_free_memory

    assert _malloc_trim() is not None  # glibc: the CI machines and this project's VM
    arrays = [np.ones(1024) for _ in range(40_000)]  # 320 MB in 8 KB arrays
    last = arrays[-1]
    del arrays
    before = _resident_mb()
    release_free_memory()
    after = _resident_mb()
    assert before - after > 200, (before, after)
    assert last.sum() == 1024  # what is alive is untouched

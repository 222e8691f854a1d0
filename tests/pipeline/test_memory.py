"""numpy's huge-page advice is off while a selection runs, and restored afterwards."""

from __future__ import annotations

import numpy as np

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

"""Segment spans grouped by episode: the mapping and its flat arrays."""

from __future__ import annotations

import itertools

import numpy as np
import pyarrow as pa
import pytest

from sieve.encoders.spans import SpanMap, span_arrays, spans_by_episode
from sieve.errors import ConfigError


def _table(rows: list[tuple[int, int, int, int]]) -> pa.Table:
    ep, seg, start, end = (list(c) for c in zip(*rows, strict=True))
    return pa.table(
        {"episode_index": ep, "segment_index": seg, "start_frame": start, "end_frame": end}
    )


def _loop(rows: list[tuple[int, int, int, int]]) -> dict[int, list[tuple[int, int]]]:
    out: dict[int, list[tuple[int, int]]] = {}
    for ep, _, start, end in sorted(rows, key=lambda r: (r[0], r[1])):
        out.setdefault(ep, []).append((start, end))
    return out


def test_shuffled_segments_group_like_a_loop_with_matching_arrays() -> None:
    rng = np.random.default_rng(3)
    rows = []
    for ep in [9, 2, 40, 7]:
        cuts = np.sort(rng.choice(np.arange(1, 60), size=int(rng.integers(0, 4)), replace=False))
        bounds = [0, *cuts.tolist(), 60]
        rows += [(ep, i, a, b) for i, (a, b) in enumerate(itertools.pairwise(bounds))]
    order = rng.permutation(len(rows))
    spans = spans_by_episode(_table([rows[i] for i in order]))
    assert isinstance(spans, SpanMap)
    assert dict(spans) == _loop(rows)
    assert list(spans) == [2, 7, 9, 40]
    arrays = span_arrays(spans)
    assert arrays is spans.arrays
    plain = span_arrays(_loop(rows))  # a plain dict gives the same arrays
    for name in ("episodes", "offsets", "starts", "ends"):
        np.testing.assert_array_equal(getattr(plain, name), getattr(arrays, name))
    rows_of = arrays.rows_of(np.array([40, 2]))
    assert rows_of is not None
    picked, counts = rows_of
    assert counts.tolist() == [len(spans[40]), len(spans[2])]
    pairs = zip(arrays.starts[picked].tolist(), arrays.ends[picked].tolist(), strict=True)
    assert list(pairs) == spans[40] + spans[2]
    assert arrays.rows_of(np.array([3])) is None  # no such episode


def test_a_span_map_cannot_be_changed() -> None:
    spans = spans_by_episode(_table([(0, 0, 0, 5)]))
    with pytest.raises(TypeError, match="read-only"):
        spans[1] = [(0, 1)]
    with pytest.raises(TypeError, match="read-only"):
        spans.pop(0)
    assert dict(spans) == {0: [(0, 5)]}


def test_the_first_bad_segment_in_episode_order_is_named() -> None:
    gap = [(3, 0, 0, 4), (3, 2, 4, 9), (1, 0, 0, 2), (1, 1, 2, 2)]
    with pytest.raises(ConfigError, match=r"episode 1 segment 1: empty or negative span \[2, 2\)"):
        spans_by_episode(_table(gap))
    with pytest.raises(ConfigError, match=r"episode 3: .* found segment_index 2 where 1"):
        spans_by_episode(_table(gap[:2]))
    with pytest.raises(ConfigError, match="lacks column"):
        spans_by_episode(_table(gap).drop(["start_frame"]))

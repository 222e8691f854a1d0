"""The proprio encoder's raw-feature cache: kept a block at a time, freed as it is used,
and never a source of other values than reading the dataset again."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from factories import make_dataset
from sieve.encoders._raw_cache import RawFeatureCache
from sieve.encoders.embed import _assemble, spans_by_episode
from sieve.encoders.proprio import ProprioEncoder
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot.reader import LeRobotReader
from sieve.stages.segmentation import segment_dataset


@pytest.fixture
def pool(tmp_path: Path) -> tuple[LeRobotReader, dict[int, list[tuple[int, int]]]]:
    root = make_dataset(tmp_path / "ds", n_episodes=14, with_video=False, seed=11)
    reader = open_dataset(root)
    return reader, spans_by_episode(segment_dataset(reader))


def _uncached(reader: LeRobotReader, spans: dict, options: dict) -> dict[int, np.ndarray]:
    enc = ProprioEncoder(**options).fit(reader, spans)
    enc._cache.clear()
    return {ep: enc.encode_episode(reader, ep, spans[ep]) for ep in sorted(spans)}


def _count_reads(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    calls: list[str] = []
    for name in ("read_episode", "iter_blocks"):
        original = getattr(LeRobotReader, name)

        def counted(self, *args, _name=name, _original=original, **kwargs):  # type: ignore[no-untyped-def]
            calls.append(_name)
            return _original(self, *args, **kwargs)

        monkeypatch.setattr(LeRobotReader, name, counted)
    return calls


@pytest.mark.parametrize("options", [{}, {"gripper": "action[-1]"}])
def test_cached_blocks_give_the_values_of_reading_again(
    pool: tuple, options: dict, monkeypatch: pytest.MonkeyPatch
) -> None:
    reader, spans = pool
    expected = _uncached(reader, spans, options)
    enc = ProprioEncoder(**options).fit(reader, spans)
    assert len(enc._cache) == len(spans)
    assert enc._cache.nbytes > 0
    # the start/middle/end values of float32 data are kept as float32: less than 8 bytes a value
    assert enc._cache.nbytes < 8 * enc.dim * sum(len(s) for s in spans.values())
    calls = _count_reads(monkeypatch)
    got = dict(enc.encode_episodes(reader, spans, sorted(spans)))
    assert calls == []  # every value came from the cache
    assert list(got) == sorted(spans)
    for ep in sorted(spans):
        np.testing.assert_array_equal(got[ep], expected[ep])  # bit for bit
    # and the cache let go of everything it held
    assert len(enc._cache) == 0
    assert enc._cache.nbytes == 0


def test_a_cache_too_small_for_everything_keeps_nothing(
    pool: tuple, monkeypatch: pytest.MonkeyPatch
) -> None:
    reader, spans = pool
    expected = _uncached(reader, spans, {})
    monkeypatch.setattr("sieve.encoders.proprio._CACHE_MAX_BYTES", 1000)
    enc = ProprioEncoder().fit(reader, spans)
    assert len(enc._cache) == 0
    assert enc._cache.nbytes == 0
    got = dict(enc.encode_episodes(reader, spans, sorted(spans)))
    for ep in sorted(spans):
        np.testing.assert_array_equal(got[ep], expected[ep])


def test_other_spans_or_order_are_computed_from_the_data(pool: tuple) -> None:
    reader, spans = pool
    enc = ProprioEncoder().fit(reader, spans)
    first = sorted(spans)[0]
    # one episode asked with other spans than fit saw: computed for the spans asked
    other = dict(spans)
    s, e = spans[first][0]
    other[first] = [(s, e - 1)] if e - s > 1 else list(spans[first])
    got = dict(enc.encode_episodes(reader, other, sorted(other)))
    fresh = ProprioEncoder().fit(reader, spans)
    fresh._cache.clear()
    np.testing.assert_array_equal(got[first], fresh.encode_episode(reader, first, other[first]))
    # another order than the cache's: the same values, episode by episode
    enc2 = ProprioEncoder().fit(reader, spans)
    backwards = sorted(spans, reverse=True)
    got2 = dict(enc2.encode_episodes(reader, spans, backwards))
    expected = _uncached(reader, spans, {})
    for ep in backwards:
        np.testing.assert_array_equal(got2[ep], expected[ep])


def test_an_episode_is_taken_once_and_a_pickled_cache_is_empty() -> None:
    cache = RawFeatureCache(1 << 20)
    raw = np.arange(12, dtype=np.float64).reshape(4, 3)
    raw[:, 1] += 0.1  # not a float32 value: this column stays float64
    raw[2, 2] = 2.0**30 + 1.0  # exact in float64, rounded in float32: so does this one
    spans = [((0, 5), (5, 9)), ((0, 4),), ((0, 7),)]
    assert cache.add(np.array([3, 7, 9]), spans, np.array([2, 1, 1]), raw)
    cache.seal()
    assert 7 in cache
    assert 8 not in cache
    assert len(cache) == 3
    np.testing.assert_array_equal(cache.take(7, [(0, 4)]), raw[2:3])
    assert cache.take(7, [(0, 4)]) is None  # taken already
    assert cache.take(9, [(0, 6)]) is None  # other spans: a miss, and no longer held
    assert 9 not in cache
    assert len(cache) == 1
    assert cache.nbytes == 4 * 4 + 8 * 4 * 2  # one float32 column, two float64
    assert cache.take(3, [(0, 5), (5, 9)]) is not None
    assert len(cache) == 0
    assert cache.nbytes == 0
    again = pickle.loads(pickle.dumps(cache))
    assert len(again) == 0
    assert again.max_bytes == 1 << 20


def test_assembling_features_moves_them_out_of_the_sink() -> None:
    spans = {2: [(0, 3), (3, 8)], 5: [(0, 4)], 6: [(0, 2), (2, 5), (5, 9)]}
    rng = np.random.default_rng(0)
    values = {ep: rng.normal(size=(len(s), 4)).astype(np.float32) for ep, s in spans.items()}
    copies = {ep: v.copy() for ep, v in values.items()}
    feats = _assemble(spans, values, skipped={5: "unreadable"})
    assert feats.episode_index.tolist() == [2, 2, 6, 6, 6]
    assert feats.segment_index.tolist() == [0, 1, 0, 1, 2]
    np.testing.assert_array_equal(feats.values, np.concatenate([copies[2], copies[6]]))
    assert set(values) == {5}  # the assembled episodes were handed over


def test_a_later_block_checks_the_float32_columns_found_before() -> None:
    cache = RawFeatureCache(1 << 20)
    first = np.arange(6, dtype=np.float64).reshape(2, 3)
    first[:, 1] += 0.1  # column 1 is not float32-exact
    assert cache.add(np.array([0]), np.array([[0, 2], [2, 4]]), np.array([2]), first)
    second = np.arange(6, 12, dtype=np.float64).reshape(2, 3)
    second[1, 0] = 1 / 3  # column 0 was exact in the first block, not here
    assert cache.add(np.array([1]), np.array([[0, 3], [3, 5]]), np.array([2]), second)
    third = np.arange(12, 18, dtype=np.float64).reshape(2, 3)
    assert cache.add(np.array([2]), np.array([[0, 1], [1, 2]]), np.array([2]), third)
    cache.seal()
    # the second block misses the first one's guess (columns 0, 2) and finds columns 1
    # and 2 exact; the third checks only those, keeps them as float32 and column 0 (exact
    # too) as float64: two float32 columns and one float64 column in every block
    assert cache.nbytes == 3 * (2 * 2 * 4 + 2 * 8)
    assert [b.exact32.tolist() for b in cache._blocks if b is not None] == [
        [True, False, True],
        [False, True, True],
        [False, True, True],
    ]
    for ep, raw, span in [(0, first, [(0, 2), (2, 4)]), (1, second, [(0, 3), (3, 5)])]:
        np.testing.assert_array_equal(cache.take(ep, span), raw)
    np.testing.assert_array_equal(cache.take(2, [(0, 1), (1, 2)]), third)

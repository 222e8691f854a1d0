"""Vectors copied straight from a features file's data pages (sieve.features._plain_pages):
the same values as pyarrow's decoding for every layout it accepts, and a fall back to
pyarrow (with its errors) for every layout it does not."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sieve.errors import FeaturesError
from sieve.features._plain_pages import PlainLeaf, PlainPageReader, plain_feature_leaf
from sieve.features.stream import StreamedFeatures, write_features_parquet
from sieve.features.table import FEATURES_WRITE_OPTIONS, SegmentFeatures

_FLOAT32 = pa.float32()


def _table(values: list[np.ndarray], value_type: pa.DataType = _FLOAT32) -> pa.Table:
    n = len(values)
    return pa.table(
        {
            "episode_index": pa.array(np.arange(n) // 2, type=pa.int64()),
            "segment_index": pa.array(np.arange(n) % 2, type=pa.int64()),
            "feature": pa.array([v.tolist() for v in values], type=pa.list_(value_type)),
        }
    )


def _pyarrow_group(path: Path, group: int) -> np.ndarray:
    col = pq.ParquetFile(path).read_row_group(group, columns=["feature"]).column(0)
    flat = col.combine_chunks().flatten().to_numpy()
    return flat.astype(np.float32).reshape(len(col), -1)


def _footer_and_leaf(path: Path) -> tuple[pq.FileMetaData, PlainLeaf]:
    footer = pq.ParquetFile(path).metadata
    leaf = plain_feature_leaf(footer)
    assert leaf is not None
    return footer, leaf


def _direct(path: Path, group: int, dim: int, rows: int = 5) -> np.ndarray | None:
    footer, leaf = _footer_and_leaf(path)
    with PlainPageReader(path, footer, leaf, dim) as reader:
        blocks = reader.batches(group, rows)
        if blocks is None:
            return None
        out = list(blocks)
    assert all(b.shape[0] <= rows and b.dtype == np.float32 for b in out)
    return np.concatenate(out)


def _rows(n: int, dim: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return list(rng.standard_normal((n, dim)).astype(np.float32))


@pytest.mark.parametrize(
    "options",
    [
        FEATURES_WRITE_OPTIONS,
        {**FEATURES_WRITE_OPTIONS, "compression": "snappy"},
        {**FEATURES_WRITE_OPTIONS, "compression": "zstd"},
    ],
    ids=["plain", "snappy", "zstd"],
)
@pytest.mark.parametrize("dim", [1, 7, 300])
def test_pages_give_pyarrow_values_when_pages_split_rows(
    tmp_path: Path, options: dict[str, object], dim: int
) -> None:
    """Tiny pages (512 bytes) cut rows anywhere; row groups of 37 rows."""
    path = tmp_path / "f.parquet"
    pq.write_table(_table(_rows(120, dim)), path, row_group_size=37, data_page_size=512, **options)
    footer = pq.ParquetFile(path).metadata
    assert footer.num_row_groups == 4
    for g in range(footer.num_row_groups):
        got = _direct(path, g, dim)
        assert got is not None, f"group {g} fell back"
        np.testing.assert_array_equal(got, _pyarrow_group(path, g))


def test_double_values_become_float32_as_pyarrow_would(tmp_path: Path) -> None:
    path = tmp_path / "f.parquet"
    rows = [r.astype(np.float64) * 1e-3 for r in _rows(40, 9)]
    pq.write_table(_table(rows, pa.float64()), path, **FEATURES_WRITE_OPTIONS)
    got = _direct(path, 0, 9)
    assert got is not None
    np.testing.assert_array_equal(got, np.stack(rows).astype(np.float32))


def test_what_sieve_writes_is_read_from_pages(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    ep = np.repeat(np.arange(50, dtype=np.int64), 3)
    seg = np.tile(np.arange(3, dtype=np.int64), 50)
    feats = SegmentFeatures.from_arrays(rng.standard_normal((150, 16)).astype(np.float32), ep, seg)
    for path in (
        feats.to_parquet(tmp_path / "a.parquet"),
        write_features_parquet(feats, tmp_path / "b.parquet"),
    ):
        got = _direct(path, 0, 16, rows=1000)
        assert got is not None
        np.testing.assert_array_equal(got, feats.values)
        streamed = StreamedFeatures.from_parquet(path)
        blocks = [b.copy() for _, b in streamed.blocks(40, check=True)]
        np.testing.assert_array_equal(np.concatenate(blocks), feats.values)


def test_dictionary_pages_fall_back_to_pyarrow(tmp_path: Path) -> None:
    path = tmp_path / "f.parquet"
    pq.write_table(_table(_rows(30, 8)), path)  # pyarrow's defaults: a dictionary page
    assert _direct(path, 0, 8) is None
    streamed = StreamedFeatures.from_parquet(path)
    got = np.concatenate([b.copy() for _, b in streamed.blocks(7, check=True)])
    np.testing.assert_array_equal(got, _pyarrow_group(path, 0))


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.integers(min_value=1, max_value=9), min_size=2, max_size=40),
    st.integers(min_value=1, max_value=9),
)
def test_rows_of_other_lengths_are_never_read_as_vectors(
    tmp_path_factory: pytest.TempPathFactory, lengths: list[int], dim: int
) -> None:
    """Unless every row has ``dim`` values, the page reader declines the group; the values
    total may still be rows x dim (3 + 5 against 4 + 4)."""
    path = tmp_path_factory.mktemp("ragged") / "f.parquet"
    rng = np.random.default_rng(len(lengths))
    rows = [rng.standard_normal(k).astype(np.float32) for k in lengths]
    pq.write_table(_table(rows), path, data_page_size=64, **FEATURES_WRITE_OPTIONS)
    got = _direct(path, 0, dim)
    if all(k == dim for k in lengths):
        assert got is not None
        np.testing.assert_array_equal(got, np.stack(rows))
    else:
        assert got is None


def test_ragged_rows_with_the_right_total_are_an_error(tmp_path: Path) -> None:
    path = tmp_path / "f.parquet"
    rows = _rows(10, 4)
    rows[3], rows[4] = rows[3][:3], np.concatenate([rows[4], rows[4][:1]])
    pq.write_table(_table(rows), path, **FEATURES_WRITE_OPTIONS)
    streamed = StreamedFeatures(
        [path], np.arange(10) // 2, np.arange(10) % 2, 4, source="test", footers=None
    )
    with pytest.raises(FeaturesError, match="ragged features: episode 1 segment 1"):
        list(streamed.blocks(4, check=True))


@pytest.mark.parametrize("where", ["row", "element"])
def test_nulls_fall_back_and_are_named(tmp_path: Path, where: str) -> None:
    values: list[list[float] | None] = [list(r) for r in _rows(6, 3)]
    if where == "row":
        values[5] = None
    else:
        values[5] = [1.0, None, 2.0]  # type: ignore[list-item]
    table = pa.table(
        {
            "episode_index": pa.array(np.arange(6) // 2, type=pa.int64()),
            "segment_index": pa.array(np.arange(6) % 2, type=pa.int64()),
            "feature": pa.array(values, type=pa.list_(pa.float32())),
        }
    )
    path = tmp_path / "f.parquet"
    pq.write_table(table, path, **FEATURES_WRITE_OPTIONS)
    assert _direct(path, 0, 3) is None
    streamed = StreamedFeatures(
        [path], np.arange(6) // 2, np.arange(6) % 2, 3, source="test", footers=None
    )
    with pytest.raises(FeaturesError, match="episode 2 segment 1"):
        list(streamed.blocks(2, check=True))


def test_nan_read_from_pages_is_named(tmp_path: Path) -> None:
    rows = _rows(8, 5)
    rows[6][2] = np.nan
    path = tmp_path / "f.parquet"
    pq.write_table(_table(rows), path, **FEATURES_WRITE_OPTIONS)
    assert _direct(path, 0, 5) is not None
    streamed = StreamedFeatures.from_parquet(path)
    with pytest.raises(FeaturesError, match="episode 3 segment 0 contain NaN"):
        list(streamed.blocks(3, check=True))


def test_a_damaged_page_header_falls_back_to_pyarrow_and_its_error(tmp_path: Path) -> None:
    path = tmp_path / "f.parquet"
    pq.write_table(_table(_rows(60, 6)), path, row_group_size=20, **FEATURES_WRITE_OPTIONS)
    footer, leaf = _footer_and_leaf(path)
    at = footer.row_group(1).column(leaf.index).data_page_offset
    data = bytearray(path.read_bytes())
    data[at : at + 8] = b"\xff" * 8
    path.write_bytes(bytes(data))
    assert _direct(path, 0, 6) is not None
    assert _direct(path, 1, 6) is None
    streamed = StreamedFeatures.from_parquet(path)
    with pytest.raises(FeaturesError, match="cannot be read near episode 10"):
        list(streamed.blocks(8, check=True))


def test_stopping_early_closes_the_map(tmp_path: Path) -> None:
    path = tmp_path / "f.parquet"
    pq.write_table(_table(_rows(50, 4)), path, **FEATURES_WRITE_OPTIONS)
    footer, leaf = _footer_and_leaf(path)
    with PlainPageReader(path, footer, leaf, 4) as reader:
        blocks = reader.batches(0, 3)
        assert blocks is not None
        first = next(blocks)
        blocks.close()  # a consumer that stops: no exported-buffer error
        assert first.shape == (3, 4)
        again = reader.batches(0, 100)
        assert again is not None
        np.testing.assert_array_equal(next(again)[:3], first)


def test_columns_it_cannot_read_are_declined(tmp_path: Path) -> None:
    ints = pa.table({"feature": pa.array([[1, 2], [3, 4]], type=pa.list_(pa.int32()))})
    nested = pa.table(
        {"feature": pa.array([[[1.0]], [[2.0]]], type=pa.list_(pa.list_(pa.float32())))}
    )
    for i, table in enumerate((ints, nested)):
        pq.write_table(table, tmp_path / f"{i}.parquet")
        assert plain_feature_leaf(pq.ParquetFile(tmp_path / f"{i}.parquet").metadata) is None


def test_blocks_of_the_group_size_match_any_block_size_in_any_order(tmp_path: Path) -> None:
    """Blocks as large as the row groups are the groups' own arrays (no copy); the values
    and their sorted positions are those of any other block size, stored order shuffled."""
    rng = np.random.default_rng(3)
    n, dim = 96, 5
    order = rng.permutation(n)
    ep, seg = (np.arange(n) // 3)[order], (np.arange(n) % 3)[order]
    values = rng.standard_normal((n, dim)).astype(np.float32)
    table = pa.table(
        {
            "episode_index": pa.array(ep, type=pa.int64()),
            "segment_index": pa.array(seg, type=pa.int64()),
            "feature": pa.array([v.tolist() for v in values], type=pa.list_(pa.float32())),
        }
    )
    path = tmp_path / "f.parquet"
    pq.write_table(table, path, row_group_size=16, **FEATURES_WRITE_OPTIONS)
    streamed = StreamedFeatures.from_parquet(path)
    expected = np.empty_like(values)
    expected[ep * 3 + seg] = values
    for rows in (16, 7, 1000):
        got = np.full_like(values, np.nan)
        for pos, block in streamed.blocks(rows, check=True):
            got[pos] = block
        np.testing.assert_array_equal(got, expected)


def test_the_disk_read_ahead_thread_ends_with_the_pass(tmp_path: Path) -> None:
    import threading

    path = tmp_path / "f.parquet"
    pq.write_table(_table(_rows(90, 4)), path, row_group_size=10, **FEATURES_WRITE_OPTIONS)
    streamed = StreamedFeatures.from_parquet(path)
    for stop_after in (None, 2):
        for i, _ in enumerate(streamed.blocks(10)):
            if stop_after is not None and i == stop_after:
                break
        alive = [t for t in threading.enumerate() if t.name == "sieve-disk-ahead"]
        for t in alive:
            t.join(timeout=5)
        assert not any(t.is_alive() for t in alive)


def test_reads_around_the_page_cache_give_the_same_blocks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A file as large as memory is read with O_DIRECT into an aligned buffer; any file
    here is, with the threshold at 0. Offsets that are not multiples of 4096 included."""
    import sieve.features._plain_pages as plain_pages

    path = tmp_path / "f.parquet"
    pq.write_table(
        _table(_rows(300, 13)), path, row_group_size=70, data_page_size=1000,
        **FEATURES_WRITE_OPTIONS,
    )  # fmt: skip
    monkeypatch.setattr(plain_pages, "DIRECT_MIN_FRACTION", 0.0)
    direct = plain_pages._DirectReader.open(path)
    if direct is None:
        pytest.skip(f"the file system under {tmp_path} refuses O_DIRECT")
    direct.close()
    footer, leaf = _footer_and_leaf(path)
    with PlainPageReader(path, footer, leaf, 13) as reader:
        assert reader._direct is not None
        for g in range(footer.num_row_groups):
            blocks = reader.batches(g, 32)
            assert blocks is not None
            np.testing.assert_array_equal(np.concatenate(list(blocks)), _pyarrow_group(path, g))
    # the next chunk read into the other buffer while one is copied: in the order
    # announced, and in an order that breaks the announcement (the read is discarded)
    groups = list(range(footer.num_row_groups))
    with PlainPageReader(path, footer, leaf, 13) as reader:
        for order in (groups, groups[::-1]):
            for g in order:
                reader.prefetch_ahead(groups, g, 0)  # announces g + 1
                blocks = reader.batches(g, 32)
                assert blocks is not None
                np.testing.assert_array_equal(np.concatenate(list(blocks)), _pyarrow_group(path, g))
        assert reader._direct is not None
        assert reader._direct._pool is not None
    streamed = StreamedFeatures.from_parquet(path)
    got = np.concatenate([b.copy() for _, b in streamed.blocks(64, check=True)])
    np.testing.assert_array_equal(got, np.concatenate(_rows(300, 13)).reshape(300, 13))


def test_a_large_file_in_a_slow_layout_gets_one_hint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    import sieve.features.stream as stream

    path = tmp_path / "f.parquet"
    pq.write_table(_table(_rows(40, 4)), path, row_group_size=10)  # dictionary pages
    plain = tmp_path / "plain.parquet"
    pq.write_table(_table(_rows(40, 4)), plain, row_group_size=10, **FEATURES_WRITE_OPTIONS)
    monkeypatch.setattr(stream, "_SLOW_LAYOUT_HINT_BYTES", 1)
    with caplog.at_level("INFO", logger="sieve.features.stream"):
        for p in (path, plain):
            list(StreamedFeatures.from_parquet(p).blocks(8))
    hints = [r for r in caplog.records if "not stored as plain floats" in r.getMessage()]
    assert len(hints) == 1
    assert str(path) in hints[0].getMessage()


def test_damaged_plain_files_read_right_or_fail_with_a_features_error(tmp_path: Path) -> None:
    """Bits flipped, bytes zeroed, the file cut short, in 1,500 seeded ways: every outcome is
    either the original vectors or a FeaturesError, never another exception and never
    other numbers (every page carries a CRC-32, checked on every read)."""
    import random

    n, dim = 120, 6
    path = tmp_path / "f.parquet"
    pq.write_table(
        _table(_rows(n, dim)), path, row_group_size=30, data_page_size=300,
        **FEATURES_WRITE_OPTIONS,
    )  # fmt: skip
    expected = np.stack(_rows(n, dim))
    original = path.read_bytes()
    outcomes = {"read": 0, "refused": 0}
    for seed in range(1500):
        r = random.Random(seed)
        data = bytearray(original)
        kind = seed % 3
        if kind == 0:
            for _ in range(r.randint(1, 8)):
                data[r.randrange(len(data))] ^= 1 << r.randrange(8)
        elif kind == 1:
            data = data[: r.randrange(len(data))]
        else:
            at, k = r.randrange(len(data)), r.randint(1, 64)
            data[at : at + k] = bytes(len(data[at : at + k]))
        damaged = tmp_path / f"damaged-{seed}.parquet"
        damaged.write_bytes(bytes(data))
        try:
            streamed = StreamedFeatures.from_parquet(damaged)
            got = np.full_like(expected, np.nan)
            for pos, block in streamed.blocks(16, check=True):
                got[pos] = block
        except FeaturesError:
            outcomes["refused"] += 1
        else:
            np.testing.assert_array_equal(got, expected, err_msg=f"seed {seed}")
            outcomes["read"] += 1
        damaged.unlink()
    assert outcomes["refused"] > 1000


def test_fixed_size_list_columns_are_read_from_pages(tmp_path: Path) -> None:
    """The store writes list<float>; other tools write fixed_size_list<float, d>."""
    values = np.random.default_rng(5).standard_normal((25, 12)).astype(np.float32)
    table = pa.table(
        {
            "episode_index": pa.array(np.arange(25), type=pa.int64()),
            "segment_index": pa.array(np.zeros(25), type=pa.int64()),
            "feature": pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), 12),
        }
    )
    path = tmp_path / "f.parquet"
    pq.write_table(table, path, data_page_size=200, **FEATURES_WRITE_OPTIONS)
    got = _direct(path, 0, 12)
    assert got is not None
    np.testing.assert_array_equal(got, values)


def test_a_flipped_bit_inside_a_float_fails_the_page_checksum(tmp_path: Path) -> None:
    path = tmp_path / "f.parquet"
    pq.write_table(_table(_rows(40, 8)), path, row_group_size=20, **FEATURES_WRITE_OPTIONS)
    footer, leaf = _footer_and_leaf(path)
    chunk = footer.row_group(1).column(leaf.index)
    data = bytearray(path.read_bytes())
    data[chunk.data_page_offset + chunk.total_compressed_size - 3] ^= 0x04  # a value's bit
    path.write_bytes(bytes(data))
    streamed = StreamedFeatures.from_parquet(path)
    with pytest.raises(FeaturesError, match=r"damaged near episode 10 .*CRC-32"):
        list(streamed.blocks(8, check=True))


def test_reused_block_buffers_hold_each_block_until_the_caller_moves_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Pages are copied into a ring of reused buffers. A caller slower than the reading
    (the read-ahead queue full the whole time), over several files, still sees each
    block's own values while it holds it, and no more buffers are made than the ring."""
    import time

    from sieve.features import _plain_pages

    rng = np.random.default_rng(8)
    dim, per_file = 6, 60
    paths = []
    for f in range(3):
        n = per_file
        values = rng.standard_normal((n, dim)).astype(np.float32)
        table = pa.table(
            {
                "episode_index": pa.array(f * n + np.arange(n), type=pa.int64()),
                "segment_index": pa.array(np.zeros(n, dtype=np.int64)),
                "feature": pa.array([v.tolist() for v in values], type=pa.list_(pa.float32())),
            }
        )
        paths.append(tmp_path / f"shard-{f}.parquet")
        pq.write_table(table, paths[-1], row_group_size=10, **FEATURES_WRITE_OPTIONS)
    expected = np.concatenate([_pyarrow_group_all(p) for p in paths])
    made: list[int] = []
    take = _plain_pages.BlockRing.take

    def counting_take(self: _plain_pages.BlockRing, rows: int, d: int, capacity: int) -> np.ndarray:
        out = take(self, rows, d, capacity)
        made.append(out.ctypes.data)
        return out

    monkeypatch.setattr(_plain_pages.BlockRing, "take", counting_take)
    streamed = StreamedFeatures.from_files(paths, source="shards")
    for rows in (10, 4):
        made.clear()
        seen = 0
        for pos, block in streamed.blocks(rows, check=True):
            held = block.copy()
            time.sleep(0.01)  # the reader fills its queue and waits
            np.testing.assert_array_equal(block, held)
            np.testing.assert_array_equal(block, expected[pos])
            seen += block.shape[0]
        assert seen == expected.shape[0]
        assert 0 < len(set(made)) <= 5 < len(made)


def _pyarrow_group_all(path: Path) -> np.ndarray:
    return np.concatenate(
        [_pyarrow_group(path, g) for g in range(pq.ParquetFile(path).num_row_groups)]
    )


def test_the_page_checksum_is_zlibs_crc32() -> None:
    """The CRC-32 the page check uses (zlib-ng's where installed) is zlib's, on the
    memory views it is given."""
    import zlib

    from sieve.features._plain_pages import _crc32

    data = np.random.default_rng(2).integers(0, 256, size=1 << 16, dtype=np.uint8).tobytes()
    for lo, hi in ((0, 0), (0, 1), (3, 4099), (0, len(data))):
        assert _crc32(memoryview(data)[lo:hi]) == zlib.crc32(data[lo:hi])


def test_subtracting_the_shift_from_pieces_that_cut_rows_anywhere() -> None:
    """Pages of other writers may end inside a row: every piece, starting at any phase
    of a row and of any length, gets the floats of one subtraction over whole rows."""
    from sieve.features._plain_pages import _subtract_tiled

    rng = np.random.default_rng(5)
    for d in (1, 2, 7, 64):
        rows = 9
        block = rng.standard_normal((rows, d)).astype(np.float32)
        shift = rng.standard_normal(d).astype(np.float32)
        want = (block - shift).reshape(-1)
        flat = block.reshape(-1)
        for _ in range(30):
            cuts = np.sort(
                rng.choice(np.arange(1, flat.size), size=min(4, flat.size - 1), replace=False)
            )
            got = np.full_like(flat, np.nan)
            for a, b in zip(np.r_[0, cuts], np.r_[cuts, flat.size], strict=True):
                _subtract_tiled(flat[a:b], shift, got, int(a))
            np.testing.assert_array_equal(got, want)

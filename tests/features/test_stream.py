"""Features read block by block (sieve.features.stream): the same PCA and selection as the
whole file in memory, any row order, restriction, the store's shards, and clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from threadpoolctl import threadpool_limits

import sieve.stages.reduction as reduction
from encoder_helpers import CountingEncoder
from factories import make_dataset
from sieve.encoders import make_encoder
from sieve.encoders.embed import run_embedding
from sieve.errors import FeaturesError
from sieve.features.stream import StreamedFeatures, write_features_parquet
from sieve.features.table import SegmentFeatures
from sieve.io.dispatch import open_dataset
from sieve.pipeline.run import SelectConfig, select_from_features
from sieve.stages.reduction import reduce_features
from sieve.stages.segmentation import segment_dataset


def _clustered(n_episodes: int, dim: int, seed: int = 0) -> SegmentFeatures:
    """Episodes of 1-4 segments drawn around 12 centres, with a common offset."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(12, dim)) * 3.0 + 5.0
    lengths = rng.integers(1, 5, size=n_episodes)
    ep = np.repeat(np.arange(n_episodes, dtype=np.int64), lengths)
    seg = np.concatenate([np.arange(k, dtype=np.int64) for k in lengths])
    labels = rng.integers(0, 12, size=ep.size)
    values = (centres[labels] + rng.normal(size=(ep.size, dim)) * 0.5).astype(np.float32)
    return SegmentFeatures.from_arrays(values, ep, seg)


def _write(
    features: SegmentFeatures, path: Path, *, order: np.ndarray | None = None, rg: int = 50
) -> Path:
    table = features.to_table()
    if order is not None:
        table = table.take(pa.array(order))
    pq.write_table(table, path, row_group_size=rg)
    return path


@pytest.fixture
def small_blocks(monkeypatch: pytest.MonkeyPatch) -> None:
    """Blocks of 256 rows at the test widths, so every pass spans many blocks and
    row groups (the production size is 64 MB)."""
    monkeypatch.setattr(reduction, "BLOCK_BYTES", 256 * 8 * 48)


def _config() -> SelectConfig:
    return SelectConfig.from_options(k_min=2, k_max=12, k_candidates=6, n_components=16)


def test_sorted_file_streams_to_the_same_floats_and_selection(tmp_path, small_blocks) -> None:
    feats = _clustered(600, 48)
    path = _write(feats, tmp_path / "f.parquet", rg=77)  # row groups cut across blocks
    stream = StreamedFeatures.from_parquet(path)
    assert (stream.num_segments, stream.dim, stream.num_episodes) == (
        feats.num_segments,
        48,
        600,
    )
    np.testing.assert_array_equal(stream.offsets, feats.offsets)
    a = reduce_features(stream, n_components=16)
    b = reduce_features(SegmentFeatures.from_parquet(path), n_components=16)
    assert a.block_rows == 256
    assert a.method == "covariance"
    np.testing.assert_array_equal(a.z, b.z)  # bit for bit

    streamed = select_from_features(path, 0.4, config=_config())
    in_memory = select_from_features(SegmentFeatures.from_parquet(path), 0.4, config=_config())
    np.testing.assert_array_equal(streamed.selected, in_memory.selected)
    assert streamed.k == in_memory.k
    assert streamed.episodes.equals(in_memory.episodes)


def test_any_row_order_projects_into_sorted_order(tmp_path, small_blocks) -> None:
    feats = _clustered(400, 48, seed=1)
    order = np.random.default_rng(2).permutation(feats.num_segments)
    path = _write(feats, tmp_path / "shuffled.parquet", order=order)
    stream = StreamedFeatures.from_parquet(path)
    np.testing.assert_array_equal(stream.episode_index, feats.episode_index)
    np.testing.assert_array_equal(stream.segment_index, feats.segment_index)
    # other blocks, other rounding: equal to float32 precision, row for row (float64
    # products: the trailing axes here are noise with near-equal eigenvalues, which the
    # float32 products' rounding may rotate among themselves)
    a = reduce_features(stream, n_components=16, products="float64")
    b = reduce_features(feats, n_components=16, products="float64")
    np.testing.assert_allclose(a.z, b.z, rtol=1e-4, atol=1e-4)
    got = np.empty((feats.num_segments, 48), dtype=np.float32)
    seen = 0
    for pos, block in stream.blocks(100):
        got[pos] = block
        seen += block.shape[0]
    assert seen == feats.num_segments
    np.testing.assert_array_equal(got, feats.values)


def test_subset_matches_the_in_memory_subset(tmp_path, small_blocks) -> None:
    feats = _clustered(300, 48, seed=3)
    stream = StreamedFeatures.from_parquet(_write(feats, tmp_path / "f.parquet"))
    keep = np.arange(0, 300, 3)
    sub, ref = stream.subset(keep), feats.subset(keep)
    np.testing.assert_array_equal(sub.episodes, keep)
    np.testing.assert_array_equal(sub.offsets, ref.offsets)
    got = np.empty((ref.num_segments, 48), dtype=np.float32)
    for pos, block in sub.blocks(64):
        got[pos] = block
    np.testing.assert_array_equal(got, ref.values)
    a, b = reduce_features(sub, n_components=8), reduce_features(ref, n_components=8)
    np.testing.assert_allclose(a.z, b.z, rtol=1e-4, atol=1e-4)
    with pytest.raises(FeaturesError, match="no segment of the episodes asked for"):
        stream.subset([10_000])


def test_large_list_and_float64_files_stream(tmp_path) -> None:
    feats = _clustered(50, 8, seed=4)
    table = feats.to_table()
    flat = pa.array(feats.values.astype(np.float64).reshape(-1))
    offsets = pa.array(np.arange(0, feats.num_segments * 8 + 1, 8, dtype=np.int64))
    table = table.set_column(2, "feature", pa.LargeListArray.from_arrays(offsets, flat))
    pq.write_table(table, tmp_path / "wide.parquet")
    stream = StreamedFeatures.from_parquet(tmp_path / "wide.parquet")
    got = np.concatenate([b.copy() for _, b in stream.blocks(17, check=True)])
    np.testing.assert_array_equal(got, feats.values)


def _corrupt(tmp_path: Path, edit) -> Path:
    feats = _clustered(40, 6, seed=5)
    rows = feats.to_table().to_pylist()
    edit(rows)
    path = tmp_path / "bad.parquet"
    pq.write_table(pa.Table.from_pylist(rows), path, row_group_size=16)
    return path


def _row(rows: list[dict], ep: int, seg: int) -> dict:
    return next(r for r in rows if r["episode_index"] == ep and r["segment_index"] == seg)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (
            lambda rows: _row(rows, 30, 0)["feature"].__setitem__(2, float("nan")),
            "episode 30 segment 0 contain NaN or inf",
        ),
        (
            lambda rows: _row(rows, 31, 0).__setitem__("feature", None),
            "episode 31 segment 0 has no feature",
        ),
        (
            lambda rows: _row(rows, 32, 0)["feature"].pop(),
            "episode 32 segment 0 has 5 values where the others have 6",
        ),
        (
            lambda rows: _row(rows, 33, 0)["feature"].__setitem__(1, None),
            "episode 33 segment 0 has a null value inside",
        ),
    ],
)
def test_bad_vectors_are_named_in_the_first_pass(tmp_path, edit, message) -> None:
    stream = StreamedFeatures.from_parquet(_corrupt(tmp_path, edit))
    with pytest.raises(FeaturesError, match=message):
        reduce_features(stream, n_components=4)


def test_bad_indices_fail_on_open(tmp_path) -> None:
    def dup(rows: list[dict]) -> None:
        rows.append(dict(rows[0]))

    with pytest.raises(FeaturesError, match="appears more than once"):
        StreamedFeatures.from_parquet(_corrupt(tmp_path, dup))
    pq.write_table(pa.table({"episode_index": [0], "feature": [[1.0]]}), tmp_path / "m.parquet")
    with pytest.raises(FeaturesError, match=r"lacks the column\(s\) \['segment_index'\]"):
        StreamedFeatures.from_parquet(tmp_path / "m.parquet")
    (tmp_path / "junk.parquet").write_bytes(b"not a parquet file at all")
    with pytest.raises(FeaturesError, match="cannot read features parquet"):
        StreamedFeatures.from_parquet(tmp_path / "junk.parquet")
    with pytest.raises(FeaturesError, match="does not exist"):
        StreamedFeatures.from_parquet(tmp_path / "absent.parquet")


def test_damaged_data_pages_are_one_clear_error(tmp_path) -> None:
    """The vectors of the second row group are damaged, the index and footer intact: the
    file opens, and the first pass stops with the file and the episode where it broke."""
    feats = _clustered(200, 32, seed=6)
    path = tmp_path / "f.parquet"
    pq.write_table(feats.to_table(), path, row_group_size=64, compression="none")
    chunk = pq.ParquetFile(path).metadata.row_group(1).column(2)
    data = bytearray(path.read_bytes())
    start = chunk.data_page_offset
    data[start : start + 64] = b"\xff" * 64  # the page header of that column chunk
    path.write_bytes(bytes(data))
    stream = StreamedFeatures.from_parquet(path)  # index columns and footer are fine
    first_of_group = int(stream.episode_index[64])
    with pytest.raises(FeaturesError, match=rf"cannot be read near episode {first_of_group}"):
        reduce_features(stream, n_components=4)


def test_store_streams_shards_in_episode_order(tmp_path: Path) -> None:
    reader = open_dataset(make_dataset(tmp_path / "ds", n_episodes=9, with_video=False))
    segments = segment_dataset(reader)
    # a run cut after 4 episodes, resumed: the store holds several shards
    crashing = CountingEncoder(make_encoder("proprio"), fail_after=4)
    with pytest.raises(RuntimeError):
        run_embedding(reader, segments, crashing, store=tmp_path / "run", shard_episodes=2)
    streamed = run_embedding(
        reader, segments, make_encoder("proprio"), store=tmp_path / "run", stream=True
    )
    loaded = run_embedding(reader, segments, make_encoder("proprio"), store=tmp_path / "run")
    feats = streamed.features
    assert isinstance(feats, StreamedFeatures)
    assert len(feats.files) == 3
    np.testing.assert_array_equal(feats.episode_index, loaded.features.episode_index)
    got = np.concatenate([b.copy() for _, b in feats.blocks(5, check=True)])
    np.testing.assert_array_equal(got, loaded.features.values)
    # written block by block, it reads back as the same table
    out = write_features_parquet(feats, tmp_path / "features.parquet", provenance={"x": 1})
    again = SegmentFeatures.from_parquet(out)
    np.testing.assert_array_equal(again.values, loaded.features.values)
    np.testing.assert_array_equal(again.segment_index, loaded.features.segment_index)
    assert b"sieve" in pq.read_schema(out).metadata.popitem()[0]
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]


def test_in_memory_reading_never_combines_chunks() -> None:
    """A column of several chunks (a big file reads as one chunk per row group) is read
    chunk by chunk: no int32 offset limit, and errors still name the right row."""
    feats = _clustered(90, 5, seed=7)
    table = feats.to_table()
    parts = pa.concat_tables([table.slice(0, 40), table.slice(40, 50), table.slice(90)])
    assert parts.column("feature").num_chunks >= 2
    back = SegmentFeatures.from_table(parts)
    np.testing.assert_array_equal(back.values, feats.values)
    rows = table.slice(40).to_pylist()
    rows[7]["feature"] = rows[7]["feature"][:3]
    bad = pa.concat_tables([table.slice(0, 40), pa.Table.from_pylist(rows, schema=table.schema)])
    ep, seg = rows[7]["episode_index"], rows[7]["segment_index"]
    with pytest.raises(FeaturesError, match=f"episode {ep} segment {seg} has 3 values"):
        SegmentFeatures.from_table(bad)


def test_a_sampled_fit_streams_to_the_same_floats(tmp_path, small_blocks) -> None:
    """Axes fitted on a seeded sample: the same for the file streamed from disk and the
    same file in memory, a different sample for another seed, close to the full fit."""
    feats = _clustered(600, 48, seed=3)
    path = _write(feats, tmp_path / "f.parquet", rg=77)
    stream = StreamedFeatures.from_parquet(path)
    a = reduce_features(stream, n_components=16, fit_rows=500, seed=4)
    b = reduce_features(SegmentFeatures.from_parquet(path), n_components=16, fit_rows=500, seed=4)
    np.testing.assert_array_equal(a.z, b.z)
    assert a.fit_rows == 500
    other = reduce_features(feats, n_components=16, fit_rows=500, seed=5)
    assert not np.array_equal(other.z, a.z)
    full = reduce_features(feats, n_components=16)
    # the share of every row's variance the sampled axes explain: below the full fit's
    # (which maximises it), and close to it
    explained = float(a.explained_variance_ratio.sum())
    best = float(full.explained_variance_ratio.sum())
    assert best - 0.02 < explained <= best + 1e-9
    # a fit on every row is the full fit, bit for bit
    every = reduce_features(feats, n_components=16, fit_rows=feats.num_segments, seed=4)
    np.testing.assert_array_equal(every.z, full.z)
    assert every.fit_rows == feats.num_segments


def _many_groups(
    tmp_path: Path, n_episodes: int = 1200, rg: int = 12
) -> tuple[SegmentFeatures, Path]:
    """A file of many small row groups (as a large features file has), in episode order."""
    feats = _clustered(n_episodes, 24, seed=11)
    return feats, _write(feats, tmp_path / "groups.parquet", rg=rg)


def _spy_on_reads(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Record the row groups every ``iter_batches`` call of pyarrow reads."""
    read: list[int] = []
    original = pq.ParquetFile.iter_batches

    def spy(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        read.extend(kwargs.get("row_groups") or range(self.num_row_groups))
        return original(self, *args, **kwargs)

    monkeypatch.setattr(pq.ParquetFile, "iter_batches", spy)
    return read


def test_a_row_group_sample_reads_only_its_groups(tmp_path, monkeypatch) -> None:
    """With enough row groups, a sampled fit reads whole groups spread over the file and
    nothing else; its axes are those of exactly those rows, and close to the full fit."""
    feats, path = _many_groups(tmp_path)
    stream = StreamedFeatures.from_parquet(path)
    n_groups = pq.ParquetFile(path).num_row_groups
    fit_rows = feats.num_segments * 2 // 5
    sample = stream.row_group_sample(fit_rows, seed=3)
    assert sample is not None
    draws = len(sample.groups)
    assert draws >= 64
    assert abs(sample.num_segments - fit_rows) <= 12 * 3  # whole groups of 12 rows
    # one group from each stretch of the file: the drawn groups are never far apart
    firsts = np.array([g.index for g in sample.groups])
    assert np.all(np.diff(firsts) > 0)
    assert np.diff(np.r_[-1, firsts, n_groups]).max() <= 2 * int(np.ceil(n_groups / draws))
    read = _spy_on_reads(monkeypatch)
    rows = np.concatenate([b.copy() for _, b in sample.blocks(100, check=True)])
    assert sorted(read) == sorted(firsts.tolist())
    expected = np.concatenate(
        [feats.values[g.first_row : g.first_row + g.rows] for g in sample.groups]
    )
    np.testing.assert_array_equal(rows, expected)
    # the fit: mean and axes of those rows; every row projected and checked
    read.clear()
    result = reduce_features(stream, n_components=8, fit_rows=fit_rows, seed=3)
    assert result.fit_sample == "row groups"
    assert result.fit_rows == sample.num_segments
    np.testing.assert_allclose(result.mean, expected.mean(axis=0, dtype=np.float64), rtol=1e-6)
    assert result.z.shape == (feats.num_segments, 8)
    assert len(read) == draws + n_groups  # the sample once, then every group once
    full = reduce_features(feats, n_components=8)
    best = float(full.explained_variance_ratio.sum())
    assert best - 0.02 < float(result.explained_variance_ratio.sum()) <= best + 1e-9
    # the same seed draws the same groups, another seed others
    again = stream.row_group_sample(fit_rows, seed=3)
    other = stream.row_group_sample(fit_rows, seed=4)
    assert again is not None
    assert other is not None
    assert [g.index for g in again.groups] == firsts.tolist()
    assert [g.index for g in other.groups] != firsts.tolist()


def test_a_nan_outside_the_row_group_sample_is_still_an_error(tmp_path) -> None:
    """The fit does not read the rows outside its sample, so the projection checks every
    row: a NaN there stops the reduction, naming its episode and segment."""
    feats, path = _many_groups(tmp_path)
    stream = StreamedFeatures.from_parquet(path)
    fit_rows = feats.num_segments * 2 // 5
    sample = stream.row_group_sample(fit_rows, seed=3)
    assert sample is not None
    drawn = {g.index for g in sample.groups}
    skipped = next(g for g in range(pq.ParquetFile(path).num_row_groups) if g not in drawn)
    row = skipped * 12 + 5
    ep, seg = int(feats.episode_index[row]), int(feats.segment_index[row])
    values = feats.values.copy()
    values[row, 3] = np.nan
    d = values.shape[1]
    offsets = pa.array(np.arange(0, values.size + 1, d, dtype=np.int32))
    vectors = pa.ListArray.from_arrays(offsets, pa.array(values.reshape(-1)))
    pq.write_table(feats.to_table().set_column(2, "feature", vectors), path, row_group_size=12)
    with pytest.raises(FeaturesError, match=f"episode {ep} segment {seg} contain NaN or inf"):
        reduce_features(
            StreamedFeatures.from_parquet(path), n_components=8, fit_rows=fit_rows, seed=3
        )


def test_a_row_group_sample_of_a_subset_uses_only_its_rows(tmp_path) -> None:
    feats, path = _many_groups(tmp_path, n_episodes=1500)
    keep = np.arange(0, 1500, 2)
    sub = StreamedFeatures.from_parquet(path).subset(keep)
    ref = feats.subset(keep)
    sample = sub.row_group_sample(ref.num_segments // 2, seed=0)
    assert sample is not None
    rows = np.concatenate([b.copy() for _, b in sample.blocks(64)])
    assert rows.shape[0] == sample.num_segments
    kept = np.isin(feats.episode_index, keep)
    expected = np.concatenate(
        [
            feats.values[g.first_row : g.first_row + g.rows][
                kept[g.first_row : g.first_row + g.rows]
            ]
            for g in sample.groups
        ]
    )
    np.testing.assert_array_equal(rows, expected)
    result = reduce_features(sub, n_components=8, fit_rows=ref.num_segments // 2, seed=0)
    assert result.fit_sample == "row groups"
    assert result.z.shape == (ref.num_segments, 8)


def test_too_few_row_groups_sample_rows_instead(tmp_path) -> None:
    """A file of a few large groups: whole groups would be too coarse a sample, so the fit
    samples rows (reading every group) and says so."""
    feats = _clustered(300, 24, seed=12)
    path = _write(feats, tmp_path / "few.parquet", rg=100)
    stream = StreamedFeatures.from_parquet(path)
    assert stream.row_group_sample(200, seed=0) is None
    result = reduce_features(stream, n_components=8, fit_rows=200, seed=0)
    assert (result.fit_sample, result.fit_rows) == ("segments", 200)
    assert reduce_features(stream, n_components=8).fit_sample == "all"


def test_spread_sample_draws_one_group_per_stretch() -> None:
    from sieve.features._row_groups import spread_sample

    rows = np.full(1000, 30)
    rows[100:200] = 0  # groups without kept rows are never drawn
    picked = spread_sample(rows, target_rows=3000, seed=1)
    assert picked is not None
    assert picked.size == 100  # 3,000 of 27,000 rows: a ninth of the 900 groups holding rows
    assert not np.isin(picked, np.arange(100, 200)).any()
    holding = np.flatnonzero(rows)
    for stratum, group in zip(np.array_split(holding, 100), picked, strict=True):
        assert group in stratum
    np.testing.assert_array_equal(spread_sample(rows, 3000, seed=1), picked)
    assert not np.array_equal(spread_sample(rows, 3000, seed=2), picked)
    # too few draws, or every group: None (sample rows instead)
    assert spread_sample(rows, 1000, seed=1) is None
    assert spread_sample(rows, 27_000, seed=1) is None
    assert spread_sample(np.zeros(5, dtype=np.int64), 10, seed=1) is None


def test_a_footer_whose_names_are_not_utf8_is_one_clear_error(tmp_path) -> None:
    """A flipped byte in a column name of the footer: pyarrow raises UnicodeDecodeError
    when it opens the file; both readers turn it into a FeaturesError naming the file."""
    path = _write(_clustered(20, 4, seed=13), tmp_path / "f.parquet")
    data = bytearray(path.read_bytes())
    at = data.find(b"segment_index", len(data) // 2)  # the schema in the footer
    data[at + 2] = 0xFF  # not valid UTF-8; the string keeps its length
    path.write_bytes(bytes(data))
    for read in (StreamedFeatures.from_parquet, SegmentFeatures.from_parquet):
        with pytest.raises(FeaturesError, match="cannot read features parquet"):
            read(path)


@pytest.mark.parametrize("layout", ["plain", "plain-doubles", "snappy"])
def test_the_projection_centred_while_reading_has_the_in_memory_floats(
    tmp_path, small_blocks, layout
) -> None:
    """The projection has the file subtract the mean while it copies the vectors out of
    their pages (many small pages; doubles rounded to float32 first) or after pyarrow
    decodes them: z has the bits of the in-memory projection, exact and sampled fit.
    (pyarrow ends pages at rows; pages that end inside one: test_plain_pages.)"""
    from sieve.features.table import FEATURES_WRITE_OPTIONS

    feats = _clustered(500, 48, seed=4)
    table = feats.to_table()
    options: dict = {}
    if layout.startswith("plain"):
        options = {**FEATURES_WRITE_OPTIONS, "data_page_size": 512, "write_batch_size": 7}
    if layout == "plain-doubles":
        table = table.set_column(2, "feature", table.column("feature").cast(pa.list_(pa.float64())))
    path = tmp_path / "f.parquet"
    pq.write_table(table, path, row_group_size=61, **options)
    by_threads = {}
    for threads in (1, 2):  # the projection cuts each block into a part per thread
        with threadpool_limits(threads):
            for fit_rows in (None, 400):
                a = reduce_features(
                    StreamedFeatures.from_parquet(path), n_components=16, fit_rows=fit_rows
                )
                b = reduce_features(
                    SegmentFeatures.from_parquet(path), n_components=16, fit_rows=fit_rows
                )
                np.testing.assert_array_equal(a.z, b.z)
                np.testing.assert_array_equal(
                    a.explained_variance_ratio, b.explained_variance_ratio
                )
                by_threads[threads, fit_rows] = a
    for fit_rows in (None, 400):  # BLAS rounds by the cut: close, not the same bits
        one, two = by_threads[1, fit_rows], by_threads[2, fit_rows]
        np.testing.assert_allclose(one.z, two.z, rtol=0, atol=1e-4 * np.abs(one.z).max())
        np.testing.assert_allclose(
            one.explained_variance_ratio, two.explained_variance_ratio, rtol=1e-5
        )

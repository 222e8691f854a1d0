"""SegmentFeatures: validation with clear errors, parquet round trip."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from sieve.errors import FeaturesError
from sieve.features.table import SegmentFeatures


def test_sorts_rows_and_exposes_episode_views():
    values = np.arange(12, dtype=np.float64).reshape(6, 2)
    f = SegmentFeatures.from_arrays(values, [4, 0, 0, 4, 9, 4], [0, 1, 0, 1, 0, 2])
    assert f.values.dtype == np.float32
    assert f.episode_index.tolist() == [0, 0, 4, 4, 4, 9]
    assert f.segment_index.tolist() == [0, 1, 0, 1, 2, 0]
    assert f.episodes.tolist() == [0, 4, 9]
    assert f.lengths.tolist() == [2, 3, 1]
    assert f.offsets.tolist() == [0, 2, 5, 6]
    np.testing.assert_array_equal(f.episode_rows(4), [[0, 1], [6, 7], [10, 11]])
    assert (f.num_segments, f.dim, f.num_episodes) == (6, 2, 3)


def test_parquet_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    f = SegmentFeatures.from_arrays(rng.normal(size=(5, 3)), [0, 0, 1, 2, 2], [0, 1, 0, 0, 1])
    path = f.to_parquet(tmp_path / "sub" / "features.parquet")
    g = SegmentFeatures.from_parquet(path)
    np.testing.assert_array_equal(g.values, f.values)
    np.testing.assert_array_equal(g.episode_index, f.episode_index)
    schema = pq.read_schema(path)
    assert schema.names == ["episode_index", "segment_index", "feature"]
    assert not list(tmp_path.glob("sub/.*tmp*"))


def test_parquet_written_elsewhere_with_doubles_and_shuffled_rows(tmp_path):
    table = pa.table(
        {
            "episode_index": pa.array([1, 0, 1], pa.int32()),
            "segment_index": pa.array([1, 0, 0], pa.int32()),
            "feature": pa.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]], pa.list_(pa.float64())),
            "extra": pa.array(["a", "b", "c"]),
        }
    )
    pq.write_table(table, tmp_path / "f.parquet")
    f = SegmentFeatures.from_parquet(tmp_path / "f.parquet")
    np.testing.assert_array_equal(f.values, [[3, 4], [5, 6], [1, 2]])


@pytest.mark.parametrize(
    ("episode", "segment", "match"),
    [
        ([0, 0], [0, 0], r"episode 0 segment 0 appears more than once"),
        ([0, 0], [0, 2], r"episode 0 has segment indices \[0, 2\].*missing: \[1\]"),
        ([3, 3], [1, 2], r"episode 3 has segment indices \[1, 2\].*missing: \[0\]"),
        # a damaged index (a flipped high bit): named at once, not a set of 2**40 numbers
        ([0, 0], [0, 2**40], r"episode 0 has segment indices .*missing: \[1, 2, 3, 4, 5"),
        ([0, -1], [0, 0], r"episode_index must be >= 0"),
        ([0.5, 1], [0, 0], r"episode_index must hold integers"),
    ],
)
def test_bad_indices(episode, segment, match):
    with pytest.raises(FeaturesError, match=match):
        SegmentFeatures.from_arrays(np.zeros((2, 3)), episode, segment)


def test_nan_and_inf_name_the_segment():
    v = np.zeros((3, 2))
    v[2, 1] = np.inf
    with pytest.raises(FeaturesError, match=r"episode 5 segment 1 contain NaN or inf"):
        SegmentFeatures.from_arrays(v, [4, 5, 5], [0, 0, 1])
    v[2, 1] = np.nan
    with pytest.raises(FeaturesError, match=r"episode 5 segment 1 contain NaN or inf"):
        SegmentFeatures.from_arrays(v, [4, 5, 5], [0, 0, 1])


def test_ragged_empty_and_shape_errors(tmp_path):
    with pytest.raises(FeaturesError, match=r"ragged features: row 1 has shape \(1,\)"):
        SegmentFeatures.from_arrays([[1.0, 2.0], [1.0]], [0, 0], [0, 1])
    with pytest.raises(FeaturesError, match="empty"):
        SegmentFeatures.from_arrays(np.zeros((0, 4)), [], [])
    with pytest.raises(FeaturesError, match="one entry per segment"):
        SegmentFeatures.from_arrays(np.zeros((3, 4)), [0, 0], [0, 1])
    table = pa.table(
        {
            "episode_index": [0, 0, 1],
            "segment_index": [0, 1, 0],
            "feature": [[1.0, 2.0], [1.0, 2.0, 3.0], [0.0, 0.0]],
        }
    )
    pq.write_table(table, tmp_path / "ragged.parquet")
    with pytest.raises(FeaturesError, match=r"ragged features: episode 0 segment 1 has 3 values"):
        SegmentFeatures.from_parquet(tmp_path / "ragged.parquet")
    pq.write_table(table.slice(0, 0), tmp_path / "empty.parquet")
    with pytest.raises(FeaturesError, match="is empty"):
        SegmentFeatures.from_parquet(tmp_path / "empty.parquet")
    pq.write_table(table.drop(["segment_index"]), tmp_path / "nocol.parquet")
    with pytest.raises(FeaturesError, match=r"lacks the column\(s\) \['segment_index'\]"):
        SegmentFeatures.from_parquet(tmp_path / "nocol.parquet")
    with pytest.raises(FeaturesError, match="does not exist"):
        SegmentFeatures.from_parquet(tmp_path / "missing.parquet")
    nulls = pa.table(
        {"episode_index": [0, 1], "segment_index": [0, 0], "feature": [[1.0, None], [1.0, 2.0]]}
    )
    pq.write_table(nulls, tmp_path / "nulls.parquet")
    with pytest.raises(FeaturesError, match="episode 0 segment 0 has a null value"):
        SegmentFeatures.from_parquet(tmp_path / "nulls.parquet")


def test_check_episodes():
    f = SegmentFeatures.from_arrays(np.ones((2, 2)), [0, 2], [0, 0])
    f.check_episodes([0, 2])
    with pytest.raises(FeaturesError, match=r"no features for episode\(s\) \[1\]"):
        f.check_episodes([0, 1, 2])
    with pytest.raises(FeaturesError, match=r"features for episode\(s\) \[2\] that are not"):
        f.check_episodes([0])


def test_wide_features_switch_to_64_bit_offsets(tmp_path, monkeypatch):
    # past 2^31 values a list<float> column's int32 offsets would wrap negative; the
    # threshold is lowered here so that the switch can be tested on a small table
    import sieve.features.table as features_module

    monkeypatch.setattr(features_module, "_INT32_OFFSETS_MAX", 50)
    rng = np.random.default_rng(0)
    f = SegmentFeatures.from_arrays(
        rng.normal(size=(12, 8)).astype(np.float32),
        np.repeat(np.arange(4), 3),
        np.tile(np.arange(3), 4),
    )
    table = f.to_table()
    assert pa.types.is_large_list(table.schema.field("feature").type)
    back = SegmentFeatures.from_parquet(f.to_parquet(tmp_path / "wide.parquet"))
    np.testing.assert_array_equal(back.values, f.values)
    np.testing.assert_array_equal(back.episode_index, f.episode_index)

"""The embedding store: reuse, resume after an interruption, --force, chunked reading."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from encoder_helpers import CountingEncoder, save_tiny_vjepa2
from factories import make_dataset
from sieve.encoders import make_encoder
from sieve.encoders.embed import run_embedding, spans_by_episode
from sieve.encoders.store import EmbeddingStore, segmentation_hash
from sieve.errors import EncoderError
from sieve.io.dispatch import open_dataset
from sieve.stages.segmentation import SegmentationConfig, segment_dataset


@pytest.fixture(scope="module")
def reader(tmp_path_factory: pytest.TempPathFactory):
    root = make_dataset(tmp_path_factory.mktemp("ds") / "ds", n_episodes=7, with_video=False)
    return open_dataset(root)


@pytest.fixture(scope="module")
def segments(reader):
    return segment_dataset(reader)


def _shard_episodes(store: EmbeddingStore) -> list[set[int]]:
    return [
        set(pq.read_table(p, columns=["episode_index"]).column(0).to_numpy().tolist())
        for p in store.shard_paths()
    ]


def test_rerun_reuses_and_force_recomputes(tmp_path: Path, reader, segments) -> None:
    first = CountingEncoder(make_encoder("proprio"))
    a = run_embedding(reader, segments, first, store=tmp_path, shard_episodes=3)
    assert first.calls == list(range(7))
    assert [len(s) for s in _shard_episodes(a.store)] == [3, 3, 1]

    again = CountingEncoder(make_encoder("proprio"))
    b = run_embedding(reader, segments, again, store=tmp_path)
    assert again.calls == []
    assert b.reused_episodes == 7
    assert b.computed_episodes == 0
    np.testing.assert_array_equal(a.features.values, b.features.values)

    forced = CountingEncoder(make_encoder("proprio"))
    c = run_embedding(reader, segments, forced, store=tmp_path, force=True)
    assert forced.calls == list(range(7))
    assert len(c.store.shard_paths()) == 1  # the old shards are gone
    np.testing.assert_array_equal(a.features.values, c.features.values)


def test_interrupted_run_resumes_without_loss_or_repeats(tmp_path: Path, reader, segments) -> None:
    reference = run_embedding(reader, segments, make_encoder("proprio")).features

    crashing = CountingEncoder(make_encoder("proprio"), fail_after=4)
    with pytest.raises(RuntimeError, match="simulated crash before episode 4"):
        run_embedding(reader, segments, crashing, store=tmp_path, shard_episodes=3)
    assert crashing.calls == [0, 1, 2, 3]
    store = EmbeddingStore.open(
        tmp_path,
        dataset_fingerprint=reader.fingerprint(),
        encoder_name="proprio",
        encoder_settings=crashing.settings,
        spans=spans_by_episode(segments),
    )
    assert store.done_episodes() == {0, 1, 2, 3}  # finished episodes were kept

    resumed = CountingEncoder(make_encoder("proprio"))
    res = run_embedding(reader, segments, resumed, store=tmp_path, shard_episodes=3)
    assert resumed.calls == [4, 5, 6]  # nothing embedded twice
    assert res.reused_episodes == 4
    assert res.computed_episodes == 3
    shards = _shard_episodes(res.store)
    assert sum(len(s) for s in shards) == 7
    assert set().union(*shards) == set(range(7))
    np.testing.assert_array_equal(res.features.episode_index, reference.episode_index)
    np.testing.assert_array_equal(res.features.segment_index, reference.segment_index)
    np.testing.assert_array_equal(res.features.values, reference.values)


def test_interrupted_clip_encoder_resumes(tmp_path: Path) -> None:
    reader = open_dataset(make_dataset(tmp_path / "ds", n_episodes=6))
    segments = segment_dataset(reader)
    ckpt = save_tiny_vjepa2(tmp_path / "tiny")
    reference = run_embedding(reader, segments, make_encoder("vjepa2", model_path=ckpt)).features

    def instrument(enc, fail_on_call=None):
        decoded: list[int] = []
        load, encode = enc.load_clips, enc.encode_clips
        calls = [0]

        def load_clips(rd, ep, spans):
            decoded.append(ep)
            return load(rd, ep, spans)

        def encode_clips(clips):
            calls[0] += 1
            if calls[0] == fail_on_call:
                raise KeyboardInterrupt  # e.g. Ctrl-C in the middle of a run
            return encode(clips)

        enc.load_clips, enc.encode_clips = load_clips, encode_clips
        return decoded

    crashing = make_encoder("vjepa2", model_path=ckpt, batch_size=3)  # one episode per batch
    instrument(crashing, fail_on_call=4)
    with pytest.raises(KeyboardInterrupt):
        run_embedding(reader, segments, crashing, store=tmp_path / "run", shard_episodes=1)
    resumed = make_encoder("vjepa2", model_path=ckpt, batch_size=3)
    decoded = instrument(resumed)
    res = run_embedding(reader, segments, resumed, store=tmp_path / "run", shard_episodes=1)
    assert res.reused_episodes == 3
    assert sorted(decoded) == [3, 4, 5]  # only the unfinished episodes are read again
    np.testing.assert_allclose(res.features.values, reference.values, rtol=1e-5, atol=1e-6)

    # A rerun with everything in the store never loads the model weights.
    reuse = make_encoder("vjepa2", model_path=ckpt, batch_size=3)
    again = run_embedding(reader, segments, reuse, store=tmp_path / "run")
    assert again.reused_episodes == 6
    assert reuse._model is None
    np.testing.assert_array_equal(again.features.values, res.features.values)


def test_key_depends_on_settings_and_segmentation(tmp_path: Path, reader, segments) -> None:
    a = run_embedding(reader, segments, make_encoder("proprio"), store=tmp_path)
    b = run_embedding(reader, segments, make_encoder("proprio", columns=["action"]), store=tmp_path)
    other = segment_dataset(reader, SegmentationConfig(min_hold=50))
    c = run_embedding(reader, other, make_encoder("proprio"), store=tmp_path)
    assert len({a.store.path, b.store.path, c.store.path}) == 3
    assert segmentation_hash(spans_by_episode(segments)) != segmentation_hash(
        spans_by_episode(other)
    )
    assert (a.store.path / "key.json").is_file()


def test_half_written_shard_is_ignored(tmp_path: Path, reader, segments) -> None:
    res = run_embedding(reader, segments, make_encoder("proprio"), store=tmp_path)
    stray = res.store.path / "shard-000009-deadbeef.parquet.tmp"
    stray.write_bytes(b"PAR1 truncated")
    again = CountingEncoder(make_encoder("proprio"))
    out = run_embedding(reader, segments, again, store=tmp_path)
    assert again.calls == []
    assert not stray.exists()
    np.testing.assert_array_equal(out.features.values, res.features.values)


def test_iter_chunks_streams_every_row(tmp_path: Path, reader, segments) -> None:
    res = run_embedding(reader, segments, make_encoder("proprio"), store=tmp_path, shard_episodes=2)
    chunks = list(res.store.iter_chunks())
    assert len(chunks) == 4
    ep = np.concatenate([c[0] for c in chunks])
    values = np.concatenate([c[2] for c in chunks])
    assert len(ep) == segments.num_rows
    order = np.lexsort((np.concatenate([c[1] for c in chunks]), ep))
    np.testing.assert_array_equal(values[order], res.features.values)


def test_writing_an_episode_twice_is_refused(tmp_path: Path, reader, segments) -> None:
    res = run_embedding(reader, segments, make_encoder("proprio"), store=tmp_path)
    with pytest.raises(EncoderError, match=r"episodes \[0\] are already in the store"):
        res.store.write_shard({0: np.zeros((1, 3), np.float32)})


def _flip_feature_byte(shard: Path) -> None:
    """Flip one bit in the middle of the feature column's data page (its CRC then fails)."""
    column = pq.ParquetFile(shard).metadata.row_group(0).column(2)
    assert column.path_in_schema.startswith("feature")
    data = bytearray(shard.read_bytes())
    data[column.data_page_offset + column.total_compressed_size // 2] ^= 0x10
    shard.write_bytes(bytes(data))


@pytest.mark.parametrize("stream", [False, True])
def test_damaged_shard_is_recomputed_on_resume(
    tmp_path: Path, reader, segments, caplog: pytest.LogCaptureFixture, stream: bool
) -> None:
    clean = run_embedding(reader, segments, make_encoder("proprio")).features
    first = run_embedding(
        reader, segments, make_encoder("proprio"), store=tmp_path, shard_episodes=3
    )
    shard = first.store.shard_paths()[1]  # episodes 3, 4, 5
    _flip_feature_byte(shard)
    with pytest.raises(OSError, match="CRC"):  # the damage is real: pyarrow notices it
        pq.ParquetFile(shard, page_checksum_verification=True).read()

    again = CountingEncoder(make_encoder("proprio"))
    with caplog.at_level("WARNING", logger="sieve.encoders.store"):
        res = run_embedding(reader, segments, again, store=tmp_path, stream=stream)
    assert again.calls == [3, 4, 5]  # only the damaged shard's episodes
    assert res.reused_episodes == 4
    assert not shard.exists()
    warned = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert warned == [
        f"embedding shard {shard.name} is damaged (CRC mismatch); recomputing its 3 episodes"
        " (3, 4, 5)"
    ]
    features = res.features
    np.testing.assert_array_equal(features.episode_index, clean.episode_index)
    np.testing.assert_array_equal(features.segment_index, clean.segment_index)
    if stream:  # read block by block, the pages' CRCs checked
        values = np.empty_like(clean.values)
        for positions, block in features.blocks(5, check=True):
            values[positions] = block
    else:
        values = features.values
    np.testing.assert_array_equal(values, clean.values)


def test_empty_shard_is_recomputed(tmp_path: Path, reader, segments, caplog) -> None:
    first = run_embedding(
        reader, segments, make_encoder("proprio"), store=tmp_path, shard_episodes=4
    )
    shard = first.store.shard_paths()[0]
    shard.write_bytes(b"")
    again = CountingEncoder(make_encoder("proprio"))
    with caplog.at_level("WARNING", logger="sieve.encoders.store"):
        res = run_embedding(reader, segments, again, store=tmp_path)
    assert again.calls == [0, 1, 2, 3]
    assert "is damaged (empty (0 bytes)); recomputing its episodes" in caplog.text
    np.testing.assert_array_equal(res.features.values, first.features.values)


def _loop_hash(spans: dict) -> str:
    """The segmentation hash as a loop over episodes computes it."""
    import hashlib

    h = hashlib.sha256()
    for ep in sorted(spans):
        arr = np.asarray(spans[ep], dtype=np.int64).reshape(-1, 2)
        h.update(np.int64(ep).tobytes() + np.int64(len(arr)).tobytes() + arr.tobytes())
    return h.hexdigest()[:16]


def test_segmentation_hash_is_the_loop_hash(segments) -> None:
    spans = spans_by_episode(segments)
    assert segmentation_hash(spans) == _loop_hash(dict(spans))
    odd = {5: [(0, 3), (3, 9)], 1: [(0, 4)], 7: [], 2: [(2, 5), (5, 6), (6, 8)]}
    assert segmentation_hash(odd) == _loop_hash(odd)


def test_blocks_are_cut_into_shards_of_the_asked_size(tmp_path: Path, reader, segments) -> None:
    plain = run_embedding(reader, segments, make_encoder("proprio")).features
    stored = run_embedding(
        reader, segments, make_encoder("proprio"), store=tmp_path, shard_episodes=3
    )
    assert [sorted(s) for s in _shard_episodes(stored.store)] == [[0, 1, 2], [3, 4, 5], [6]]
    assert stored.computed_episodes == 7
    assert stored.computed_segments == len(plain.values)
    np.testing.assert_array_equal(stored.features.values, plain.values)
    np.testing.assert_array_equal(stored.features.episode_index, plain.episode_index)
    np.testing.assert_array_equal(stored.features.segment_index, plain.segment_index)
    streamed = run_embedding(
        reader, segments, make_encoder("proprio"), store=tmp_path, stream=True
    ).features
    np.testing.assert_array_equal(streamed.episode_index, plain.episode_index)


def test_a_block_written_twice_is_refused(tmp_path: Path, reader, segments) -> None:
    res = run_embedding(reader, segments, make_encoder("proprio"), store=tmp_path)
    rows = res.features.values[:2]
    with pytest.raises(EncoderError, match=r"episodes \[0\] are already in the store"):
        res.store.write_block(np.array([0]), np.array([2]), rows)
    with pytest.raises(EncoderError, match="must be increasing"):
        res.store.write_block(np.array([9, 8]), np.array([1, 1]), rows)


@pytest.mark.parametrize("shard_episodes", [3, 64])
def test_kept_features_come_from_memory_and_fill_the_store(
    tmp_path: Path, reader, segments, monkeypatch: pytest.MonkeyPatch, shard_episodes: int
) -> None:
    """With ``keep_bytes`` a run that computes every episode returns its features from
    memory (nothing read back from the shards), the same floats as streaming them, and
    leaves a whole store behind: a rerun reuses every episode."""
    plain = run_embedding(reader, segments, make_encoder("proprio")).features

    def no_reading(*args, **kwargs):
        raise AssertionError("the store was read back")

    with monkeypatch.context() as m:
        for name in ("stream_features", "to_features", "iter_chunks"):
            m.setattr(EmbeddingStore, name, no_reading)
        kept = run_embedding(
            reader,
            segments,
            make_encoder("proprio"),
            store=tmp_path,
            stream=True,
            shard_episodes=shard_episodes,
            keep_bytes=1 << 30,
        )
    assert kept.computed_episodes == 7
    assert kept.reused_episodes == 0
    np.testing.assert_array_equal(kept.features.values, plain.values)
    np.testing.assert_array_equal(kept.features.episode_index, plain.episode_index)
    np.testing.assert_array_equal(kept.features.segment_index, plain.segment_index)
    assert set().union(*_shard_episodes(kept.store)) == set(range(7))

    again = CountingEncoder(make_encoder("proprio"))
    streamed = run_embedding(
        reader, segments, again, store=tmp_path, stream=True, keep_bytes=1 << 30
    )
    assert again.calls == []
    assert streamed.reused_episodes == 7
    rows = np.concatenate([b for _, b in streamed.features.blocks(1000)])
    np.testing.assert_array_equal(rows, plain.values)


def test_features_over_keep_bytes_stream_from_the_store(tmp_path: Path, reader, segments) -> None:
    plain = run_embedding(reader, segments, make_encoder("proprio")).features
    res = run_embedding(
        reader, segments, make_encoder("proprio"), store=tmp_path, stream=True,
        keep_bytes=plain.values.nbytes - 1,
    )  # fmt: skip
    assert type(res.features).__name__ == "StreamedFeatures"
    res = run_embedding(
        reader, segments, make_encoder("proprio"), store=tmp_path / "b", stream=True,
        keep_bytes=plain.values.nbytes,
    )  # fmt: skip
    assert type(res.features).__name__ == "SegmentFeatures"


def test_interrupted_kept_run_resumes_from_the_store(tmp_path: Path, reader, segments) -> None:
    """An interrupted run that held its features in memory kept its finished shards; the
    rerun computes only the rest and reads the reused ones from the store."""
    reference = run_embedding(reader, segments, make_encoder("proprio")).features
    crashing = CountingEncoder(make_encoder("proprio"), fail_after=4)
    with pytest.raises(RuntimeError, match="simulated crash before episode 4"):
        run_embedding(
            reader, segments, crashing, store=tmp_path, shard_episodes=2, keep_bytes=1 << 30
        )
    resumed = CountingEncoder(make_encoder("proprio"))
    res = run_embedding(
        reader, segments, resumed, store=tmp_path, shard_episodes=2, keep_bytes=1 << 30
    )
    assert resumed.calls == [4, 5, 6]
    assert res.reused_episodes == 4
    np.testing.assert_array_equal(res.features.values, reference.values)
    np.testing.assert_array_equal(res.features.episode_index, reference.episode_index)

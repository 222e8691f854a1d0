"""`sieve select DATASET --out DIR` keeps the features it computes in memory.

They go to the PCA from memory while the embedding store in DIR is still written for a
rerun or a resume; the selection is the one of streaming them back from the store."""

from __future__ import annotations

from pathlib import Path

import pyarrow.parquet as pq
import pytest

from factories import make_dataset
from sieve.cli import main
from sieve.encoders.store import EmbeddingStore


def _select(root: Path, out: Path) -> None:
    argv = ["select", str(root), "--budget", "0.5", "--method", "sieve", "--out", str(out)]
    assert main([*argv, "--no-progress"]) == 0


def _run_files(out: Path) -> dict[str, object]:
    return {
        "selection.json": (out / "selection.json").read_text(),
        "episodes": pq.read_table(out / "episodes.parquet"),
        "segments": pq.read_table(out / "segments.parquet"),
    }


def _no_reading(*args: object, **kwargs: object) -> None:
    raise AssertionError("the features were read back from the embedding store")


def test_select_keeps_features_in_memory_with_the_streamed_selection(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = make_dataset(tmp_path / "ds", n_episodes=40, with_video=False, seed=3)
    with monkeypatch.context() as m:  # a fresh run never reads its store
        for name in ("stream_features", "to_features", "iter_chunks"):
            m.setattr(EmbeddingStore, name, _no_reading)
        _select(root, tmp_path / "kept")
    with monkeypatch.context() as m:  # the features streamed from the store, as before
        m.setattr("sieve.pipeline.run.KEEP_FEATURES_BYTES", 0)
        _select(root, tmp_path / "streamed")
    kept = _run_files(tmp_path / "kept")
    assert kept == _run_files(tmp_path / "streamed")

    # The store was written in full: a rerun in the same folder reuses every episode.
    shards = sorted((tmp_path / "kept" / "embeddings").glob("*/shard-*.parquet"))
    assert shards
    stored = pq.read_table(shards).column("episode_index").to_numpy()
    assert sorted(set(stored.tolist())) == list(range(40))
    with monkeypatch.context() as m:
        m.setattr("sieve.encoders.proprio.ProprioEncoder.encode_blocks", _no_reading)
        m.setattr("sieve.encoders.proprio.ProprioEncoder.encode_episode", _no_reading)
        _select(root, tmp_path / "kept")
    assert _run_files(tmp_path / "kept") == kept

"""--engine ray on a local 2-CPU Ray: same features as the local engine, same store."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from encoder_helpers import corrupt_episode_video, save_tiny_vjepa2
from factories import make_dataset
from sieve.encoders import make_encoder
from sieve.encoders.embed import run_embedding
from sieve.encoders.ray_engine import RayEngine
from sieve.errors import ConfigError
from sieve.io.dispatch import open_dataset
from sieve.stages.segmentation import segment_dataset

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def ray_local():
    import ray

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_vjepa2_on_ray_matches_local_with_skip_bad(tmp_path: Path, ray_local) -> None:
    ckpt = save_tiny_vjepa2(tmp_path / "tiny")
    root = make_dataset(tmp_path / "ds", version="v2.1", n_episodes=5)
    corrupt_episode_video(root, 3)
    reader = open_dataset(root)
    segments = segment_dataset(reader)

    def enc():
        return make_encoder("vjepa2", model_path=ckpt, device="cpu", batch_size=4)

    local = run_embedding(reader, segments, enc(), skip_bad=True)
    engine = RayEngine(num_actors=1, actor_num_cpus=0.5, episodes_per_task=2)
    dist = run_embedding(
        reader,
        segments,
        enc(),
        engine=engine,
        skip_bad=True,
        store=tmp_path / "run",
        shard_episodes=2,
    )
    assert sorted(dist.skipped) == sorted(local.skipped) == [3]
    assert "episode 3" in dist.skipped[3]
    np.testing.assert_array_equal(dist.features.episode_index, local.features.episode_index)
    np.testing.assert_array_equal(dist.features.segment_index, local.features.segment_index)
    np.testing.assert_allclose(dist.features.values, local.features.values, rtol=1e-5, atol=1e-6)
    assert dist.computed_episodes == 4
    # The store the Ray run wrote is reused by a local rerun (the bad episode is tried again).
    again = run_embedding(reader, segments, enc(), store=tmp_path / "run", skip_bad=True)
    assert again.computed_episodes == 0
    assert again.reused_episodes == 4
    assert sorted(again.skipped) == [3]


def test_proprio_on_ray_matches_local(tmp_path: Path, ray_local) -> None:
    reader = open_dataset(make_dataset(tmp_path / "ds", n_episodes=6, with_video=False))
    segments = segment_dataset(reader)
    local = run_embedding(reader, segments, make_encoder("proprio")).features
    dist = run_embedding(
        reader, segments, make_encoder("proprio"), engine=RayEngine(episodes_per_task=2)
    ).features
    np.testing.assert_array_equal(dist.values, local.values)


def test_engine_options_validated() -> None:
    with pytest.raises(ConfigError, match="actor_num_cpus must be > 0, got 0"):
        RayEngine(actor_num_cpus=0)
    with pytest.raises(ConfigError, match="num_actors must be >= 1"):
        RayEngine(num_actors=0)

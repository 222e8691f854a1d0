"""The benchmark's policy cache holds plain tensors and loads with weights_only=True: a
cache file copied from elsewhere cannot run code when a benchmark reuses it."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the benchmark's policies need torch (the dev extra)")

from sieve.bench.policy import BCPolicy, DemoArrays, PolicyCacheError, train_bc_policy  # noqa: E402


def test_policy_round_trip_and_refuses_pickled_code(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    demos = DemoArrays(
        states=rng.normal(size=(64, 5)).astype(np.float32),
        task_ids=rng.integers(0, 2, 64),
        actions=rng.normal(size=(64, 4)).astype(np.float32),
        num_tasks=2,
    )
    policy = train_bc_policy(demos, steps=5, batch_size=16, hidden=(8,), seed=0)
    path = tmp_path / "p.pt"
    policy.save(path)
    again = BCPolicy.load(path)
    state = rng.normal(size=5).astype(np.float32)
    np.testing.assert_allclose(again.act(state, 1), policy.act(state, 1), rtol=1e-6)

    marker = tmp_path / "ran"

    class Payload:
        def __reduce__(self):  # what a hostile cache file would carry
            return (marker.write_text, ("code ran",))

    evil = tmp_path / "evil.pt"
    with open(evil, "wb") as fh:
        pickle.dump({"state_dict": Payload()}, fh)
    with pytest.raises(PolicyCacheError, match="delete it to retrain"):
        BCPolicy.load(evil)
    assert not marker.exists()

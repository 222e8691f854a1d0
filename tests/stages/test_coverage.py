"""The coverage order inside a bucket (facility location, SIEVE+): what it picks, how it
treats near-duplicates and flagged episodes, agreement with a plain greedy, and the
method end to end on a dataset written here."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from factories import make_dataset
from sieve.cli import main
from sieve.errors import ConfigError
from sieve.pipeline.run import SelectConfig
from sieve.stages.coverage import coverage_ranks
from sieve.stages.within_bucket import rank_within_buckets


def _modes(sizes: list[int], dim: int = 8, spread: float = 0.05, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    centers = rng.normal(size=(len(sizes), dim)) * 3
    return np.concatenate(
        [c + spread * rng.normal(size=(s, dim)) for c, s in zip(centers, sizes, strict=True)]
    )


def _medoid_rank(x: np.ndarray, bucket: np.ndarray) -> np.ndarray:
    offsets = np.arange(x.shape[0] + 1, dtype=np.int64)
    return rank_within_buckets(x.astype(np.float32), offsets, bucket).rank


def _plain_greedy(x: np.ndarray, picks: int, rank: np.ndarray) -> list[int]:
    """Reference: facility location by the plain greedy over the full similarity matrix
    (equal gains: the episode earlier in medoid ``rank`` order)."""
    u = x / np.linalg.norm(x, axis=1, keepdims=True)
    sims = u @ u.T + 1.0
    cover = np.zeros(len(x))
    chosen: list[int] = []
    for _ in range(picks):
        gains = np.maximum(sims - cover, 0.0).sum(axis=1)
        gains[chosen] = -1.0
        best = int(np.lexsort((rank, -np.round(gains, 10)))[0])
        chosen.append(best)
        cover = np.maximum(cover, sims[best])
    return chosen


def test_coverage_takes_one_episode_per_mode_where_the_medoid_order_does_not() -> None:
    x = _modes([20, 10, 5])  # one bucket, one segment per episode
    n = len(x)
    bucket = np.zeros(n, dtype=np.int64)
    rank = _medoid_rank(x, bucket)
    offsets = np.arange(n + 1, dtype=np.int64)
    new = coverage_ranks(x, offsets, bucket, rank, np.full(n, 3))
    mode = np.repeat([0, 1, 2], [20, 10, 5])
    assert sorted(mode[np.argsort(new)[:3]]) == [0, 1, 2]
    assert set(mode[np.argsort(rank)[:3]]) == {0}  # the paper's order: all from the big mode
    assert np.argsort(new)[0] == np.argsort(rank)[0]  # the first pick is the medoid
    assert sorted(new.tolist()) == list(range(n))  # still a permutation of the bucket


@pytest.mark.parametrize(("n", "picks"), [(60, 25), (400, 150)])
def test_greedy_matches_the_plain_greedy(n: int, picks: int) -> None:
    # 60: the small-bucket path; 400: running gains updated pick by pick
    rng = np.random.default_rng(3)
    x = rng.normal(size=(n, 5))
    bucket = np.zeros(n, dtype=np.int64)
    rank = _medoid_rank(x, bucket)
    new = coverage_ranks(x, np.arange(n + 1), bucket, rank, np.full(n, picks))
    assert np.argsort(new)[:picks].tolist() == _plain_greedy(x, picks, rank)


def test_near_duplicates_of_a_kept_episode_come_later() -> None:
    rng = np.random.default_rng(1)
    base = rng.normal(size=(6, 10))
    x = np.concatenate([base, base + 1e-4 * rng.normal(size=base.shape)])  # 6 pairs
    n = len(x)
    bucket = np.zeros(n, dtype=np.int64)
    new = coverage_ranks(x, np.arange(n + 1), bucket, _medoid_rank(x, bucket), np.full(n, 6))
    kept = np.argsort(new)[:6]
    assert sorted(kept % 6) == list(range(6))  # one of each pair, never both


def test_flagged_episodes_are_neither_picked_nor_covered_first() -> None:
    x = _modes([10, 10])
    n = len(x)
    bucket = np.zeros(n, dtype=np.int64)
    rank = _medoid_rank(x, bucket)
    flagged = np.zeros(n, dtype=bool)
    flagged[10:] = True  # the whole second mode is flagged
    new = coverage_ranks(x, np.arange(n + 1), bucket, rank, np.full(n, 4), last=flagged)
    assert set(np.argsort(new)[:10]) == set(range(10))  # unflagged first
    assert set(np.argsort(new)[10:]) == set(range(10, 20))
    # without the flags the second mode gets a pick among the first two
    free = coverage_ranks(x, np.arange(n + 1), bucket, rank, np.full(n, 4))
    assert {int(i) // 10 for i in np.argsort(free)[:2]} == {0, 1}


def test_buckets_whose_quota_decides_nothing_keep_the_medoid_order_and_runs_repeat() -> None:
    x = _modes([8, 8, 8], seed=2)
    n = len(x)
    bucket = np.repeat([0, 1, 2], 8)
    rank = _medoid_rank(x, bucket)
    quota = np.repeat([1, 8, 3], 8)  # the medoid only; the whole bucket; a real choice
    new = coverage_ranks(x, np.arange(n + 1), bucket, rank, quota)
    assert new[:16].tolist() == rank[:16].tolist()
    assert sorted(new[16:].tolist()) == list(range(8))
    again = coverage_ranks(x, np.arange(n + 1), bucket, rank, quota)
    assert again.tolist() == new.tolist()


def test_large_buckets_are_covered_through_a_seeded_client_sample() -> None:
    x = _modes([300, 200, 100], seed=4)
    n = len(x)
    bucket = np.zeros(n, dtype=np.int64)
    rank = _medoid_rank(x, bucket)
    a = coverage_ranks(x, np.arange(n + 1), bucket, rank, np.full(n, 50), max_clients=64, seed=7)
    b = coverage_ranks(x, np.arange(n + 1), bucket, rank, np.full(n, 50), max_clients=64, seed=7)
    assert a.tolist() == b.tolist()
    assert sorted(a.tolist()) == list(range(n))
    mode = np.repeat([0, 1, 2], [300, 200, 100])
    assert set(mode[np.argsort(a)[:3]]) == {0, 1, 2}
    # at most max_clients places come from the greedy; the rest keep their medoid order
    rest = np.argsort(a)[64:]
    assert np.all(np.diff(rank[rest]) > 0)
    with pytest.raises(ValueError, match="max_clients"):
        coverage_ranks(x, np.arange(n + 1), bucket, rank, np.full(n, 5), max_clients=0)


def test_config_names_and_the_dedup_conflict() -> None:
    cfg = SelectConfig.from_options(
        task_scope=True, min_support=0.05, quality=3.0, within="coverage"
    )
    assert cfg.method_name == "sieve-plus-order"
    assert SelectConfig.from_options(within="coverage").method_name == "sieve-within-coverage"
    with pytest.raises(ConfigError, match=r"dedup \(--dedup\) re-orders the medoid .* with within"):
        SelectConfig.from_options(dedup=0.25, within="coverage")


def test_sieve_plus_coverage_end_to_end(tmp_path: Path) -> None:
    root = make_dataset(
        tmp_path / "ds",
        version="v3.0",
        n_episodes=24,
        lengths=[30] * 24,
        gripper=[[] for _ in range(12)] + [[10, 20] for _ in range(12)],
        with_video=False,
        tasks=["task A"] * 12 + ["task B"] * 12,
    )
    before = {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}
    out = tmp_path / "out"
    argv = ["select", str(root), "--budget", "0.5", "--k", "3", "--method",
            "sieve-plus", "--out", str(out), "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    doc = json.loads((out / "selection.json").read_text())
    assert doc["method"] == "sieve-plus"
    assert doc["config"]["within"] == "coverage"
    assert {row["task"]: row["selected"] for row in doc["tasks"]} == {"task A": 6, "task B": 6}
    table = pq.read_table(out / "episodes.parquet").to_pandas()
    assert int(table["selected"].sum()) == 12
    assert (table["rank"] < table["bucket_budget"]).equals(table["selected"])
    assert {p: p.read_bytes() for p in root.rglob("*") if p.is_file()} == before
    # the same flags by hand give the same selection
    out2 = tmp_path / "flags"
    argv = ["select", str(root), "--budget", "0.5", "--k", "3", "--task-scope", "--min-support",
            "0.05", "--quality", "3", "--within", "coverage", "--out", str(out2),
            "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    again = pq.read_table(out2 / "episodes.parquet").to_pandas()
    assert again["selected"].tolist() == table["selected"].tolist()


def _running_reference(u: np.ndarray, picks: int) -> list[int]:
    """Reference: the running greedy as first written (one array pass per operation,
    every gain updated through the changed clients' columns)."""
    m = u.shape[0]
    sims = u @ u.T + 1.0
    cover, gains = np.zeros(m), sims.sum(axis=1)
    taken = np.zeros(m, dtype=bool)
    chosen: list[int] = []
    for _ in range(min(picks, m)):
        score = np.where(taken, -1.0, gains)
        near = np.flatnonzero(score >= score.max() - 1e-6)
        exact = np.maximum(sims[near] - cover, 0.0).sum(axis=1)
        gains[near] = exact
        rounded = np.round(exact, 10)
        best = int(near[np.argmax(rounded)])
        if rounded.max() <= 0.0:
            break
        chosen.append(best)
        taken[best] = True
        changed = np.flatnonzero(sims[best] > cover)
        block = sims[:, changed]
        gains -= np.maximum(block - cover[changed], 0.0).sum(axis=1)
        cover[changed] = sims[best, changed]
        gains += np.maximum(block - cover[changed], 0.0).sum(axis=1)
    return chosen


def _bucket_vectors(m: int, seed: int) -> np.ndarray:
    """Unit vectors of a bucket with modes, exact duplicates and (rounded) equal gains."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(m, 24)) + 2.0 * rng.normal(size=(1, 24))
    x += 0.7 * rng.normal(size=(6, 24))[rng.integers(0, 6, m)]
    x[: m // 5] = x[m // 5 : 2 * (m // 5)]
    if seed % 2:
        x = np.round(x, 1)
    return x / np.linalg.norm(x, axis=1, keepdims=True)


@pytest.mark.parametrize(("m", "picks", "seed"), [(300, 300, 0), (700, 260, 1), (1024, 1024, 2)])
def test_running_greedy_numpy_and_compiled_pick_what_the_first_version_picked(
    m: int, picks: int, seed: int
) -> None:
    """The leaner numpy loop and the compiled one (numba) give the first version's picks
    in its order, the tie rule and the early stop included."""
    from sieve.stages.coverage import _greedy

    u = _bucket_vectors(m, seed)
    expected = _running_reference(u, picks)
    assert _greedy(u, picks) == expected
    assert _greedy(u, picks, compiled=True) == expected
    assert len(expected) > 0


def test_compiled_sums_are_numpys() -> None:
    """The compiled loop adds in numpy's pairwise order, and a row of fewer than 8 values
    is added one after the other (what the numpy loop's row updates rely on)."""
    from sieve.stages._coverage_numba import pairwise_sum
    from sieve.stages.coverage import _ROW_UPDATE_MAX

    rng = np.random.default_rng(8)
    for n in [*range(0, 300), 511, 1000, 1024, 4099]:
        a = rng.random(n) * 3.0
        assert pairwise_sum(a) == a.sum(), n
    for c in range(1, _ROW_UPDATE_MAX + 1):
        block = rng.random((512, c))
        np.testing.assert_array_equal(
            block.sum(axis=1), np.ascontiguousarray(block.T).sum(axis=0), err_msg=str(c)
        )


def test_coverage_ranks_compiled_above_the_pick_threshold(monkeypatch: pytest.MonkeyPatch) -> None:
    """Buckets large enough for running gains give the same ranks with the compiled loop
    (used from _COMPILED_MIN_PICKS picks) as with numpy."""
    import sieve.stages.coverage as cov

    x = _modes([400, 300, 200], seed=5)
    n = len(x)
    bucket = np.repeat([0, 1], [500, n - 500])
    rank = _medoid_rank(x, bucket)
    quota = np.full(n, 260)
    numpy_ranks = coverage_ranks(x, np.arange(n + 1), bucket, rank, quota)
    calls: list[bool] = []
    real = cov._greedy

    def spy(u: np.ndarray, picks: int, *, compiled: bool) -> list[int]:
        calls.append(compiled)
        return real(u, picks, compiled=compiled)

    monkeypatch.setattr(cov, "_greedy", spy)
    monkeypatch.setattr(cov, "_COMPILED_MIN_PICKS", 500)
    compiled_ranks = coverage_ranks(x, np.arange(n + 1), bucket, rank, quota)
    assert calls == [True, True]
    np.testing.assert_array_equal(compiled_ranks, numpy_ranks)
    monkeypatch.setattr(cov, "_COMPILED_MIN_PICKS", 521)  # 2 x 260 picks: below it
    coverage_ranks(x, np.arange(n + 1), bucket, rank, quota)
    assert calls[2:] == [False, False]

"""Scoped allocation (SIEVE+, beyond the paper): budget split by task, the rare-pattern
guard, and the end-to-end claim that a task is no longer starved."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from factories import make_dataset
from sieve.cli import main
from sieve.errors import ConfigError
from sieve.pipeline.run import SelectConfig
from sieve.stages.patterns import build_patterns
from sieve.stages.scoped_allocation import guarded_allocate, split_budget


def _method_args(name: str) -> list[str]:
    """``--method NAME`` for the five methods, ``--preset NAME`` for the other variants."""
    return (
        ["--method", name]
        if name in ("sieve", "sieve-plus", "random", "deminf", "scizor")
        else ["--preset", name]
    )


def test_split_budget_is_proportional_with_largest_remainders() -> None:
    assert split_budget([70, 20, 10], 50).tolist() == [35, 10, 5]
    # 10 * 7/12 = 5.83, 1 * 7/12 = 0.58, 1 * 7/12 = 0.58: floors 5, 0, 0; two leftovers
    # go to the largest remainders (ties: the larger group, then the earlier one)
    assert split_budget([10, 1, 1], 7).tolist() == [6, 1, 0]
    assert split_budget([3, 3], 6).tolist() == [3, 3]
    assert split_budget([5, 0, 5], 3).sum() == 3
    with pytest.raises(ValueError, match="exceeds"):
        split_budget([1, 1], 3)


def _patterns(sequences: list[list[int]], k: int) -> object:
    labels = np.concatenate([np.asarray(s, dtype=np.int64) for s in sequences])
    offsets = np.concatenate([[0], np.cumsum([len(s) for s in sequences])]).astype(np.int64)
    return build_patterns(
        labels, offsets, np.arange(len(sequences), dtype=np.int64), num_primitives=k
    )


def test_rare_patterns_are_filled_after_the_common_ones() -> None:
    # 8 episodes of the common pattern (0, 1); one episode each of two rare ones that
    # bring new primitives, which the paper's greedy takes first
    seqs = [[0, 1]] * 8 + [[0, 2, 1], [3, 1]]
    pats = _patterns(seqs, 4)
    from sieve.stages.allocation import allocate

    plain = allocate(pats, 3)
    rare_buckets = [b for b, p in enumerate(pats.patterns) if pats.bucket_sizes[b] == 1]
    assert all(plain[b] == 1 for b in rare_buckets)  # the paper fills the rare ones first
    guarded = guarded_allocate(pats, 3, min_support=0.05, scope_size=10)
    assert all(guarded[b] == 0 for b in rare_buckets)
    assert guarded.sum() == 3
    # when the common buckets run out, the rare ones get what is left
    full = guarded_allocate(pats, 10, min_support=0.05, scope_size=10)
    assert full.tolist() == pats.bucket_sizes.tolist()


def test_sieve_plus_method_name_and_validation() -> None:
    plus = SelectConfig.from_options(
        task_scope=True,
        scope_text="auto",
        min_support=0.05,
        within="coverage",
        quality=3.0,
        quality_budget=True,
    )
    assert plus.method_name == "sieve-plus"

    assert plus.with_options(task_floor=0.5).method_name == "sieve-plus-cross"
    order = SelectConfig.from_options(
        task_scope=True, min_support=0.05, within="coverage", quality=3.0
    )
    assert order.method_name == "sieve-plus-order"  # 0.2's sieve-plus
    assert SelectConfig.from_options(task_scope=True, scope_text="auto").method_name == (
        "sieve-task-scope-auto"
    )
    assert (
        SelectConfig.from_options(quality=3.0, quality_budget=True).method_name
        == "sieve-quality-budget"
    )
    first = SelectConfig.from_options(task_scope=True, min_support=0.05, dedup=0.25, quality=3.0)
    assert first.method_name == "sieve-plus-dedup"
    assert SelectConfig.from_options(task_scope=True, min_support=0.05, dedup=0.25).method_name == (
        "sieve-task-scope-min-support-dedup"
    )
    assert SelectConfig.from_options(task_scope=True).method_name == "sieve-task-scope"
    assert (
        SelectConfig.from_options(dedup=0.1, transitions=False).method_name
        == "sieve-dedup-no-transitions"
    )
    with pytest.raises(Exception, match=r"min_support must be >= 0 and < 1, got 1\.5"):
        SelectConfig.from_options(min_support=1.5)


def _two_tasks(root: Path) -> Path:
    """Task A: 30 one-segment episodes (the gripper never moves); task B: 10 three-segment
    ones, with primitives of their own."""
    toggles = [[] for _ in range(30)] + [[10, 20] for _ in range(10)]
    return make_dataset(
        root,
        version="v3.0",
        n_episodes=40,
        lengths=[30] * 40,
        gripper=toggles,
        with_video=False,
        tasks=["task A"] * 30 + ["task B"] * 10,
    )


def test_sieve_plus_does_not_starve_a_task(tmp_path: Path) -> None:
    # task A: 30 one-segment episodes (gripper never moves); task B: 10 three-segment ones.
    root = _two_tasks(tmp_path / "ds")
    kept = {}
    scopes = {}
    for method in ("sieve", "sieve-plus", "sieve-plus-cross", "sieve-plus-sqrt"):
        out = tmp_path / method
        argv = ["select", str(root), "--budget", "0.5", "--k", "3", *_method_args(method),
                "--out", str(out), "--no-progress", "--report"]  # fmt: skip
        assert main(argv) == 0
        doc = json.loads((out / "selection.json").read_text())
        kept[method] = {row["task"]: row["selected"] for row in doc["tasks"]}
        scopes[method] = {row["episodes"]: row for row in doc.get("scopes") or []}
    assert kept["sieve-plus"] == {"task A": 15, "task B": 5}  # proportional to 30 : 10
    # the square-root split: 20 x sqrt(30) / (sqrt(30) + sqrt(10)) = 12.7 -> 13 and 7
    assert kept["sieve-plus-sqrt"] == {"task A": 13, "task B": 7}
    assert scopes["sieve-plus-sqrt"][10]["proportional"] == 5  # the scope of task B
    assert scopes["sieve-plus-sqrt"][10]["budget"] == 7
    # sieve-plus-cross guarantees half of that (8 and 3) and moves the rest to where the
    # exposure objective gains: task B's own primitives
    assert kept["sieve-plus-cross"]["task A"] >= 8
    assert kept["sieve-plus-cross"]["task B"] > 5
    assert sum(kept["sieve-plus-cross"].values()) == sum(kept["sieve"].values()) == 20
    # users see it: the task is a column of episodes.parquet, and the report has the table
    import pyarrow.parquet as pq

    tasks = pq.read_table(tmp_path / "sieve-plus" / "episodes.parquet").column("task")
    assert sorted(set(tasks.to_pylist())) == ["task A", "task B"]
    html = (tmp_path / "sieve-plus" / "report.html").read_text()
    assert "Episodes per task" in html
    assert "<th>task B</th><td>10</td><td>5</td>" in html


def test_scoped_allocation_fast_paths_match_the_per_scope_greedy() -> None:
    """Scopes that need no greedy (share 0, all, one bucket) take a shortcut; the result
    must be what building each scope's patterns and allocating gives."""
    from sieve.stages.patterns import build_patterns
    from sieve.stages.scoped_allocation import guarded_allocate, scoped_allocation, split_budget

    rng = np.random.default_rng(4)
    n = 400
    lengths = rng.integers(1, 4, n)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    labels = rng.integers(0, 5, int(offsets[-1]))
    episodes = np.arange(n, dtype=np.int64)
    scope = rng.integers(0, 150, n)  # many tiny scopes, a few larger ones
    scope[:60] = 999
    flagged = rng.random(n) < 0.2
    budget = 170
    got = scoped_allocation(labels, offsets, episodes, scope, budget, num_primitives=5,
                            min_support=0.05, flagged=flagged, tie_seed=3)  # fmt: skip
    ids, counts = np.unique(scope, return_counts=True)
    shares = split_budget(counts.tolist(), budget, tie_seed=3)
    bucket = np.empty(n, np.int64)
    size = np.empty(n, np.int64)
    alloc_of = np.empty(n, np.int64)
    next_id = 0
    for sid, count, share in zip(ids, counts, shares, strict=True):
        pos = np.flatnonzero(scope == sid)
        sub = np.concatenate([[0], np.cumsum(lengths[pos])]).astype(np.int64)
        seg = np.concatenate([np.arange(offsets[p], offsets[p + 1]) for p in pos])
        pats = build_patterns(labels[seg], sub, episodes[pos], num_primitives=5)
        local = pats.bucket_of_episode
        fc = np.bincount(local[flagged[pos]], minlength=pats.num_patterns)
        alloc = (
            guarded_allocate(
                pats, int(share), min_support=0.05, scope_size=int(count), flagged_counts=fc
            )
            if share > 0
            else np.zeros(pats.num_patterns, np.int64)
        )
        bucket[pos] = local + next_id
        size[pos] = pats.bucket_sizes[local]
        alloc_of[pos] = alloc[local]
        next_id += pats.num_patterns
    assert got[0].tolist() == bucket.tolist()
    assert got[1].tolist() == size.tolist()
    assert got[2].tolist() == alloc_of.tolist()
    assert sum(r["budget"] for r in got[3]) == budget


def _random_pool(seed: int, n: int, num_scopes: int, k: int = 6):
    rng = np.random.default_rng(seed)
    lengths = rng.integers(1, 4, n)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    labels = rng.integers(0, k, int(offsets[-1]))
    scope = rng.integers(0, num_scopes, n)
    return labels, offsets, np.arange(n, dtype=np.int64), scope


def test_a_task_floor_of_one_is_the_proportional_split() -> None:
    from sieve.stages.scoped_allocation import scoped_allocation

    labels, offsets, episodes, scope = _random_pool(5, 300, 7)
    flagged = np.random.default_rng(1).random(300) < 0.15
    common = dict(num_primitives=6, min_support=0.05, flagged=flagged, tie_seed=2)
    a = scoped_allocation(labels, offsets, episodes, scope, 120, **common)
    b = scoped_allocation(labels, offsets, episodes, scope, 120, floor=1.0, **common)
    for x, y in zip(a[:3], b[:3], strict=True):
        np.testing.assert_array_equal(x, y)


def test_a_task_floor_of_zero_on_one_scope_is_the_paper_allocation() -> None:
    from sieve.stages.allocation import allocate
    from sieve.stages.scoped_allocation import scoped_allocation

    labels, offsets, episodes, _ = _random_pool(6, 250, 1)
    scope = np.zeros(250, dtype=np.int64)
    pats = build_patterns(labels, offsets, episodes, num_primitives=6)
    for budget in (1, 40, 137, 250):
        _bucket, _, bucket_budget, rows = scoped_allocation(
            labels, offsets, episodes, scope, budget, num_primitives=6, floor=0.0
        )
        paper = allocate(pats, budget)
        np.testing.assert_array_equal(bucket_budget, paper[pats.bucket_of_episode])
        assert rows[0]["guaranteed"] == 0
        assert rows[0]["budget"] == budget


@pytest.mark.parametrize("floor", [0.0, 0.25, 0.5, 0.9])
def test_a_task_floor_guarantees_each_scope_its_part(floor: float) -> None:
    from sieve.stages.scoped_allocation import scoped_allocation, split_budget

    labels, offsets, episodes, scope = _random_pool(7, 400, 9)
    flagged = np.random.default_rng(2).random(400) < 0.2
    budget = 160
    bucket, size, bucket_budget, rows = scoped_allocation(
        labels, offsets, episodes, scope, budget, num_primitives=6, min_support=0.05,
        flagged=flagged, floor=floor, tie_seed=0,
    )  # fmt: skip
    ids, counts = np.unique(scope, return_counts=True)
    share = split_budget(counts.tolist(), budget, tie_seed=0)
    per_bucket = np.zeros(int(bucket.max()) + 1, dtype=np.int64)
    per_bucket[bucket] = bucket_budget
    sizes = np.bincount(bucket)
    assert per_bucket.sum() == budget
    assert np.all(per_bucket <= sizes)
    np.testing.assert_array_equal(size, sizes[bucket])
    for sid, count, s in zip(ids, counts, share, strict=True):
        in_scope = np.unique(bucket[scope == sid])
        kept = int(per_bucket[in_scope].sum())
        exact = count * budget / 400
        assert kept >= min(int(s), int(np.ceil(floor * exact - 1e-9))), sid
        if s >= floor * exact:  # the guarantee, stated on the exact share
            assert kept >= floor * exact - 1e-9, sid
        row = next(r for r in rows if r["scope"] == sid)
        assert row["budget"] == kept
        assert row["guaranteed"] <= kept


def test_the_cross_task_greedy_moves_budget_to_the_task_others_do_not_cover(
    tmp_path: Path,
) -> None:
    """Task A: 30 near-identical one-segment episodes; task B: 10 three-segment ones with
    primitives of their own. Proportional: A 15, B 5. With a floor of one half, A keeps at
    least 8 (half of 15, rounded up) and the rest goes where the objective gains: B."""
    root = _two_tasks(tmp_path / "ds")
    kept = {}
    for floor in ("1", "0.5"):
        out = tmp_path / f"floor{floor}"
        argv = ["select", str(root), "--budget", "0.5", "--k", "3", "--method", "sieve",
                "--task-scope", "--task-floor", floor, "--out", str(out),
                "--no-progress"]  # fmt: skip
        assert main(argv) == 0
        doc = json.loads((out / "selection.json").read_text())
        kept[floor] = {row["task"]: row["selected"] for row in doc["tasks"]}
    assert kept["1"] == {"task A": 15, "task B": 5}
    assert kept["0.5"]["task A"] >= 8
    assert kept["0.5"]["task B"] > 5
    assert sum(kept["0.5"].values()) == 20
    # the flag needs --task-scope, and is range-checked
    bad = tmp_path / "bad"
    assert main(["select", str(root), "--budget", "0.5", "--method", "sieve", "--task-floor",
                 "0.5", "--out", str(bad), "--no-progress"]) == 1  # fmt: skip
    assert main(["select", str(root), "--budget", "0.5", "--method", "sieve", "--task-scope",
                 "--task-floor", "1.5", "--out", str(bad), "--no-progress"]) == 1  # fmt: skip


def _kept_per_scope(bucket: np.ndarray, bucket_budget: np.ndarray, scope: np.ndarray) -> list:
    per_bucket = np.zeros(int(bucket.max()) + 1, dtype=np.int64)
    per_bucket[bucket] = bucket_budget
    return [int(per_bucket[np.unique(bucket[scope == s])].sum()) for s in np.unique(scope)]


def test_exposure_per_task_lets_tasks_that_share_primitives_keep_their_budget() -> None:
    """Tasks A and B: 40 episodes each of the same pattern (0, 1, 2); task C: 20 of its own
    (3, 4, 5). Budget 40 with a floor of one half guarantees 8, 8 and 4. Counted over the
    pool, A's kept episodes already expose B's primitives, so the rest goes to C; counted
    per task, A and B each have their own exposure to fill."""
    from sieve.stages.scoped_allocation import scoped_allocation

    patterns = [(0, 1, 2)] * 80 + [(3, 4, 5)] * 20
    labels = np.array([c for p in patterns for c in p], dtype=np.int64)
    offsets = np.arange(0, 3 * len(patterns) + 1, 3, dtype=np.int64)
    episodes = np.arange(len(patterns), dtype=np.int64)
    scope = np.repeat([0, 1, 2], [40, 40, 20])
    common = dict(num_primitives=6, floor=0.5, tie_seed=0)
    kept = {}
    for exposure in ("pool", "task"):
        bucket, _, budget, rows = scoped_allocation(
            labels, offsets, episodes, scope, 40, cross_exposure=exposure, **common
        )
        kept[exposure] = _kept_per_scope(bucket, budget, scope)
        assert sum(kept[exposure]) == 40
        assert [r["guaranteed"] for r in rows] == [8, 8, 4]
    assert kept["pool"][2] > kept["task"][2]
    assert kept["task"][0] + kept["task"][1] > kept["pool"][0] + kept["pool"][1]
    assert kept["task"][0] >= 8 and kept["task"][1] >= 8  # noqa: PT018


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exposure_per_task_on_one_scope_is_the_pool_exposure(seed: int) -> None:
    from sieve.stages.scoped_allocation import scoped_allocation

    labels, offsets, episodes, _ = _random_pool(seed, 300, 1)
    scope = np.zeros(300, dtype=np.int64)
    flagged = np.random.default_rng(seed).random(300) < 0.2
    common = dict(num_primitives=6, min_support=0.05, flagged=flagged, floor=0.3, tie_seed=0)
    pool = scoped_allocation(labels, offsets, episodes, scope, 111, **common)
    task = scoped_allocation(labels, offsets, episodes, scope, 111, cross_exposure="task", **common)
    for x, y in zip(pool[:3], task[:3], strict=True):
        np.testing.assert_array_equal(x, y)


def test_cross_exposure_needs_a_floor_below_one() -> None:
    with pytest.raises(ConfigError, match="give --task-floor below 1"):
        SelectConfig.from_options(task_scope=True, cross_exposure="task")
    with pytest.raises(ConfigError, match="cross_exposure must be one of 'pool', 'task', got 's"):
        SelectConfig.from_options(task_scope=True, task_floor=0.5, cross_exposure="scope")
    local = SelectConfig.from_options(task_scope=True, task_floor=0.5, cross_exposure="task")
    assert local.method_name == "sieve-task-scope-floor-local"


def test_capped_floor_moves_budget_only_from_tasks_larger_than_average() -> None:
    """With the floor capped at the equal share, equal-sized tasks keep their proportional
    split exactly, and in a long-tailed pool every task no larger than average keeps at
    least its proportional share; the larger ones keep at least the equal share."""
    from sieve.stages.scoped_allocation import scoped_allocation, split_budget

    labels, offsets, episodes, _ = _random_pool(3, 240, 1)
    equal = np.repeat(np.arange(6), 40)
    common = dict(num_primitives=6, min_support=0.05, tie_seed=0)
    plain = scoped_allocation(labels, offsets, episodes, equal, 120, **common)
    capped = scoped_allocation(
        labels, offsets, episodes, equal, 120, floor_cap="equal", cross_exposure="task", **common
    )
    for x, y in zip(plain[:3], capped[:3], strict=True):
        np.testing.assert_array_equal(x, y)

    sizes = [90, 60, 40, 25, 15, 10]
    tail = np.repeat(np.arange(6), sizes)
    budget = 120
    moved = 0
    for exposure in ("pool", "task"):
        bucket, _, bucket_budget, rows = scoped_allocation(
            labels, offsets, episodes, tail, budget, floor_cap="equal",
            cross_exposure=exposure, **common,
        )  # fmt: skip
        kept = _kept_per_scope(bucket, bucket_budget, tail)
        share = split_budget(sizes, budget, tie_seed=0)
        assert sum(kept) == budget
        for s, size in enumerate(sizes):
            if size <= 240 / 6:
                assert kept[s] >= share[s], (exposure, s)
            else:
                assert kept[s] >= np.ceil(budget / 6 - 1e-9), (exposure, s)
        moved += sum(abs(k - int(sh)) for k, sh in zip(kept, share, strict=True))
        assert [r["guaranteed"] for r in rows][:2] == [20, 20]
    assert moved > 0  # the greedy did move budget away from the proportional split


def test_capped_variant_name_and_checks() -> None:
    capped = SelectConfig.from_options(
        task_scope=True, task_floor_cap="equal", cross_exposure="task"
    )
    assert capped.method_name == "sieve-task-scope-capped-local"
    with pytest.raises(ConfigError, match="needs task_scope"):
        SelectConfig.from_options(task_floor_cap="equal")
    with pytest.raises(ConfigError, match="task_floor_cap must be one of 'none', 'equal'"):
        SelectConfig.from_options(task_scope=True, task_floor_cap="half")


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_sqrt_split_leans_to_small_groups_within_its_bounds(seed: int) -> None:
    """The square-root split sums to the budget, keeps every group between half its
    proportional share (rounded up) and its count, gives a smaller group never less of its
    count than a larger one, and is the proportional split when the groups are equal."""
    from sieve.stages.scoped_allocation import sqrt_split

    rng = np.random.default_rng(seed)
    counts = np.sort(rng.integers(1, 200, rng.integers(2, 30)))[::-1]
    total = int(counts.sum())
    for budget in (1, total // 3, total // 2, (7 * total) // 10, total):
        shares = sqrt_split(counts.tolist(), budget, tie_seed=seed)
        proportional = counts * budget / total
        assert shares.sum() == budget
        assert (shares <= counts).all()
        low = np.minimum(np.ceil(0.5 * proportional - 1e-9), counts)
        if low.sum() <= budget:
            assert (shares >= low).all(), (counts, budget, shares)
        exact = np.clip(np.sqrt(counts) * budget / np.sqrt(counts).sum(), 0, counts)
        # rounding moves a share by less than one episode from its real-valued value,
        # which lies between the proportional share and the bounded square-root share
        big, small = 0, len(counts) - 1
        assert shares[big] <= proportional[big] + 1
        assert shares[small] >= min(exact[small], proportional[small]) - 1
        frac = shares / counts
        assert (np.diff(frac) >= -1.0 / counts[1:] - 1.0 / counts[:-1]).all()
    equal = [40] * 6
    for budget in (120, 168, 7):
        assert (
            sqrt_split(equal, budget, tie_seed=0).tolist()
            == split_budget(equal, budget, tie_seed=0).tolist()
        )
    assert sqrt_split([70, 45, 30, 22, 16, 12, 9, 6], 105, tie_seed=0).tolist() == [
        23, 19, 15, 13, 11, 10, 8, 6,
    ]  # fmt: skip
    # one large group among many small ones stops at half its proportional share
    assert sqrt_split([1000] + [10] * 100, 1000, tie_seed=0)[0] == 250
    with pytest.raises(ValueError, match="exceeds"):
        sqrt_split([1, 1], 3)


def test_sqrt_split_in_the_scoped_allocation() -> None:
    """``split="sqrt"`` gives each scope its sqrt_split share and records the proportional
    one; the option is checked where it is set."""
    from sieve.stages.scoped_allocation import scoped_allocation, sqrt_split

    labels, offsets, episodes, _ = _random_pool(4, 240, 1)
    sizes = [120, 60, 30, 20, 10]
    scope = np.repeat(np.arange(5), sizes)
    common = dict(num_primitives=6, min_support=0.05, tie_seed=3)
    bucket, _, bucket_budget, rows = scoped_allocation(
        labels, offsets, episodes, scope, 100, split="sqrt", **common
    )
    kept = _kept_per_scope(bucket, bucket_budget, scope)
    assert kept == sqrt_split(sizes, 100, tie_seed=3).tolist()
    assert [r["proportional"] for r in rows] == split_budget(sizes, 100, tie_seed=3).tolist()
    assert kept[-1] > rows[-1]["proportional"]
    assert kept[0] < rows[0]["proportional"]
    plain = scoped_allocation(labels, offsets, episodes, scope, 100, **common)
    assert "proportional" not in plain[3][0]
    with pytest.raises(ValueError, match="does not combine"):
        scoped_allocation(labels, offsets, episodes, scope, 100, split="sqrt", floor=0.5, **common)
    with pytest.raises(ValueError, match="split must be"):
        scoped_allocation(labels, offsets, episodes, scope, 100, split="equal", **common)

    assert (
        SelectConfig.from_options(task_scope=True, task_split="sqrt").method_name
        == "sieve-task-scope-sqrt"
    )
    with pytest.raises(ConfigError, match="needs task_scope"):
        SelectConfig.from_options(task_split="sqrt")
    with pytest.raises(ConfigError, match="does not combine"):
        SelectConfig.from_options(task_scope=True, task_split="sqrt", task_floor=0.5)
    with pytest.raises(ConfigError, match="task_split must be one of 'proportional', 'sqrt'"):
        SelectConfig.from_options(task_scope=True, task_split="log")


def test_held_buckets_take_no_more_episodes_but_still_count() -> None:
    """Held buckets keep what they have; the budget goes to the others, and what the held
    ones keep still lowers the gain of the primitives they show."""
    from sieve.stages.scoped_allocation import cross_scope_fill

    labels, offsets, episodes, scope = _random_pool(11, 200, 3)
    pats = build_patterns(labels, offsets, episodes, num_primitives=6)
    bucket = pats.bucket_of_episode
    start = np.zeros(pats.num_patterns, dtype=np.int64)
    free = cross_scope_fill(pats, bucket, start[bucket], scope, 50)
    held = free > 0
    held[np.flatnonzero(held)[1:]] = False  # hold the first bucket the free fill used
    again = cross_scope_fill(pats, bucket, start[bucket], scope, 50, held=held)
    assert again.sum() == 50
    assert again[held].sum() == 0
    assert not np.array_equal(again, free)

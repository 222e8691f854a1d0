"""Quality that moves budget: the flags of sieve.stages.episode_quality, the tiers of
guarded_allocate, and the failure the first version had (a bucket made only of failed, slow
demonstrations filled completely because its pattern is rare)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from _safety import edit_vector_column
from factories import make_dataset
from sieve.cli import main
from sieve.errors import ConfigError
from sieve.io.dispatch import open_dataset
from sieve.io.lerobot.writer import LeRobotV3Writer
from sieve.stages.episode_quality import (
    end_state_hits,
    episode_quality,
    flag_episodes,
    read_quality_signals,
    rough_or_long,
)
from sieve.stages.patterns import build_patterns
from sieve.stages.scoped_allocation import guarded_allocate

FEATURES = {
    "observation.state": {"dtype": "float32", "shape": [4], "names": ["x", "y", "z", "gripper"]},
    "action": {"dtype": "float32", "shape": [4], "names": ["dx", "dy", "dz", "gripper"]},
}


def _method_args(name: str) -> list[str]:
    """``--method NAME`` for the five methods, ``--preset NAME`` for the other variants."""
    return (
        ["--method", name]
        if name in ("sieve", "sieve-plus", "random", "deminf", "scizor")
        else ["--preset", name]
    )


def _episode(
    rng: np.random.Generator,
    length: int,
    *,
    closes: bool = True,
    rough: bool = False,
    pause: float = 0.0,
    end_offset: float = 0.0,
    success: bool | None = None,
) -> dict[str, np.ndarray]:
    """A smooth reach (grasp in the middle third) with the asked degradation."""
    t = np.linspace(0.0, 1.0, length)
    action = np.stack(
        [np.sin(np.pi * t), np.cos(np.pi * t), 0.5 * np.sin(2 * np.pi * t)], axis=1
    ) + rng.normal(0, 0.01, (length, 3))
    if rough:
        action += rng.normal(0, 0.8, action.shape)
    if pause:
        action[: int(pause * length)] = 0.0
    closed = (t > 1 / 3) & (t < 2 / 3) if closes else np.zeros(length, dtype=bool)
    grip = np.where(closed, 1.0, -1.0)[:, None]
    state = np.cumsum(action, axis=0) / length
    state[-1, :3] += end_offset
    out = {
        "observation.state": np.hstack([state, np.where(closed, 0.0, 1.0)[:, None]]).astype(
            np.float32
        ),
        "action": np.hstack([action, grip]).astype(np.float32),
    }
    if success is not None:
        out["next.success"] = np.r_[np.zeros(length - 1), float(success)].astype(bool)
    return out


def _write(root: Path, episodes: list[dict[str, np.ndarray]], task: str = "reach") -> Path:
    feats = dict(FEATURES)
    if "next.success" in episodes[0]:
        feats["next.success"] = {"dtype": "bool", "shape": [1], "names": None}
    with LeRobotV3Writer(root, fps=10, features=feats) as writer:
        for data in episodes:
            writer.add_episode(data, task=task)
    return root


def test_each_signal_flags_its_degradation(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    eps = [_episode(rng, 40 + i % 3, success=True) for i in range(12)]
    eps += [
        _episode(rng, 41, rough=True, success=True),  # 12: jitter
        _episode(rng, 120, pause=0.5, success=True),  # 13: slow and stalled
        _episode(rng, 40, end_offset=3.0, success=True),  # 14: ends elsewhere
        _episode(rng, 41, success=False),  # 15: the dataset says it failed
    ]
    reader = open_dataset(_write(tmp_path / "ds", eps))
    report = episode_quality(
        reader, reader.episode_indices, np.zeros(16, dtype=np.int64), cutoff=3.0, extended=True
    )
    assert not report.flagged[:12].any(), report.reasons[:12]
    assert "rough" in report.reasons[12]
    assert "long" in report.reasons[13]
    assert "stall" in report.reasons[13]
    assert "end-state" in report.reasons[14]
    assert report.reasons[15] == "failed"
    assert report.info["outcome_column"] == "next.success"
    assert report.info["by_reason"]["failed"] == 1
    # without the extended signals: roughness and duration only, as in 0.2
    basic = episode_quality(reader, reader.episode_indices, np.zeros(16, np.int64), cutoff=3.0)
    assert basic.flagged.tolist() == [False] * 12 + [True, True, False, False]


def _patterns(sizes: list[int]) -> object:
    """Bucket b holds sizes[b] episodes with pattern (b, b+1)."""
    labels, offsets, ep = [], [0], []
    for b, n in enumerate(sizes):
        for _ in range(n):
            labels += [b, b + 1]
            offsets.append(offsets[-1] + 2)
            ep.append(len(ep))
    return build_patterns(
        np.array(labels), np.array(offsets), np.array(ep), num_primitives=len(sizes) + 1
    )


def test_flagged_episodes_get_budget_only_after_clean_ones() -> None:
    pats = _patterns([10, 10, 5])
    plain = guarded_allocate(pats, 12, min_support=0.0, scope_size=25)
    assert plain[2] > 0  # the rare bucket is what the exposure objective likes best
    flagged = np.array([0, 0, 5])  # ...but all five of its episodes are flagged
    moved = guarded_allocate(pats, 12, min_support=0.0, scope_size=25, flagged_counts=flagged)
    assert moved[2] == 0
    assert moved.sum() == 12
    full = guarded_allocate(pats, 23, min_support=0.0, scope_size=25, flagged_counts=flagged)
    assert full.tolist() == [10, 10, 3]  # clean capacity used up first
    # no flags and no support floor: exactly the paper's allocation
    same = guarded_allocate(pats, 12, min_support=0.0, scope_size=25, flagged_counts=None)
    assert same.tolist() == plain.tolist()


def test_sieve_plus_no_longer_keeps_a_bucket_of_failed_slow_attempts(tmp_path: Path) -> None:
    """The hammer case of issue 20: slow attempts that never close the gripper time out at
    the length cap and form a one-segment pattern; the first sieve-plus kept all of them."""
    rng = np.random.default_rng(1)
    eps = [_episode(rng, 40 + (i % 5)) for i in range(30)]
    eps += [_episode(rng, 90, closes=False) for _ in range(5)]  # 30..34: time out at 90
    root = _write(tmp_path / "ds", eps)
    kept = {}
    for method in ("sieve-plus-order", "sieve-plus"):
        out = tmp_path / method
        argv = ["select", str(root), *_method_args(method), "--budget", "0.5", "--k", "3",
                "--gripper", "action[-1]", "--out", str(out), "--no-progress",
                "--report"]  # fmt: skip
        assert main(argv) == 0
        kept[method] = set(json.loads((out / "selection.json").read_text())["selected_episodes"])
        _check_quality_table(out)
    failed = set(range(30, 35))
    assert kept["sieve-plus-order"] & failed  # the defect, reproduced by the old combination
    assert not kept["sieve-plus"] & failed
    table = pq.read_table(tmp_path / "sieve-plus" / "episodes.parquet").to_pydict()
    reasons = dict(zip(table["episode_index"], table["quality_reason"], strict=True))
    assert all("timeout" in reasons[e] for e in failed), reasons
    doc = json.loads((tmp_path / "sieve-plus" / "selection.json").read_text())
    assert doc["quality"]["by_reason"]["timeout"] == 5
    assert doc["config"]["quality_budget"] is True
    html = (tmp_path / "sieve-plus" / "report.html").read_text()
    assert "<tr><th>timeout</th><td>5</td><td>0</td></tr>" in html  # flagged 5, kept none


def _check_quality_table(run_dir: Path) -> None:
    """The report's quality table gives, per reason, the flagged episodes of the pool and
    of the selection as episodes.parquet has them, and the total as selection.json does."""
    table = pq.read_table(run_dir / "episodes.parquet").to_pydict()
    html = (run_dir / "report.html").read_text()
    assert "<h3>Quality flags</h3>" in html
    flagged = json.loads((run_dir / "selection.json").read_text())["quality"]["flagged"]
    assert f"<td><b>{flagged}</b> (" in html
    if "quality_reason" not in table:  # 0.2's quality guard records the flag only
        return
    counts: dict[str, list[int]] = {}
    for text, selected in zip(table["quality_reason"], table["selected"], strict=True):
        for reason in filter(None, (text or "").split(",")):
            counts.setdefault(reason, [0, 0])
            counts[reason][0] += 1
            counts[reason][1] += int(selected)
    assert counts  # the pool has flagged episodes
    for reason, (pool, kept) in counts.items():
        assert f"<tr><th>{reason}</th><td>{pool}</td><td>{kept}</td></tr>" in html


@pytest.mark.parametrize("value", ["0", "nan"])
def test_quality_budget_needs_a_cutoff(tmp_path: Path, value: str) -> None:
    from sieve.errors import ConfigError
    from sieve.pipeline.config import SelectConfig

    if value == "0":
        with pytest.raises(ConfigError, match="give a --quality cutoff"):
            SelectConfig.from_options(quality_budget=True)
    else:
        assert main(["select", "--budget", "0.5", "--quality", value, "--quality-budget",
                     "--out", str(tmp_path / "o"), "--no-progress"]) == 1  # fmt: skip


def _per_episode_roughness_and_stillness(
    actions: list[np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """The first version's loop over episodes: the reference for the pooled computation."""
    pooled = np.concatenate(actions)
    scale = pooled.std(axis=0)
    scale = np.where(scale > 1e-9, scale, 1.0)
    moving = np.array([np.unique(pooled[:5000, j]).size > 3 for j in range(pooled.shape[1])])
    if not moving.any():
        moving[:] = True
    norms = [np.linalg.norm((a / scale)[:, moving], axis=1) for a in actions]
    typical = float(np.median(np.concatenate(norms)))
    rough = np.zeros(len(actions))
    still = np.zeros(len(actions))
    for i, a in enumerate(actions):
        rough[i] = float(np.mean(np.diff(a / scale, n=2, axis=0) ** 2)) if len(a) > 2 else 0.0
        still[i] = float(np.mean(norms[i] < 0.1 * typical)) if typical > 0 and len(a) else 0.0
    return rough, still


def test_block_passes_match_the_per_episode_loop(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Roughness and stillness read a block at a time: bit-identical to the first version's
    loop over episodes where the pool is one block, the same up to float rounding (and the
    same flags) when it is read in blocks of a few episodes."""
    from sieve.stages import episode_quality as eq

    rng = np.random.default_rng(7)
    eps = [
        _episode(rng, int(rng.integers(3, 90)), rough=bool(i % 7 == 3), pause=0.4 * (i % 5 == 1))
        for i in range(40)
    ]
    eps.append(_episode(rng, 2))  # too short for a second difference
    reader = open_dataset(_write(tmp_path / "ds", eps))
    episodes = np.arange(len(eps))
    actions = [e["action"].astype(np.float64) for e in eps]
    ref_rough, ref_still = _per_episode_roughness_and_stillness(actions)
    assert (ref_still > 0).sum() >= 5
    assert ref_rough.max() > 10 * np.median(ref_rough)

    def signals_and_scores() -> tuple[np.ndarray, np.ndarray]:
        signals = eq._read_signals(reader, episodes, "action", "observation.state", None)
        return eq._roughness_and_stillness(reader, episodes, "action", signals)

    rough, still = signals_and_scores()
    np.testing.assert_array_equal(rough, ref_rough)
    np.testing.assert_array_equal(still, ref_still)
    scope = np.zeros(len(eps), dtype=np.int64)
    one_block = episode_quality(reader, episodes, scope, cutoff=3.0, extended=True)

    monkeypatch.setattr(eq, "QUALITY_BLOCK_FRAMES", 120)  # blocks of a few episodes
    rough, still = signals_and_scores()
    np.testing.assert_allclose(rough, ref_rough, rtol=1e-12)
    np.testing.assert_array_equal(still, ref_still)
    blocks = episode_quality(reader, episodes, scope, cutoff=3.0, extended=True)
    np.testing.assert_array_equal(blocks.flagged, one_block.flagged)
    assert blocks.reasons == one_block.reasons
    assert one_block.flagged.sum() >= 3


def test_the_actions_are_read_once_when_they_fit_the_cache(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The first pass keeps the actions for the second (the dataset is read once) where they
    fit QUALITY_CACHE_BYTES, and reads them again where they do not: the same values."""
    from sieve.stages import episode_quality as eq

    rng = np.random.default_rng(3)
    eps = [_episode(rng, int(rng.integers(5, 60)), rough=i % 6 == 2) for i in range(30)]
    reader = open_dataset(_write(tmp_path / "ds", eps))
    episodes = np.arange(len(eps))
    passes: list[list[str]] = []
    real = eq.iter_blocks

    def counted(reader, columns, **kwargs):  # type: ignore[no-untyped-def]
        passes.append(list(columns))
        return real(reader, columns, **kwargs)

    monkeypatch.setattr(eq, "iter_blocks", counted)
    monkeypatch.setattr(eq, "QUALITY_BLOCK_FRAMES", 200)  # several blocks
    results = {}
    for cache in (eq.QUALITY_CACHE_BYTES, 0):
        monkeypatch.setattr(eq, "QUALITY_CACHE_BYTES", cache)
        passes.clear()
        signals = eq._read_signals(reader, episodes, "action", "observation.state", None)
        results[cache] = eq._roughness_and_stillness(reader, episodes, "action", signals)
        assert len(passes) == (1 if cache else 2)
        assert (signals.kept_actions is None) == (cache == 0)
    (rough_kept, still_kept), (rough_read, still_read) = results.values()
    np.testing.assert_array_equal(rough_kept, rough_read)
    np.testing.assert_array_equal(still_kept, still_read)
    assert rough_kept.max() > 5 * np.median(rough_kept)


class _PlanCounting:
    """A LeRobot reader that counts its walks over the files and its block plans."""

    def __init__(self, reader: object) -> None:
        self.reader = reader
        self.walks = 0
        self.plans = 0

    def __getattr__(self, name: str):  # type: ignore[no-untyped-def]
        return getattr(self.reader, name)

    def iter_blocks(self, columns, **kwargs):  # type: ignore[no-untyped-def]
        self.walks += 1
        return self.reader.iter_blocks(columns, **kwargs)  # type: ignore[attr-defined]

    def block_plan(self, episodes=None, max_frames=None):  # type: ignore[no-untyped-def]
        self.plans += 1
        return self.reader.block_plan(episodes, max_frames)  # type: ignore[attr-defined]


def test_the_signals_come_from_the_kept_columns_in_one_walk(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Where a reader keeps the columns in memory (sieve.io.kept_columns), the quality
    stage walks that copy once (its second pass keeps the views of the first, copying
    nothing) and reads no file: the signals and flags are those read from the files."""
    from sieve.io.kept_columns import KeptColumnsReader
    from sieve.stages import episode_quality as eq

    rng = np.random.default_rng(11)
    eps = [
        _episode(rng, int(rng.integers(5, 70)), rough=i % 6 == 2, pause=0.5 * (i % 9 == 4))
        for i in range(36)
    ]
    root = _write(tmp_path / "ds", eps)
    monkeypatch.setattr(eq, "QUALITY_BLOCK_FRAMES", 150)  # several blocks, not the kept ones
    episodes = np.arange(len(eps))
    from_files = read_quality_signals(open_dataset(root), episodes, extended=True)
    files = _PlanCounting(open_dataset(root))
    kept = KeptColumnsReader(files, ["observation.state", "action"])  # type: ignore[arg-type]
    list(kept.iter_blocks(["action"], max_frames=400))  # the segmentation's walk keeps them
    assert kept.holds(["action", "observation.state"])
    assert files.walks == 1
    signals = read_quality_signals(kept, episodes, extended=True)
    assert files.walks == 1  # no file read again
    assert kept.served == 1  # one walk of the kept copy, not one per pass
    assert files.plans == 1
    np.testing.assert_array_equal(signals.rough, from_files.rough)
    np.testing.assert_array_equal(signals.still, from_files.still)
    assert (signals.still > 0).sum() >= 3
    np.testing.assert_array_equal(signals.signals.last_states, from_files.signals.last_states)
    scope = np.zeros(len(eps), dtype=np.int64)
    mine = flag_episodes(signals, scope, cutoff=2.5)
    theirs = flag_episodes(from_files, scope, cutoff=2.5)
    np.testing.assert_array_equal(mine.flagged, theirs.flagged)
    assert mine.reasons == theirs.reasons
    assert mine.flagged.sum() >= 3


def test_the_compiled_arithmetic_gives_the_numpy_values_bit_for_bit(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """From QUALITY_COMPILED_EPISODES on, a large pool's spread and roughness run compiled
    (sieve.stages._quality_numba): every signal and flag is the numpy one, bit for bit,
    on a written dataset read in blocks and on float64 and float32 arrays of 1 to 19 dims
    (a column sum over one dim is numpy's pairwise one: that case stays in numpy)."""
    from sieve.stages import _quality_numba as compiled
    from sieve.stages import episode_quality as eq

    rng = np.random.default_rng(5)
    eps = [
        _episode(rng, int(rng.integers(3, 80)), rough=i % 5 == 1, pause=0.5 * (i % 8 == 3))
        for i in range(45)
    ]
    reader = open_dataset(_write(tmp_path / "ds", eps))
    episodes = np.arange(len(eps))
    monkeypatch.setattr(eq, "QUALITY_BLOCK_FRAMES", 170)
    runs = {}
    for threshold in (10**9, 1):
        monkeypatch.setattr(eq, "QUALITY_COMPILED_EPISODES", threshold)
        assert eq._compiled(len(eps)) == (threshold == 1)
        runs[threshold] = read_quality_signals(reader, episodes, extended=True)
    plain, fast = runs.values()
    np.testing.assert_array_equal(fast.rough, plain.rough)
    np.testing.assert_array_equal(fast.still, plain.still)
    np.testing.assert_array_equal(fast.signals.action_scale, plain.signals.action_scale)
    scope = np.zeros(len(eps), dtype=np.int64)
    flags = [flag_episodes(r, scope, cutoff=2.5) for r in (plain, fast)]
    np.testing.assert_array_equal(flags[0].flagged, flags[1].flagged)
    assert flags[0].reasons == flags[1].reasons
    assert flags[0].flagged.sum() >= 3
    for dims in (1, 2, 3, 8, 9, 19):
        lengths = rng.integers(1, 300, size=int(rng.integers(1, 12)))
        offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        for dtype in (np.float64, np.float32):
            rows = rng.normal(0, 10.0 ** rng.integers(-3, 3, dims), (int(offsets[-1]), dims))
            rows = rows.astype(dtype)
            numpy_spread, fast_spread = eq._Spread(), eq._Spread()
            numpy_spread.add(rows)
            fast_spread.add(rows, compiled=True)
            assert fast_spread.mean is not None
            np.testing.assert_array_equal(fast_spread.mean, numpy_spread.mean)
            np.testing.assert_array_equal(fast_spread.m2, numpy_spread.m2)
            scale = numpy_spread.std(dims)
            scaled = rows / scale
            d1 = scaled[1:] - scaled[:-1]
            flat = ((d1[1:] - d1[:-1]) ** 2).ravel()
            long_enough = np.flatnonzero(lengths > 2)
            sizes = (lengths[long_enough] - 2) * dims
            want = np.zeros(lengths.size)
            starts = offsets[:-1][long_enough] * dims
            want[long_enough] = eq.run_sums(flat, starts, sizes) / sizes
            got = np.zeros(lengths.size)
            compiled.roughness_sums(rows, offsets, scale, got)
            np.testing.assert_array_equal(got, want)
    monkeypatch.setitem(sys.modules, "numba", None)  # without numba: the numpy code
    assert not eq._compiled(len(eps))


def test_end_state_within_the_task_catches_what_the_pooled_scaling_misses() -> None:
    """Two tasks whose final poses differ (so the pool's spread of those dimensions is
    large) and layouts that vary every episode: a break-off that stops 0.3 short of its
    task's final pose is lost in the pooled scaling and stands out within the task."""
    rng = np.random.default_rng(3)
    n, scope = 40, np.repeat([0, 1], 40)
    layout = rng.normal(0.0, 1.0, (2 * n, 4))  # object and goal positions
    final = np.where(scope[:, None] == 0, 0.0, 5.0) + rng.normal(0.0, 0.01, (2 * n, 2))
    last = np.hstack([layout, final])
    broke_off = np.array([3, 11, 25])
    last[broke_off, 4:] += 0.3
    pooled = end_state_hits(last, scope, 3.0, "pool")
    within = end_state_hits(last, scope, 3.0, "task")
    assert not pooled[broke_off].any()
    assert within[broke_off].all()
    assert int(within.sum()) == len(broke_off)  # and nothing else
    with pytest.raises(ConfigError, match="end_state"):
        flag_episodes(None, scope, cutoff=3.0, end_state="scope")  # type: ignore[arg-type]


def test_sieve_plus_end_state_drops_break_offs_that_sieve_plus_keeps(tmp_path: Path) -> None:
    """End to end: break-offs that never close the gripper form a rare pattern of their own
    at an ordinary length (no timeout); only the task-scaled end-state flags them."""
    rng = np.random.default_rng(4)
    eps = []
    for i in range(56):
        task_b = i >= 28
        closes = i not in (2, 9, 17)  # 2, 9, 17: break-offs of task A
        ep = _episode(rng, 40 + i % 5, closes=closes)
        state = ep["observation.state"]
        state[:, :2] += rng.normal(0.0, 1.0, 2)  # this episode's layout
        state[-1, 2] += 5.0 if task_b else 0.0  # task B ends higher
        if not closes:
            state[-1, 2] -= 0.3  # stopped short
        eps.append(ep)
    feats = dict(FEATURES)
    root = tmp_path / "ds"
    with LeRobotV3Writer(root, fps=10, features=feats) as writer:
        for i, data in enumerate(eps):
            writer.add_episode(data, task="task A" if i < 28 else "task B")
    kept, reasons = {}, {}
    for method in ("sieve-plus", "sieve-plus-end-state"):
        out = tmp_path / method
        argv = ["select", str(root), *_method_args(method), "--budget", "0.5", "--k", "3",
                "--gripper", "action[-1]", "--out", str(out), "--no-progress"]  # fmt: skip
        assert main(argv) == 0
        doc = json.loads((out / "selection.json").read_text())
        kept[method] = set(doc["selected_episodes"])
        table = pq.read_table(out / "episodes.parquet").to_pydict()
        reasons[method] = dict(zip(table["episode_index"], table["quality_reason"], strict=True))
        assert doc["quality"].get("end_state") == (None if method == "sieve-plus" else "task")
    broke_off = {2, 9, 17}
    assert kept["sieve-plus"] & broke_off  # the rare pattern is what exposure rewards
    assert not any("end-state" in reasons["sieve-plus"][e] for e in broke_off)
    assert all("end-state" in reasons["sieve-plus-end-state"][e] for e in broke_off)
    assert not kept["sieve-plus-end-state"] & broke_off
    assert len(kept["sieve-plus-end-state"]) == len(kept["sieve-plus"]) == 28


@pytest.mark.parametrize(
    "argv", [["--end-state", "task"], ["--quality", "3", "--end-state", "task"]]
)
def test_end_state_needs_the_quality_budget(
    tmp_path: Path, argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(5)
    root = _write(tmp_path / "ds", [_episode(rng, 40) for _ in range(8)])
    out = tmp_path / "sel"
    assert main(["select", str(root), "--budget", "0.5", "--out", str(out), *argv]) == 1
    assert "give --quality-budget" in capsys.readouterr().err
    assert not (out / "selection.json").exists()


def test_quality_flags_rough_and_long_episodes(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "ds", version="v2.1", n_episodes=12,
                        lengths=[30] * 10 + [30, 90], with_video=False)  # fmt: skip
    # episode 10: actions with heavy noise; episode 11: three times as long
    noise = np.random.default_rng(0).normal(0, 5.0, size=30 * 4).astype(np.float32)
    path = root / "data" / "chunk-000" / "episode_000010.parquet"
    edit_vector_column(path, "action", lambda v: v + noise)
    reader = open_dataset(root)
    flagged, info = rough_or_long(reader, reader.episode_indices, np.zeros(12, int), cutoff=3.0)
    assert np.flatnonzero(flagged).tolist() == [10, 11]
    assert (info["flagged_rough"], info["flagged_long"]) >= (1, 1)


def test_reason_texts_are_the_row_by_row_join() -> None:
    """The reasons are written once per combination of flags and shared by the episodes
    that have it: the same texts as joining each row's flagged names."""
    from sieve.stages.episode_quality import _reason_texts

    names = ["rough", "long", "timeout", "stall", "end-state", "failed"]
    rng = np.random.default_rng(4)
    matrix = rng.random((5000, len(names))) < 0.3
    matrix[:10] = False
    expected = [",".join(k for k, hit in zip(names, row, strict=True) if hit) for row in matrix]
    got = _reason_texts(names, matrix)
    assert got == expected
    assert got[:10] == [""] * 10
    assert len(set(got)) == 2 ** len(names)
    assert _reason_texts([], np.zeros((3, 0), dtype=bool)) == ["", "", ""]
    assert _reason_texts(names, np.zeros((0, len(names)), dtype=bool)) == []

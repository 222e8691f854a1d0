"""``--dataset-split exposure``: the budget moves across datasets by the exposure objective,
every dataset keeps its guaranteed part, and each folder is a separate run's with its count.

The datasets are written by the test factory: ``big`` repeats one gripper pattern (close,
then open) in all its 60 episodes; ``small`` has 12 episodes with five different gripper
patterns. Two state and two action dimensions (the last one the gripper) and ``--k 2`` make
the primitives the gripper's open and closed phases, so the structure is known.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from factories import make_dataset
from sieve.cli import main

FILES = ("selection.json", "episodes.parquet", "segments.parquet")
COMMON = ["--method", "sieve-plus", "--gripper", "action[-1]", "--k", "2", "--no-progress"]
SMALL_PATTERNS = [[], [8], [8, 16], [5, 12, 20, 26], [10, 20], [6, 30]]


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("inputs")
    kw = {"with_video": False, "tasks": ["pick up the cube"], "state_dim": 2, "action_dim": 2}
    big = make_dataset(root / "big", n_episodes=60, seed=1, lengths=[36] * 60,
                       gripper=[[10, 20] for _ in range(60)], **kw)  # fmt: skip
    small = make_dataset(root / "small", n_episodes=12, seed=2, lengths=[36] * 12,
                         gripper=[SMALL_PATTERNS[i % 6] for i in range(12)], **kw)  # fmt: skip
    return big, small


def _select(args: list[str]) -> dict:
    out = Path(args[args.index("--out") + 1])
    assert main(["select", *args, *COMMON]) == 0
    return json.loads((out / "mixture.json").read_text())


def _counts(doc: dict) -> list[tuple[int, int, int]]:
    return [
        (r["proportional_episodes"], r["guaranteed_episodes"], r["episodes_after"])
        for r in doc["datasets"]
    ]


def _mix(tmp_path: Path, body: str, pair: tuple[Path, Path]) -> Path:
    big, small = pair
    path = tmp_path / "mix.toml"
    path.write_text(
        f'dataset_split = "exposure"\nprimitives = "per-dataset"\n'
        f'[[datasets]]\nsource = "{big}"\n' + body.format(small=small)
    )
    return path


def test_the_small_diverse_dataset_gets_more_than_its_proportional_share(tmp_path, pair):
    out = tmp_path / "mix"
    doc = _select([*map(str, pair), "--budget", "12", "--out", str(out),
                   "--dataset-split", "exposure", "--primitives", "per-dataset"])  # fmt: skip
    assert doc["dataset_split"] == "exposure"
    assert doc["primitives"] == "per-dataset"
    assert doc["dataset_floor"] == 0.5
    (big_prop, big_floor, big_kept), (small_prop, small_floor, small_kept) = _counts(doc)
    # proportional: 12 of 72 episodes is 10 + 2; the floor guarantees half of each, 5 and 1;
    # the other six go where the exposure objective gains most: to the small dataset, whose
    # four patterns are barely shown, not to the big one's single repeated pattern
    assert (big_prop, small_prop) == (10, 2)
    assert (big_floor, small_floor) == (5, 1)
    assert small_kept > small_prop
    assert big_kept >= big_floor
    assert big_kept + small_kept == 12
    # each folder is a separate run with its count, so export and --dataset.episodes work
    for ds, row in zip(pair, doc["datasets"], strict=True):
        alone = tmp_path / f"alone-{ds.name}"
        assert main(["select", str(ds), "--budget", str(row["episodes_after"]),
                     "--out", str(alone), *COMMON]) == 0  # fmt: skip
        for name in FILES:
            assert (out / row["folder"] / name).read_bytes() == (alone / name).read_bytes()
    # the second run of a dataset whose count grew took the structure its first run found
    # (sieve.pipeline.reuse): it spent nothing on segmenting, encoding or the K search
    for row in doc["datasets"]:
        timings = json.loads((out / row["folder"] / "timings.json").read_text())
        grew = row["episodes_after"] != max(1, row["guaranteed_episodes"])
        assert ("primitives" not in timings and "encoding" not in timings) == grew, row["name"]
        assert "allocation" in timings
    subset = tmp_path / "subset"
    sel = out / "small" / "selection.json"
    assert main(["export", str(pair[1]), "--selection", str(sel), "--out", str(subset),
                 "--no-progress"]) == 0  # fmt: skip
    from sieve.io.dispatch import open_dataset

    assert open_dataset(subset).num_episodes == small_kept


def test_same_seed_same_result_and_floor_one_is_proportional(tmp_path, pair):
    args = [*map(str, pair), "--budget", "12", "--dataset-split", "exposure"]
    _select([*args, "--out", str(tmp_path / "a")])
    _select([*args, "--out", str(tmp_path / "b")])
    for name in ("mixture.json", "big/selection.json", "small/episodes.parquet"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    doc = _select([*args, "--dataset-floor", "1", "--out", str(tmp_path / "c")])
    assert [kept for _, _, kept in _counts(doc)] == [10, 2]


def test_a_floor_in_the_mixture_file_is_honoured(tmp_path, pair):
    # big is guaranteed 75% of the budget: 9 of 12, more than the exposure split gives it
    path = _mix(tmp_path, 'floor = 0.75\n[[datasets]]\nsource = "{small}"\n', pair)
    doc = _select(["--mixture", str(path), "--budget", "12", "--out", str(tmp_path / "m")])
    (_, big_floor, big_kept), (_, _, small_kept) = _counts(doc)
    assert big_floor == 9
    assert big_kept >= 9
    assert small_kept == 12 - big_kept


def test_a_cap_holds_the_dataset_and_keep_all_keeps_everything(tmp_path, pair):
    path = _mix(tmp_path, '[[datasets]]\nsource = "{small}"\ncap = 0.25\n', pair)
    doc = _select(["--mixture", str(path), "--budget", "12", "--out", str(tmp_path / "c")])
    assert [kept for _, _, kept in _counts(doc)] == [9, 3]  # small held at 25% of 12
    path = _mix(tmp_path, '[[datasets]]\nsource = "{small}"\nkeep_all = true\n', pair)
    doc = _select(["--mixture", str(path), "--budget", "20", "--out", str(tmp_path / "k")])
    assert [kept for _, _, kept in _counts(doc)] == [8, 12]
    sel = json.loads((tmp_path / "k" / "small" / "selection.json").read_text())
    assert sel["selected_episodes"] == list(range(12))


def test_one_dataset_gives_today_s_selection(tmp_path, pair):
    path = tmp_path / "one.toml"
    path.write_text(f'dataset_split = "exposure"\n[[datasets]]\nsource = "{pair[1]}"\n')
    _select(["--mixture", str(path), "--budget", "5", "--out", str(tmp_path / "mix")])
    assert main(["select", str(pair[1]), "--budget", "5", "--out", str(tmp_path / "alone"),
                 *COMMON]) == 0  # fmt: skip
    for name in FILES:
        mixed = (tmp_path / "mix" / "small" / name).read_bytes()
        assert mixed == (tmp_path / "alone" / name).read_bytes()


def test_shared_primitives_report_what_only_one_dataset_supplies(tmp_path, pair):
    # identical column layouts: auto shares the primitives
    doc = _select([*map(str, pair), "--budget", "12", "--out", str(tmp_path / "s"),
                   "--dataset-split", "exposure"])  # fmt: skip
    assert doc["primitives"] == "shared"
    coverage = doc["coverage"]
    assert coverage["num_primitives"] == 2
    # only the small dataset has one-segment episodes: the (c -> END) transition is its own
    ends = [t for t in coverage["terms"] if t["kind"] == "transition" and t["to"] is None]
    assert ends
    assert all(t["before"] == ["small"] for t in ends)
    assert coverage["datasets"]["small"]["only_here_before"] >= 1
    assert coverage["datasets"]["big"]["only_here_before"] == 0
    assert sum(kept for _, _, kept in _counts(doc)) == 12


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--method", "random"], "SIEVE method"),
        (["--dataset-split", "proportional", "--primitives", "shared"], "--primitives is for"),
        (["--dataset-split", "proportional", "--dataset-floor", "0.2"], "--dataset-floor is"),
        (["--dataset-floor", "1.5"], "dataset-floor"),
    ],
)
def test_bad_exposure_options_are_refused(tmp_path, pair, extra, message, capsys):
    split = [] if "--dataset-split" in extra else ["--dataset-split", "exposure"]
    args = ["select", *map(str, pair), "--budget", "12", "--out", str(tmp_path / "x"),
            *COMMON, *split, *extra]  # fmt: skip
    assert main(args) != 0
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x" / "mixture.json").exists()


def test_shared_primitives_need_one_feature_space(tmp_path, pair, capsys):
    other = make_dataset(tmp_path / "wide", n_episodes=6, with_video=False, state_dim=5,
                         action_dim=3, tasks=["wipe"], seed=4)  # fmt: skip
    args = ["select", str(pair[1]), str(other), "--budget", "6", "--out", str(tmp_path / "x"),
            *COMMON, "--dataset-split", "exposure", "--primitives", "shared"]  # fmt: skip
    assert main(args) != 0
    assert "one feature space" in capsys.readouterr().err

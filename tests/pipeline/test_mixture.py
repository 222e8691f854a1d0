"""Several datasets in one `sieve select`: the budget split, the folder names, mix.toml,
and the property that each dataset's selection is byte for byte a separate run's."""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path

import pytest

from factories import make_dataset
from sieve.cli import main
from sieve.errors import ConfigError
from sieve.pipeline.mixture import (
    MixtureDataset,
    folder_names,
    load_mixture,
    safe_folder_name,
    split_budget,
)

FILES = ("selection.json", "episodes.parquet", "segments.parquet")


# -- the split -------------------------------------------------------------------------------


def test_split_is_the_largest_remainder_of_the_proportional_shares():
    # 10 of 7+5+3 = 15: exact shares 14/3, 10/3, 2 -> 4, 3, 2 and one left, which goes to
    # the largest fractional part (2/3 of the first)
    assert split_budget([7, 5, 3], 10) == [5, 3, 2]
    # a tie of remainders goes to the earlier dataset: 3 of 4+4 -> 1.5 each
    assert split_budget([4, 4], 3) == [2, 1]
    assert split_budget([4, 4], 4) == [2, 2]


@pytest.mark.parametrize("seed", range(20))
def test_split_sums_to_the_budget_and_is_within_one_of_the_share(seed):
    import numpy as np

    rng = np.random.default_rng(seed)
    sizes = [int(s) for s in rng.integers(1, 500, size=int(rng.integers(1, 8)))]
    total = int(rng.integers(1, sum(sizes) + 1))
    counts = split_budget(sizes, total)
    assert sum(counts) == total
    for size, count in zip(sizes, counts, strict=True):
        share = Fraction(total * size, sum(sizes))
        assert abs(count - share) < 1
        assert 0 <= count <= size


def test_floor_cap_and_keep_all():
    # keep_all takes its 6 episodes out of the 20; the others share 14 in proportion (10:4)
    assert split_budget([10, 4, 6], 20, keep_all=[False, False, True]) == [10, 4, 6]
    # 14 over 30:10 is 10.5 and 3.5: the tie goes to the earlier dataset
    assert split_budget([30, 10, 6], 20, keep_all=[False, False, True]) == [11, 3, 6]
    # a floor of 40% of 10 episodes lifts the small dataset to 4; the big one keeps the rest
    assert split_budget([90, 10], 10) == [9, 1]
    assert split_budget([90, 10], 10, floors=[None, 0.4]) == [6, 4]
    # a cap of 50% holds the big one at 5; the rest goes to the other datasets
    assert split_budget([90, 5, 5], 10, caps=[0.5, None, None]) == [5, 3, 2]
    # a floor above the dataset's size is held at its size
    assert split_budget([90, 2], 10, floors=[None, 0.5]) == [8, 2]
    with pytest.raises(ConfigError, match="keep_all"):
        split_budget([5, 5], 4, keep_all=[True, False])
    with pytest.raises(ConfigError, match="floors"):
        split_budget([50, 50], 10, floors=[0.6, 0.6])
    with pytest.raises(ConfigError, match="caps"):
        split_budget([50, 50], 10, caps=[0.3, 0.3])


# -- folder names ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "safe"),
    [
        ("../x", "x"),
        ("..", "dataset"),
        ("", "dataset"),
        (".hidden", "hidden"),
        ("a b/c\\d\x00e", "a_b_c_d_e"),
        ("-rf", "rf"),
        ("ok.v1-2_3", "ok.v1-2_3"),
        ("x" * 300, "x" * 100),
    ],
)
def test_safe_folder_name(text, safe):
    assert safe_folder_name(text) == safe


def test_folder_names_are_unique_and_never_reserved(tmp_path):
    for name in ("a", "A", "mixture.json", "bridge/1.0.0"):
        (tmp_path / name).mkdir(parents=True, exist_ok=True)
    sources = ["a", "A", "other/a", "mixture.json", "bridge/1.0.0", "owner/repo@v2"]
    datasets = [MixtureDataset(source=str(tmp_path / s)) for s in sources[:2]]
    datasets += [
        MixtureDataset(source="other/a"),
        MixtureDataset(source=str(tmp_path / "mixture.json")),
    ]
    datasets += [
        MixtureDataset(source=str(tmp_path / "bridge/1.0.0")),
        MixtureDataset(source="owner/repo@v2"),
    ]
    datasets += [MixtureDataset(source="x", name="a")]
    names = folder_names(datasets)
    # the explicit name is placed first; the others get -2, -3 (compared without case)
    assert names == ["a-2", "A-3", "a-4", "mixture.json-dataset", "bridge-1.0.0", "repo", "a"]
    with pytest.raises(ConfigError, match="both named"):
        folder_names([MixtureDataset("x", name="n"), MixtureDataset("y", name="N")])


# -- mix.toml --------------------------------------------------------------------------------


def test_load_mixture_reads_each_dataset_s_options(tmp_path):
    (tmp_path / "ds").mkdir()
    (tmp_path / "keep.txt").write_text("1\n2\n")
    path = tmp_path / "mix.toml"
    path.write_text(
        'budget = 0.3\ndataset_split = "proportional"\n'
        '[[datasets]]\nsource = "ds"\nname = "first"\ngripper = "observation.state[-1]"\n'
        "gripper_invert = true\nfps = 15\nepisodes = [0, 3, 4]\nfloor = 0.1\ncap = 0.6\n"
        '[[datasets]]\nsource = "owner/name"\nexclude = "2-4"\nkeep_all = true\n'
        '[[datasets]]\nsource = "ds"\nepisodes = "@keep.txt"\n'
    )
    mix = load_mixture(path)
    assert mix.budget == "0.3"
    assert mix.dataset_split == "proportional"
    first, second, third = mix.datasets
    assert first.source == str(tmp_path / "ds")
    assert first.name == "first"
    assert dict(first.options) == {
        "gripper": "observation.state[-1]",
        "gripper_invert": True,
        "fps": 15.0,
        "episodes": "0,3,4",
    }
    assert (first.floor, first.cap, first.keep_all) == (0.1, 0.6, False)
    assert second.source == "owner/name"
    assert second.keep_all
    assert dict(second.options) == {"exclude_episodes": "2-4"}
    assert third.options["episodes"] == "@" + str(tmp_path / "keep.txt")


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ('[[datasets]]\nsource = "a"\ncolour = 1\n', "unknown key 'colour'"),
        ('[[datasets]]\nsource = "a"\nname = "../x"\n', "cannot be a folder name"),
        ('[[datasets]]\nsource = "a"\nname = "mixture.json"\n', "reserved"),
        ('[[datasets]]\nsource = "a"\nfloor = 1.5\n', "floor is a share"),
        ('[[datasets]]\nsource = "a"\nfloor = 0.5\ncap = 0.2\n', "above cap"),
        ('[[datasets]]\nsource = "a"\nfps = "fast"\n', "fps must be"),
        ('[[datasets]]\nsource = "a"\ngripper_invert = 1\n', "gripper_invert must be"),
        ('[[datasets]]\nname = "a"\n', "source"),
        ("budget = 0.5\n", "lists no datasets"),
        ('dataset_split = "best"\n[[datasets]]\nsource = "a"\n', "dataset_split"),
        ('primitives = "one"\n[[datasets]]\nsource = "a"\n', "primitives"),
        ('dataset_floor = 2\n[[datasets]]\nsource = "a"\n', "dataset_floor is a share"),
        ("[[datasets]\n", "not valid TOML"),
    ],
)
def test_load_mixture_refuses_bad_files(tmp_path, body, message):
    path = tmp_path / "mix.toml"
    path.write_text(body)
    with pytest.raises(ConfigError, match=message):
        load_mixture(path)


# -- the whole run ---------------------------------------------------------------------------


def _three(tmp_path: Path) -> list[Path]:
    """Three datasets with different fps, tasks, layouts, sizes and gripper conventions."""
    a = make_dataset(tmp_path / "in" / "alpha", n_episodes=14, fps=10, with_video=False,
                     tasks=["pick up the cube", "open the drawer"], seed=1)  # fmt: skip
    b = make_dataset(tmp_path / "in" / "beta", version="v2.1", n_episodes=9, fps=30,
                     with_video=False, tasks=["stack the blocks"], state_dim=6, action_dim=3,
                     seed=2, gripper=[[4, 12, 20] for _ in range(9)])  # fmt: skip
    # gripper feature names that say nothing: the signal is given in each run
    c = make_dataset(tmp_path / "in" / "gamma", n_episodes=7, fps=15, with_video=False,
                     tasks=["push the button", "wipe"], seed=3, gripper_names=False,
                     lengths=[40, 52, 44, 60, 38, 48, 56])  # fmt: skip
    return [a, b, c]


def _select(args: list[str]) -> None:
    assert main(["select", *args, "--no-progress"]) == 0


def test_proportional_reproduces_separate_runs_byte_for_byte(tmp_path):
    datasets = _three(tmp_path)
    out = tmp_path / "mix"
    common = ["--seed", "3", "--method", "sieve-plus", "--gripper", "action[-1]"]
    _select([*map(str, datasets), "--budget", "0.4", "--out", str(out), *common])
    doc = json.loads((out / "mixture.json").read_text())
    # 0.4 of 30 episodes = 12, split 14:9:7 -> 5.6, 3.6, 2.8 -> 5, 3, 2 and the two left go
    # to the largest remainders: 0.8 (gamma), then 0.6 (alpha, before beta's tie)
    assert doc["budget_episodes"] == 12
    counts = [d["episodes_after"] for d in doc["datasets"]]
    assert counts == [6, 3, 3]
    for ds, row, count in zip(datasets, doc["datasets"], counts, strict=True):
        alone = tmp_path / f"alone-{ds.name}"
        _select([str(ds), "--budget", str(count), "--out", str(alone), *common])
        for name in FILES:
            assert (out / row["folder"] / name).read_bytes() == (alone / name).read_bytes(), name
        kept = json.loads((alone / "selection.json").read_text())["selected_episodes"]
        assert row["selected_episodes"] == kept


def test_one_dataset_given_as_a_list_is_today_s_run(tmp_path):
    ds = _three(tmp_path)[0]
    _select([str(ds), "--budget", "0.5", "--out", str(tmp_path / "one")])
    assert not (tmp_path / "one" / "mixture.json").exists()
    marker = json.loads((tmp_path / "one" / ".sieve-output.json").read_text())
    assert marker["command"] == "select"


def test_mixture_json_counts_frames_and_weights_from_the_inputs(tmp_path):
    from sieve.io.dispatch import open_dataset

    datasets = _three(tmp_path)
    out = tmp_path / "mix"
    _select([*map(str, datasets), "--budget", "11", "--out", str(out), "--gripper", "action[-1]"])
    doc = json.loads((out / "mixture.json").read_text())
    assert doc["budget"] == 11
    assert doc["budget_episodes"] == 11
    assert doc["dataset_split"] == "proportional"
    frames_after = []
    for ds, row in zip(datasets, doc["datasets"], strict=True):
        reader = open_dataset(ds)
        lengths = {e: reader.episode_length(e) for e in reader.episode_indices.tolist()}
        sel = json.loads((out / row["folder"] / "selection.json").read_text())
        kept = sel["selected_episodes"]
        assert row["source"] == str(ds)
        assert row["path"] == str(ds.absolute())
        assert row["episodes_before"] == len(lengths) == sel["num_episodes"]
        assert row["frames_before"] == sum(lengths.values())
        assert row["episodes_after"] == len(kept) == row["budget_episodes"]
        assert row["frames_after"] == sum(lengths[e] for e in kept)
        assert row["kept_share"] == pytest.approx(len(kept) / len(lengths))
        frames_after.append(row["frames_after"])
    assert [r["episodes_after"] for r in doc["datasets"]] == split_budget([14, 9, 7], 11)
    for row, frames in zip(doc["datasets"], frames_after, strict=True):
        assert row["weight_by_frames"] == pytest.approx(frames / sum(frames_after))
        assert row["weight_by_episodes"] == pytest.approx(row["episodes_after"] / 11)
    assert doc["frames_after"] == sum(frames_after)

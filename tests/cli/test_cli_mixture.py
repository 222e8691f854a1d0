"""`sieve select --mixture mix.toml` and `sieve select A B C` end to end: per-dataset
options (LeRobot and RLDS), the snippets, hostile names, reruns and the output guard."""

from __future__ import annotations

import ast
import json
import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from factories import make_dataset
from sieve.cli import main
from sieve.io.dispatch import open_dataset
from sieve.io.rlds.writer import write_rlds

FILES = ("selection.json", "episodes.parquet", "segments.parquet")


def _select(args: list[str]) -> int:
    return main(["select", *args, "--no-progress"])


def _rlds(root: Path) -> Path:
    """An RLDS builder folder made from a small LeRobot dataset (the gripper in action[-1])."""
    lengths = [30, 34, 38, 42, 46, 30, 34, 38]
    src = make_dataset(root / "src", n_episodes=8, with_video=False, seed=7,
                       tasks=["sweep", "pour"], lengths=lengths)  # fmt: skip
    reader = open_dataset(src)
    episodes = []
    for ep in reader.episode_indices.tolist():
        data = reader.read_episode(ep, ["observation.state", "action"])
        n = reader.episode_length(ep)
        steps = {
            "observation/state": data["observation.state"],
            "action": data["action"],
            "is_first": np.arange(n) == 0,
            "language_instruction": [reader.episode_task(ep)] * n,
        }
        episodes.append({"steps": steps})
    feats = {
        "observation/state": ("float32", (8,)),
        "action": ("float32", (4,)),
        "is_first": ("bool", ()),
        "language_instruction": ("text", ()),
    }
    return write_rlds(root / "rlds", "corpus", {"train": episodes}, step_features=feats)


@pytest.fixture
def inputs(tmp_path):
    a = make_dataset(tmp_path / "in" / "alpha", n_episodes=12, fps=10, with_video=False,
                     tasks=["pick up the cube", "open the drawer"], seed=1)  # fmt: skip
    c = make_dataset(tmp_path / "in" / "gamma", version="v2.1", n_episodes=7, fps=15,
                     with_video=False, tasks=["wipe"], seed=3, state_dim=6,
                     action_dim=3)  # fmt: skip
    return {"alpha": a, "rlds": _rlds(tmp_path / "in"), "gamma": c}


def test_mixture_file_gives_each_dataset_its_own_options(tmp_path, inputs):
    mix = tmp_path / "mix.toml"
    mix.write_text(
        "budget = 0.5\n"
        # alpha: the opening in the state (larger = open), ten of its episodes
        f'[[datasets]]\nsource = "{inputs["alpha"]}"\nname = "arm-a"\n'
        'gripper = "observation.state[-1]"\ngripper_invert = true\nepisodes = "0-9"\n'
        # RLDS: its own frame rate and gripper column
        f'[[datasets]]\nsource = "{inputs["rlds"]}"\nfps = 5\ngripper = "action[-1]"\n'
        # gamma: kept whole, without episode 0
        f'[[datasets]]\nsource = "{inputs["gamma"]}"\nkeep_all = true\nexclude = [0]\n'
    )
    out = tmp_path / "mix"
    assert _select(["--mixture", str(mix), "--out", str(out), "--seed", "2"]) == 0
    doc = json.loads((out / "mixture.json").read_text())
    rows = {r["name"]: r for r in doc["datasets"]}
    assert list(rows) == ["arm-a", "corpus-1.0.0", "gamma"]
    # 0.5 of 10 + 8 + 6 = 12; gamma keeps its 6, the other two share 6 as 10:8 -> 3.33, 2.67
    assert doc["budget_episodes"] == 12
    assert [r["episodes_after"] for r in rows.values()] == [3, 3, 6]
    assert rows["gamma"]["selected_episodes"] == [1, 2, 3, 4, 5, 6]
    gamma = json.loads((out / "gamma" / "selection.json").read_text())
    assert gamma["budget"] == 1.0
    assert rows["arm-a"]["episodes_before"] == 10
    assert set(rows["arm-a"]["selected_episodes"]) <= set(range(10))
    # each folder is what a separate run with the same options and count writes
    alone = {
        "arm-a": [str(inputs["alpha"]), "--gripper", "observation.state[-1]", "--gripper-invert",
                  "--episodes", "0-9", "--budget", "3"],
        "corpus-1.0.0": [str(inputs["rlds"]), "--fps", "5", "--gripper", "action[-1]",
                         "--budget", "3"],
        "gamma": [str(inputs["gamma"]), "--exclude-episodes", "0", "--budget", "1.0"],
    }  # fmt: skip
    for name, args in alone.items():
        single = tmp_path / f"alone-{name}"
        assert _select([*args, "--out", str(single), "--seed", "2"]) == 0
        for file in FILES:
            assert (out / name / file).read_bytes() == (single / file).read_bytes(), (name, file)
    sel = json.loads((out / "corpus-1.0.0" / "selection.json").read_text())
    assert sel["config"]["encoder_options"]["gripper"] == "action[-1]"
    assert sel["dataset"]["version"] == "rlds"


def _assigned(path: Path, name: str) -> object:
    """The literal assigned to ``name`` in a Python snippet (parsed, never run)."""
    tree = ast.parse(path.read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and node.targets[0].id == name:  # type: ignore[attr-defined]
            return ast.literal_eval(node.value)
    raise AssertionError(f"{name} is not assigned in {path}")


def test_snippets_parse_and_list_the_kept_episodes(tmp_path, inputs):
    yaml = pytest.importorskip("yaml")
    out = tmp_path / "mix"
    args = [str(inputs["alpha"]), str(inputs["gamma"]), "--budget", "0.4", "--out", str(out)]
    assert _select(args) == 0
    doc = json.loads((out / "mixture.json").read_text())
    kept = {r["name"]: r["selected_episodes"] for r in doc["datasets"]}
    weights = {r["name"]: r["weight_by_frames"] for r in doc["datasets"]}
    assert sum(weights.values()) == pytest.approx(1.0)
    for snippet in out.glob("*.py"):
        assert snippet.read_text().startswith("# Written by sieve")
        assert "share of the kept frames" in snippet.read_text() or "lerobot" in snippet.name

    lerobot = _assigned(out / "lerobot_episodes.py", "SIEVE_EPISODES")
    assert {d["name"]: d["episodes"] for d in lerobot} == kept
    assert {d["name"]: d["root"] for d in lerobot} == {
        "alpha": str(inputs["alpha"].absolute()),
        "gamma": str(inputs["gamma"].absolute()),
    }
    lines = [ln for ln in (out / "lerobot_args.txt").read_text().splitlines() if ln[:1] != "#"]
    for line, name in zip(lines, kept, strict=True):
        flags = dict(word.split("=", 1) for word in shlex.split(line))
        assert json.loads(flags["--dataset.episodes"]) == kept[name]
        assert flags["--dataset.root"] == str(inputs[name].absolute())

    oxe = _assigned(out / "openvla_octo_mixture.py", "SIEVE_MIXTURE")
    assert [n for n, _ in oxe] == list(kept)
    assert dict(oxe) == pytest.approx(weights, abs=1e-6)
    gr00t = yaml.safe_load((out / "gr00t_mix_ratio.yaml").read_text())
    assert [d["mix_ratio"] for d in gr00t["datasets"]] == pytest.approx(
        list(weights.values()), abs=1e-6
    )
    assert [d["dataset_paths"] for d in gr00t["datasets"]] == [
        [str(inputs[n].absolute())] for n in kept
    ]
    star = _assigned(out / "starvla_mixture.py", "DATASET_NAMED_MIXTURES")
    (triples,) = star.values()
    assert [(n, r) for n, _, r in triples] == [("alpha", "test_arm"), ("gamma", "test_arm")]
    # each folder's selection is what `sieve export` takes
    subset = tmp_path / "subset"
    code = main(["export", str(inputs["gamma"]), "--selection",
                 str(out / "gamma" / "selection.json"), "--out", str(subset)])  # fmt: skip
    assert code == 0
    assert open_dataset(subset).num_episodes == len(kept["gamma"])


def test_hostile_dataset_names_stay_inside_out(tmp_path):
    names = ["...", "-x;rm -rf", "mixture.json"]
    sources = [make_dataset(tmp_path / "in" / n, n_episodes=5, with_video=False, seed=i)
               for i, n in enumerate(names)]  # fmt: skip
    out = tmp_path / "runs" / "mix"
    assert _select([*map(str, sources), "--budget", "0.6", "--out", str(out)]) == 0
    doc = json.loads((out / "mixture.json").read_text())
    assert [r["folder"] for r in doc["datasets"]] == ["dataset", "x_rm_-rf", "mixture.json-dataset"]
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["mix"]
    for path in out.rglob("*"):
        assert path.resolve().is_relative_to(out.resolve())
    assert json.loads((out / "mixture.json").read_text())["format"] == 1  # still the mixture's
    # a name asked for in mix.toml that is not a plain folder name is refused
    mix = tmp_path / "mix.toml"
    mix.write_text(f'[[datasets]]\nsource = "{sources[0]}"\nname = "../x"\n')
    other = tmp_path / "runs" / "other"
    assert _select(["--mixture", str(mix), "--budget", "2", "--out", str(other)]) == 1
    assert not other.exists()
    assert not (tmp_path / "runs" / "x").exists()


def _stamps(folder: Path) -> dict[str, int]:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in folder.rglob("*.parquet")}


def test_rerun_reuses_caches_and_replaces_the_previous_mixture(tmp_path, inputs):
    out = tmp_path / "mix"
    three = [
        str(inputs["alpha"]),
        str(inputs["rlds"]),
        str(inputs["gamma"]),
        "--gripper",
        "action[-1]",
    ]
    assert _select([*three, "--budget", "0.5", "--out", str(out)]) == 0
    first = (out / "mixture.json").read_bytes()
    shards = _stamps(out / "alpha" / "embeddings")
    assert shards
    (out / "notes.txt").write_text("mine")
    assert _select([*three, "--budget", "0.5", "--out", str(out)]) == 0
    assert (out / "mixture.json").read_bytes() == first
    assert _stamps(out / "alpha" / "embeddings") == shards  # the cache was reused, not rewritten
    # fewer datasets: the folder of the one left out goes; the user's file stays
    assert _select([str(inputs["alpha"]), str(inputs["gamma"]), "--budget", "0.5",
                    "--out", str(out)]) == 0  # fmt: skip
    doc = json.loads((out / "mixture.json").read_text())
    assert [r["name"] for r in doc["datasets"]] == ["alpha", "gamma"]
    assert not (out / "corpus-1.0.0").exists()
    assert (out / "notes.txt").read_text() == "mine"
    # a mixture folder is not a single run's, and the other way round
    assert _select([str(inputs["alpha"]), "--budget", "0.5", "--out", str(out)]) == 1
    single = tmp_path / "single"
    assert _select([str(inputs["alpha"]), "--budget", "0.5", "--out", str(single)]) == 0
    assert _select([*three, "--budget", "0.5", "--out", str(single)]) == 1
    assert not (single / "mixture.json").exists()


def test_mixture_refuses_options_that_belong_to_one_dataset(tmp_path, inputs, capsys):
    two = [str(inputs["alpha"]), str(inputs["gamma"]), "--out", str(tmp_path / "m")]
    assert _select([*two, "--budget", "0.5", "--episodes", "0-3"]) == 1
    assert "--mixture" in capsys.readouterr().err
    assert _select(two) == 1
    assert "--budget is required" in capsys.readouterr().err
    one = [str(inputs["alpha"]), "--out", str(tmp_path / "s"), "--budget", "0.5"]
    assert _select([*one, "--dataset-split", "proportional"]) == 1
    assert not (tmp_path / "m").exists()
    assert not (tmp_path / "s").exists()


# The shapes the stacks document for a mixture, restated here from their own definitions:
# - OpenVLA (prismatic/vla/datasets/rlds/oxe/mixtures.py): OXE_NAMED_MIXTURES is a
#   Dict[str, List[Tuple[str, float]]]; Octo's make_oxe_dataset_kwargs_and_weights takes a
#   mixture name or a Sequence[Tuple[str, float]] and loops ``for name, weight in ...``.
# - GR00T (gr00t/configs/data/data_config.py): DataConfig(datasets=[SingleDatasetConfig,
#   ...]) with SingleDatasetConfig(dataset_paths, embodiment_tag=None, mix_ratio=1.0,
#   dataset_type="physical_embodiment", val_dataset_path=None); the ratios are normalised
#   over the list.
# - starVLA (dataloader/gr00t_lerobot/mixtures.py): DATASET_NAMED_MIXTURES[data_mix] is
#   read as ``for data_name, weight, robot_type in ...``.
# None of them reads TOML; lerobot takes --dataset.episodes=[...] (a list literal).


@dataclass
class _Gr00tSingleDatasetConfig:
    dataset_paths: list[Any]
    embodiment_tag: str | None = None
    mix_ratio: float = 1.0
    dataset_type: str = "physical_embodiment"
    val_dataset_path: str | None = None


@dataclass
class _Gr00tDataConfig:
    datasets: list[_Gr00tSingleDatasetConfig] = field(default_factory=list)


def _is_pair(item: object) -> bool:
    return (
        isinstance(item, tuple)
        and len(item) == 2
        and isinstance(item[0], str)
        and isinstance(item[1], float)
    )


def test_snippets_take_the_shapes_each_stack_documents(tmp_path, inputs):
    yaml = pytest.importorskip("yaml")
    out = tmp_path / "mix"
    args = [str(inputs["alpha"]), str(inputs["rlds"]), str(inputs["gamma"]), "--budget", "0.5",
            "--gripper", "action[-1]", "--out", str(out)]  # fmt: skip
    assert _select(args) == 0
    doc = json.loads((out / "mixture.json").read_text())
    names = [r["name"] for r in doc["datasets"]]
    frames = {r["name"]: r["weight_by_frames"] for r in doc["datasets"]}

    # OpenVLA / Octo: a named mixture is a list of (str, float) pairs
    oxe = _assigned(out / "openvla_octo_mixture.py", "SIEVE_MIXTURE")
    named: dict[str, list[tuple[str, float]]] = {"sieve": oxe}  # type: ignore[dict-item]
    assert isinstance(named["sieve"], list)
    assert all(_is_pair(item) for item in named["sieve"])
    assert {name: weight for name, weight in named["sieve"]} == pytest.approx(frames, abs=1e-6)

    # GR00T: each entry builds a SingleDatasetConfig (an unknown key would raise TypeError)
    raw = yaml.safe_load((out / "gr00t_mix_ratio.yaml").read_text())
    assert set(raw) == {"datasets"}
    config = _Gr00tDataConfig([_Gr00tSingleDatasetConfig(**d) for d in raw["datasets"]])
    assert len(config.datasets) == len(names)
    for entry, row in zip(config.datasets, doc["datasets"], strict=True):
        assert entry.dataset_paths == [row["path"]]
        assert Path(entry.dataset_paths[0]).is_dir()
        assert isinstance(entry.embodiment_tag, str)
        assert isinstance(entry.mix_ratio, float)
    ratios = [d.mix_ratio for d in config.datasets]
    assert sum(ratios) == pytest.approx(1.0, abs=1e-5)

    # starVLA: one named mixture of (data_name, weight, robot_type) triples
    star = _assigned(out / "starvla_mixture.py", "DATASET_NAMED_MIXTURES")
    assert isinstance(star, dict)
    assert list(star) == ["sieve_mixture"]
    seen = []
    for data_name, weight, robot_type in star["sieve_mixture"]:
        assert isinstance(data_name, str)
        assert isinstance(weight, float)
        assert isinstance(robot_type, str)
        seen.append((data_name, weight))
    assert dict(seen) == pytest.approx(frames, abs=1e-6)


def test_lerobot_loads_each_dataset_s_kept_episodes(tmp_path):
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except ImportError as exc:
        pytest.skip(
            f"not run: lerobot is not importable ({exc}); with lerobot installed (0.6 needs"
            " Python >= 3.12, 0.4 reads the same v3.0 datasets on 3.11) this test loads each"
            " dataset of a mixture with LeRobotDataset(repo_id, root=..., episodes=...)"
        )
    sources = [
        make_dataset(tmp_path / "in" / "left", n_episodes=9, with_video=False, seed=4),
        make_dataset(tmp_path / "in" / "right", n_episodes=6, with_video=False, seed=5,
                     tasks=["wipe"]),
    ]  # fmt: skip
    out = tmp_path / "mix"
    assert _select([*map(str, sources), "--budget", "0.5", "--out", str(out)]) == 0
    listed = _assigned(out / "lerobot_episodes.py", "SIEVE_EPISODES")
    assert isinstance(listed, list)
    assert len(listed) == 2
    for entry, source in zip(listed, sources, strict=True):
        ds = LeRobotDataset(entry["repo_id"], root=entry["root"], episodes=entry["episodes"])
        kept = sorted(entry["episodes"])
        assert 0 < len(kept) < open_dataset(source).num_episodes
        assert ds.num_episodes == len(kept)
        assert sorted({int(e) for e in ds.hf_dataset["episode_index"]}) == kept
        reader = open_dataset(source)
        assert ds.num_frames == sum(reader.episode_length(e) for e in kept)

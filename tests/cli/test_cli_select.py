"""`sieve select` driven in-process on a features parquet written in tmp_path."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from sieve.cli import main
from sieve.features.table import SegmentFeatures


@pytest.fixture
def features_file(tmp_path):
    rng = np.random.default_rng(0)
    centres = rng.normal(size=(4, 16)) * 4
    templates = [(0, 1), (2,), (1, 2, 3), (3, 0)]
    labels, episode, segment = [], [], []
    for ep in range(160):
        pattern = templates[ep % 4]
        labels += pattern
        episode += [ep] * len(pattern)
        segment += list(range(len(pattern)))
    values = centres[labels] + rng.normal(size=(len(labels), 16)) * 0.05
    path = tmp_path / "segments.parquet"
    SegmentFeatures.from_arrays(values, episode, segment).to_parquet(path)
    return path


def test_select_from_features(tmp_path, features_file, capsys):
    out = tmp_path / "run"
    code = main(
        [
            "select",
            "--method",
            "sieve",
            "--features",
            str(features_file),
            "--budget",
            "0.25",
            "--out",
            str(out),
            "--k",
            "4",
            "--seed",
            "1",
            "--no-progress",
        ]
    )
    assert code == 0
    doc = json.loads((out / "selection.json").read_text())
    assert len(doc["selected_episodes"]) == 40
    assert doc["k"] == 4
    assert doc["seed"] == 1
    assert doc["method"] == "sieve"
    eps = pq.read_table(out / "episodes.parquet")
    assert eps.num_rows == 160
    assert sum(eps.column("selected").to_pylist()) == 40
    segs = pq.read_table(out / "segments.parquet")
    assert segs.num_rows == 160 // 4 * 8
    assert segs.column("start_frame").null_count == segs.num_rows
    printed = capsys.readouterr().out
    assert "160 -> 40" in printed
    assert "buckets (patterns)  4, 4 kept" in printed


def test_search_options_and_ablation_flags(tmp_path, features_file):
    out = tmp_path / "run"
    code = main(
        [
            "select",
            "--method",
            "sieve",
            "--features",
            str(features_file),
            "--budget",
            "30",
            "--out",
            str(out),
            "--k-range",
            "2:6",
            "--k-candidates",
            "3",
            "--k-sample",
            "0.5",
            "--no-transitions",
            "--within",
            "random",
            "--weights",
            "mean",
            "--no-progress",
        ]
    )
    assert code == 0
    doc = json.loads((out / "selection.json").read_text())
    assert [e["k"] for e in doc["k_curve"]] == [2, 4, 6]
    assert doc["method"] == "sieve-no-transitions-within-random"
    assert doc["config"]["weights"] == "mean"
    assert doc["config"]["transitions"] is False
    assert doc["budget"] == 30
    assert len(doc["selected_episodes"]) == 30


def test_baseline_method_through_the_same_writer(tmp_path, features_file):
    out = tmp_path / "run"
    assert (
        main(
            [
                "select",
                "--method",
                "sieve",
                "--features",
                str(features_file),
                "--budget",
                "10",
                "--out",
                str(out),
                "--method",
                "random",
                "--no-progress",
            ]
        )
        == 0
    )
    doc = json.loads((out / "selection.json").read_text())
    assert doc["method"] == "random"
    assert len(doc["selected_episodes"]) == 10


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--budget", "1.5"], "budget fraction must be in (0, 1], got 1.5"),
        (["--budget", "161"], "budget of 161 episodes is larger than the dataset (160 episodes)"),
        (["--budget", "0.5", "--k", "100000"], "k=100000 is larger than the number of segments"),
        (["--budget", "0.5", "--k", "3", "--k-range", "2:5"], "cannot be combined with --k-range"),
        (["--budget", "0.5", "--no-transitions", "--no-primitives"], "objective empty"),
        (["--budget", "0.5", "--method", "nonsense"], "unknown method 'nonsense'"),
        (
            ["--budget", "0.5", "--episodes", "0-9,500"],
            "--episodes names episode(s) [500] that --features",
        ),
        (["--budget", "0.5", "--exclude-episodes", "0-159"], "leave no episode of --features"),
    ],
)
def test_bad_arguments_fail_cleanly(tmp_path, features_file, capsys, extra, message):
    out = tmp_path / "run"
    code = main(
        [
            "select",
            "--method",
            "sieve",
            "--features",
            str(features_file),
            "--out",
            str(out),
            "--no-progress",
            *extra,
        ]
    )
    assert code == 1
    assert message in capsys.readouterr().err
    assert not (out / "selection.json").exists()


def test_bad_features_file(tmp_path, capsys):
    import pyarrow as pa

    pq.write_table(
        pa.table({"episode_index": [0, 0], "segment_index": [0, 0], "feature": [[1.0], [2.0]]}),
        tmp_path / "dup.parquet",
    )
    code = main(
        [
            "select",
            "--method",
            "sieve",
            "--features",
            str(tmp_path / "dup.parquet"),
            "--budget",
            "1",
            "--out",
            str(tmp_path / "o"),
            "--no-progress",
        ]
    )
    assert code == 1
    assert "episode 0 segment 0 appears more than once" in capsys.readouterr().err


def test_select_dataset_end_to_end(tmp_path, capsys):
    from factories import make_dataset

    root = make_dataset(tmp_path / "ds", n_episodes=10, with_video=False, seed=2)
    out = tmp_path / "run"
    code = main(
        [
            "select",
            str(root),
            "--budget",
            "0.5",
            "--out",
            str(out),
            "--k",
            "3",
            "--report",
            "--no-progress",
        ]
    )
    assert code == 0, capsys.readouterr().err
    doc = json.loads((out / "selection.json").read_text())
    assert len(doc["selected_episodes"]) == 5
    assert doc["dataset"]["path"] == str(root.resolve())
    segs = pq.read_table(out / "segments.parquet")
    assert segs.column("start_frame").null_count == 0
    assert "<html" in (out / "report.html").read_text().lower()


def test_episode_flags_restrict_a_features_run(tmp_path, features_file):
    out = tmp_path / "run"
    args = [
        "select",
        "--method",
        "sieve",
        "--features",
        str(features_file),
        "--budget",
        "10",
        "--k",
        "4",
    ]
    args += ["--episodes", "0-59", "--exclude-episodes", "10-19,900", "--out", str(out)]
    assert main([*args, "--no-progress"]) == 0
    eps = pq.read_table(out / "episodes.parquet").column("episode_index").to_pylist()
    assert eps == [*range(10), *range(20, 60)]  # 900 is not there: only logged
    doc = json.loads((out / "selection.json").read_text())
    assert len(doc["selected_episodes"]) == 10
    assert set(doc["selected_episodes"]) <= set(eps)


def test_report_of_a_features_only_run_explains_the_missing_gallery(tmp_path, features_file):
    # A `--features` run knows no frame spans: the report still renders, and the gallery
    # says why it has no frames instead of failing on the null spans.
    out = tmp_path / "run"
    args = [
        "select",
        "--method",
        "sieve",
        "--features",
        str(features_file),
        "--budget",
        "0.5",
        "--out",
        str(out),
    ]
    assert main([*args, "--k", "4", "--report"]) == 0
    html = (out / "report.html").read_text()
    assert "no frame spans" in html
    assert "data:image/jpeg" not in html


def test_k_sample_min_flag_controls_the_search_sample(tmp_path, features_file):
    # 160 episodes: the default floor samples all of them; --k-sample-min 0 keeps 10% (16)
    sizes = {}
    for floor in ("1000", "0"):
        out = tmp_path / f"run{floor}"
        args = [
            "select",
            "--method",
            "sieve",
            "--features",
            str(features_file),
            "--budget",
            "0.5",
            "--out",
            str(out),
        ]
        assert main([*args, "--k-range", "2:6", "--k-sample-min", floor]) == 0
        sizes[floor] = json.loads((out / "selection.json").read_text())
    assert sizes["1000"]["config"]["primitives"]["k_sample_min"] == 1000
    # R counts sampled episodes reaching a cluster, so it is bounded by the sample size
    assert max(e["R"] for e in sizes["0"]["k_curve"]) <= 16
    assert max(e["R"] for e in sizes["1000"]["k_curve"]) > 16


def test_dataset_selection_caches_segment_features_and_reuses_them(tmp_path, caplog):
    from factories import make_dataset

    root = make_dataset(tmp_path / "ds", n_episodes=12, with_video=False, seed=3)
    out = tmp_path / "run"
    args = ["select", str(root), "--budget", "0.5", "--out", str(out), "--no-progress"]
    assert main([*args, "--k", "3"]) == 0
    first = (out / "selection.json").read_bytes()
    stores = list((out / "embeddings").iterdir())
    assert len(stores) == 1
    assert any(stores[0].glob("*.parquet"))
    caplog.clear()
    with caplog.at_level("INFO", logger="sieve"):
        assert main([*args, "--k", "3"]) == 0
    assert "reusing 12 of 12 episodes from the embedding store" in caplog.text
    assert (out / "selection.json").read_bytes() == first
    # --no-cache: same selection, nothing kept
    other = tmp_path / "nocache"
    base = ["select", str(root), "--budget", "0.5", "--no-progress", "--k", "3"]
    assert main([*base, "--out", str(other), "--no-cache"]) == 0
    assert not (other / "embeddings").exists()
    assert (other / "selection.json").read_bytes() == first


def test_pca_fit_rows_is_recorded_and_checked(tmp_path) -> None:
    import json

    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    from sieve.cli import main

    rng = np.random.default_rng(0)
    rows = {"episode_index": [], "segment_index": [], "feature": []}
    for ep in range(120):
        for seg in range(2):
            rows["episode_index"].append(ep)
            rows["segment_index"].append(seg)
            rows["feature"].append(rng.normal(size=12).astype(np.float32).tolist())
    path = tmp_path / "f.parquet"
    pq.write_table(pa.table(rows), path)
    out = tmp_path / "run"
    argv = ["select", "--method", "sieve", "--features", str(path), "--budget", "0.5",
            "--out", str(out), "--pca-fit-rows", "100", "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    pca = json.loads((out / "selection.json").read_text())["pca"]
    assert pca["fit_rows"] == 100
    assert pca["fit_sample"] == "segments"  # one row group: rows are sampled
    assert 0 < pca["explained_variance"] <= 1
    # the same file in row groups of 2 segments: whole groups are sampled, and said so
    grouped = tmp_path / "grouped.parquet"
    pq.write_table(pa.table(rows), grouped, row_group_size=2)
    argv = ["select", "--method", "sieve", "--features", str(grouped), "--budget", "0.5", "--out",
            str(tmp_path / "run2"), "--pca-fit-rows", "140", "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    pca = json.loads((tmp_path / "run2" / "selection.json").read_text())["pca"]
    assert (pca["fit_sample"], pca["fit_rows"]) == ("row groups", 140)
    bad = ["select", "--method", "sieve", "--features", str(path), "--budget", "0.5", "--out",
           str(tmp_path / "bad"), "--pca-fit-rows", "0", "--no-progress"]  # fmt: skip
    assert main(bad) == 1
    assert not (tmp_path / "bad" / "selection.json").exists()


def test_read_workers_give_the_same_selection(tmp_path, capsys):
    from factories import make_dataset

    root = make_dataset(
        tmp_path / "ds", n_episodes=16, with_video=False, seed=4, episodes_per_file=3
    )
    chosen = []
    for workers in ("0", "1", "3"):
        out = tmp_path / f"run{workers}"
        args = ["select", str(root), "--budget", "0.5", "--out", str(out), "--k", "3"]
        code = main([*args, "--read-workers", workers, "--no-progress", "--no-cache"])
        assert code == 0, capsys.readouterr().err
        chosen.append(json.loads((out / "selection.json").read_text())["selected_episodes"])
    assert chosen[0] == chosen[1] == chosen[2]
    assert len(chosen[0]) == 8
    code = main(["select", str(root), "--budget", "0.5", "--read-workers", "-1"])
    assert code != 0
    assert "--read-workers must be between 0 and 64" in capsys.readouterr().err

"""The selection corpus script (tests/selection_corpus.py), which a restructuring uses to
show that selections did not change: same digests for the same code, a named difference
for a changed selection."""

from __future__ import annotations

import json
from pathlib import Path

import selection_corpus as corpus


def test_the_corpus_is_reproducible_and_names_what_changed(tmp_path: Path) -> None:
    methods = ["sieve", "sieve-plus", "random"]
    first = corpus.build_corpus(tmp_path / "a", ["v3.0"], methods, log=lambda _: None)
    second = corpus.build_corpus(tmp_path / "b", ["v3.0"], methods, log=lambda _: None)
    assert first == second
    row = first["v3.0"]["sieve"]
    assert row["exit"] == 0
    assert row["selected"] == 24
    # the selected episodes and the per-episode table are what the digests cover
    runs = tmp_path / "a" / "runs" / "v3.0" / "sieve"
    kept = json.loads((runs / "selection.json").read_text())["selected_episodes"]
    assert row["episodes"] == corpus._digest(kept)
    assert row["episodes"] != corpus._digest(kept[:-1])
    changed = json.loads(json.dumps(first))
    changed["v3.0"]["sieve-plus"]["episodes"] = "0" * 16
    problems = corpus.compare(first, changed)
    assert len(problems) == 1
    assert problems[0].startswith("v3.0 / sieve-plus: was")


def test_the_check_mode_exits_1_on_a_difference(tmp_path: Path) -> None:
    recorded = tmp_path / "corpus.json"
    args = ["--datasets", "features", "--methods", "sieve,random"]
    assert corpus.cli(["--write", str(recorded), *args]) == 0
    assert corpus.cli(["--check", str(recorded), *args]) == 0
    doc = json.loads(recorded.read_text())
    doc["features"]["sieve"]["selected"] += 1
    recorded.write_text(json.dumps(doc))
    assert corpus.cli(["--check", str(recorded), *args]) == 1

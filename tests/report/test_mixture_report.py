"""The report of a mixture run (``sieve select A B --report``, ``sieve report runs/mix``):
the per-dataset table shows what mixture.json says, the coverage section names the terms
only one dataset supplies, and every name that comes from a dataset stays text.

Two datasets written here: ``big`` repeats one gripper pattern (close, then open) in all
its 40 episodes; ``small`` has 12 episodes with six patterns, among them episodes with
no gripper change at all (one segment, so the transitions into END are its alone). Its
directory name and its robot type are markup.
"""

from __future__ import annotations

import json
from html.parser import HTMLParser
from pathlib import Path

import pytest

from factories import make_dataset
from sieve.cli import main

SMALL_DIR = '<img src=x onerror="window.__pwned=1">'
ROBOT = "</td><script>window.__pwned=2</script>"
COMMON = ["--method", "sieve-plus", "--gripper", "action[-1]", "--k", "2", "--no-progress"]
SMALL_PATTERNS = [[], [8], [8, 16], [5, 12, 20, 26], [10, 20], [6, 30]]


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("inputs")
    kw = {"with_video": False, "tasks": ["pick up the cube"], "state_dim": 2, "action_dim": 2}
    big = make_dataset(root / "big", n_episodes=40, seed=1, lengths=[36] * 40,
                       gripper=[[10, 20] for _ in range(40)], **kw)  # fmt: skip
    small = make_dataset(root / SMALL_DIR, n_episodes=12, seed=2, lengths=[36] * 12,
                         gripper=[SMALL_PATTERNS[i % 6] for i in range(12)], **kw)  # fmt: skip
    info = small / "meta" / "info.json"
    doc = json.loads(info.read_text())
    doc["robot_type"] = ROBOT
    info.write_text(json.dumps(doc))
    return big, small


class _Tables(HTMLParser):
    """Every element's tag, and the cell texts of each table by its id."""

    def __init__(self) -> None:
        super().__init__()
        self.tags: list[str] = []
        self.tables: dict[str, list[list[str]]] = {}
        self.links: list[str] = []
        self._table: str | None = None
        self._cell: list[str] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append(tag)
        a = dict(attrs)
        if tag == "table" and a.get("id"):
            self._table = a["id"]
            self.tables[self._table] = []
        elif tag == "tr" and self._table is not None:
            self.tables[self._table].append([])
        elif tag in ("td", "th") and self._table is not None:
            self._cell = []
        elif tag == "a":
            self.links.append(a.get("href") or "")

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None and self._table is not None:
            self.tables[self._table][-1].append("".join(self._cell))
            self._cell = None
        elif tag == "table":
            self._table = None

    def handle_data(self, data: str) -> None:
        if self._cell is not None:
            self._cell.append(data)


def _parse(path: Path) -> _Tables:
    page = _Tables()
    page.feed(path.read_text(encoding="utf-8"))
    return page


def _rows(page: _Tables, table: str) -> list[dict[str, str]]:
    head, *body = page.tables[table]
    return [dict(zip(head, row, strict=True)) for row in body]


def test_exposure_report_shows_each_dataset_and_what_only_one_supplies(tmp_path, pair):
    out = tmp_path / "mix"
    args = [*map(str, pair), "--budget", "12", "--out", str(out), "--dataset-split", "exposure",
            "--primitives", "shared", "--report"]  # fmt: skip
    assert main(["select", *args, *COMMON]) == 0
    doc = json.loads((out / "mixture.json").read_text())
    report = out / "report.html"
    text = report.read_text(encoding="utf-8")
    page = _parse(report)
    # nothing from the datasets became markup: no script, no img, the names are text
    assert "script" not in page.tags
    assert "img" not in page.tags
    assert SMALL_DIR not in text
    assert ROBOT not in text
    assert "script-src 'none'" in text

    rows = {r["dataset"]: r for r in _rows(page, "datasets-table")}
    assert list(rows) == [r["name"] for r in doc["datasets"]]
    for r in doc["datasets"]:
        row = rows[r["name"]]
        assert row["source"] == r["source"]
        assert row["episodes before"] == str(r["episodes_before"])
        assert row["episodes after"] == str(r["episodes_after"])
        assert row["frames after"] == f"{r['frames_after']:,}"
        assert row["kept (episodes)"] == f"{r['kept_share']:.1%}"
        assert row["weight (frames)"] == f"{r['weight_by_frames']:.3f}"
        assert row["guaranteed"] == str(r["guaranteed_episodes"])
        # each dataset's own report was written by its run, and the page links to it
        assert (out / r["folder"] / "report.html").is_file()
        assert row["report"] == r["folder"]
    small = next(r for r in doc["datasets"] if r["source"] == str(pair[1]))
    assert rows[small["name"]]["robot"] == ROBOT
    assert rows[small["name"]]["source"].endswith(SMALL_DIR)
    assert sorted(page.links) == sorted(f"{r['folder']}/report.html" for r in doc["datasets"])

    # coverage: the terms only one dataset supplies are the small one's (its END transitions)
    unique = _rows(page, "unique-terms")
    cover = doc["coverage"]
    alone = [t for t in cover["terms"] if len(t["before"]) == 1]
    assert len(unique) == len(alone) >= 1
    assert {u["supplied by (pool)"] for u in unique} == {small["name"]}
    assert any(u["term"].endswith("→END") for u in unique)
    per = {r["dataset"]: r for r in _rows(page, "unique-per-dataset")}
    assert per[small["name"]]["terms only it supplies (pool)"] == str(
        cover["datasets"][small["name"]]["only_here_before"]
    )
    big_name = next(r["name"] for r in doc["datasets"] if r["source"] == str(pair[0]))
    assert per[big_name]["terms only it supplies (pool)"] == "0"

    # `sieve report` of the mixture folder writes the same page again
    first = report.read_bytes()
    assert main(["report", str(out)]) == 0
    assert report.read_bytes() == first


def test_proportional_report_and_reruns(tmp_path, pair, capsys):
    out = tmp_path / "mix"
    args = [*map(str, pair), "--budget", "0.25", "--out", str(out)]
    assert main(["select", *args, *COMMON]) == 0
    assert not (out / "report.html").exists()  # no --report, no page
    assert main(["report", str(out)]) == 0
    page = _parse(out / "report.html")
    rows = _rows(page, "datasets-table")
    doc = json.loads((out / "mixture.json").read_text())
    assert [int(r["episodes after"]) for r in rows] == [
        r["episodes_after"] for r in doc["datasets"]
    ]
    assert "guaranteed" not in rows[0]
    assert "unique-terms" not in page.tables
    assert "split in proportion" in (out / "report.html").read_text()
    # no dataset's own report was written, so the page links to none
    assert page.links == []
    # a gallery option for a mixture folder is refused with what to do instead
    assert main(["report", str(out), "--camera", "x", "--out", str(tmp_path / "r.html")]) == 1
    assert "sieve report" in capsys.readouterr().err
    assert not (tmp_path / "r.html").exists()
    # the mixture can be selected again over the page `sieve report` wrote
    assert main(["select", *args, *COMMON, "--report"]) == 0
    assert (out / "report.html").is_file()

"""The HTML report: loading a run directory, derived counts, frames, the page in Chromium."""

from __future__ import annotations

import base64
import gzip
import json
import os
import re
import shutil
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from factories import expected_frame, make_dataset
from sieve.cli import main
from sieve.errors import ConfigError
from sieve.io.selection_files import write_selection
from sieve.methods.base import MethodResult
from sieve.report import ReportConfig, ReportError, load_run, write_report
from sieve.report.data import END, coverage, episode_table_blob
from sieve.report.gallery import encode_jpeg

# Four episodes with known patterns; episodes 0 and 2 are kept.
PATTERNS = [(0, 1), (0, 1), (2,), (1, 2, 1)]
KEPT = [True, False, True, False]
LENGTHS = [30, 36, 42, 48]


def _write_run(
    out: Path,
    *,
    patterns: list[tuple[int, ...]] = PATTERNS,
    kept: list[bool] = KEPT,
    lengths: list[int] = LENGTHS,
    dataset: Path | None = None,
    k_curve: bool = True,
    pattern_column: bool = True,
    segments: bool = True,
) -> Path:
    """A run directory written by the real results writer, with the given patterns."""
    n = len(patterns)
    buckets = {p: i for i, p in enumerate(dict.fromkeys(patterns))}
    bucket = [buckets[p] for p in patterns]
    size = [bucket.count(b) for b in bucket]
    budget = [sum(k for k, bb in zip(kept, bucket, strict=True) if bb == b) for b in bucket]
    rank = [sum(1 for j in range(i) if bucket[j] == bucket[i]) for i in range(n)]
    cols: dict[str, pa.Array] = {"episode_index": pa.array(range(n), pa.int64())}
    if pattern_column:
        cols["pattern"] = pa.array([list(p) for p in patterns], pa.list_(pa.int64()))
    cols |= {
        "bucket": pa.array(bucket, pa.int64()),
        "bucket_size": pa.array(size, pa.int64()),
        "bucket_budget": pa.array(budget, pa.int64()),
        "rank": pa.array(rank, pa.int64()),
        "distance": pa.array([0.1 * (i + 1) for i in range(n)], pa.float64()),
        "selected": pa.array(kept, pa.bool_()),
    }
    seg_rows: dict[str, list[int]] = {
        k: [] for k in ("episode_index", "segment_index", "start_frame", "end_frame", "primitive")
    }
    for ep, (p, length) in enumerate(zip(patterns, lengths, strict=True)):
        cuts = np.linspace(0, length, len(p) + 1).round().astype(int)
        for j, c in enumerate(p):
            for key, value in zip(
                seg_rows, (ep, j, int(cuts[j]), int(cuts[j + 1]), c), strict=True
            ):
                seg_rows[key].append(value)
    curve = [{"k": k, "J": 0.5 - 0.05 * k, "R": 2.0 * k, "score": 0.1 * k} for k in (2, 3, 4)]
    result = MethodResult(
        selected=np.flatnonzero(kept).astype(np.int64),
        episodes=pa.table(cols),
        info={"k": 3, "k_curve": curve} if k_curve else {},
        segments=pa.table({k: pa.array(v, pa.int64()) for k, v in seg_rows.items()})
        if segments
        else None,
    )
    write_selection(
        out,
        result,
        method="sieve" if k_curve else "random",
        budget=0.5,
        seed=7,
        config={"example": True},
        dataset={"path": str(dataset), "fingerprint": "abc"} if dataset is not None else None,
        timings={"segment": 0.25, "select": 1.5},
    )
    return out


# ---- loading and derived counts --------------------------------------------------------


def test_coverage_counts_episodes_per_primitive_and_transition(tmp_path: Path) -> None:
    run = load_run(_write_run(tmp_path / "run"))
    cov = coverage(run)
    assert cov is not None
    assert cov.primitives == [0, 1, 2]
    assert cov.primitive_before == [2, 3, 2]  # 0 in eps 0,1; 1 in 0,1,3; 2 in 2,3
    assert cov.primitive_after == [1, 1, 1]  # kept: ep 0 (0,1) and ep 2 (2,)
    got = dict(
        zip(
            cov.transitions,
            zip(cov.transition_before, cov.transition_after, strict=True),
            strict=True,
        )
    )
    assert got == {(0, 1): (2, 1), (2, END): (1, 1), (1, 2): (1, 0), (2, 1): (1, 0)}
    assert cov.patterns_before[0] == ((0, 1), 2)
    assert cov.patterns_after == {(0, 1): 1, (2,): 1}
    assert run.timings == {"segment": 0.25, "select": 1.5}
    assert run.k == 3
    assert run.num_selected == 2


def test_patterns_are_rebuilt_from_segments_when_the_episode_table_has_none(tmp_path: Path) -> None:
    run = load_run(_write_run(tmp_path / "run", pattern_column=False))
    assert run.patterns == PATTERNS


def test_episode_table_blob_round_trips(tmp_path: Path) -> None:
    run = load_run(_write_run(tmp_path / "run"))
    blob, info = episode_table_blob(run)
    payload = json.loads(gzip.decompress(base64.b64decode(blob)))
    assert payload["n"] == 4
    assert info["rows"] == 4
    assert payload["columns"][:2] == ["episode_index", "pattern"]
    labels = [payload["patterns"][i] for i in payload["data"]["pattern"]]
    assert labels == ["0-1", "0-1", "2", "1-2-1"]
    assert payload["data"]["selected"] == [1, 0, 1, 0]
    assert payload["data"]["distance"] == pytest.approx([0.1, 0.2, 0.3, 0.4])


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda d: (d / "selection.json").unlink(), "has no selection.json"),
        (lambda d: (d / "episodes.parquet").unlink(), "has no episodes.parquet"),
        (lambda d: (d / "selection.json").write_text("{oops"), "is not valid JSON"),
        (
            lambda d: pq.write_table(
                pq.read_table(d / "episodes.parquet").drop(["selected"]), d / "episodes.parquet"
            ),
            "lacks column\\(s\\) selected",
        ),
        (
            lambda d: (d / "selection.json").write_text(
                json.dumps(
                    {**json.loads((d / "selection.json").read_text()), "selected_episodes": [1]}
                )
            ),
            "lists 1 selected episodes but .* marks 2",
        ),
    ],
)
def test_broken_run_directories_name_the_file_and_the_fix(tmp_path, damage, message) -> None:
    run_dir = _write_run(tmp_path / "run")
    damage(run_dir)
    with pytest.raises(ReportError, match=message):
        write_report(run_dir)
    assert not (run_dir / "report.html").exists()


def test_missing_run_directory(tmp_path: Path) -> None:
    with pytest.raises(ReportError, match="does not exist"):
        load_run(tmp_path / "nope")


def test_config_is_validated() -> None:
    with pytest.raises(ConfigError, match="thumb_width must be in \\[16, 1024\\] pixels, got 4"):
        ReportConfig(thumb_width=4)


# ---- frames ------------------------------------------------------------------------------


def test_encode_jpeg_gives_a_decodable_scaled_image() -> None:
    image = expected_frame(3, 5, (48, 64))
    uri = encode_jpeg(image, width=32)
    assert uri.startswith("data:image/jpeg;base64,")
    data = base64.b64decode(uri.split(",", 1)[1])
    codec = av.CodecContext.create("mjpeg", "r")
    (frame,) = codec.decode(av.Packet(data))
    decoded = frame.to_ndarray(format="rgb24")
    assert decoded.shape == (24, 32, 3)
    # the flat level plus ramp survives scaling and compression within a few grey levels
    expected = image[::2, ::2].astype(float)
    assert np.abs(decoded.astype(float) - expected).mean() < 3.0


# ---- the written page (static checks) ------------------------------------------------------


def _no_network_references(page: str) -> None:
    assert not re.search(r"<(script|link|img|iframe)[^>]+(src|href)=\"(https?:)?//", page)


def test_report_without_dataset_or_curve_degrades_with_reasons(tmp_path: Path) -> None:
    run_dir = _write_run(tmp_path / "run", k_curve=False)
    path = write_report(run_dir)
    assert path == run_dir / "report.html"
    page = path.read_text()
    _no_network_references(page)
    assert "recorded no K-search curve" in page
    assert "No dataset is known for this run" in page
    assert "<b>1.75 s</b>" in page  # total of the stages in timings.json
    assert page.count('data-figure="') == 3  # patterns, primitives, transitions
    assert not list(run_dir.glob(".report.html.*"))  # no temporary file left


def test_report_for_a_baseline_without_primitives(tmp_path: Path) -> None:
    run_dir = _write_run(tmp_path / "run", k_curve=False, segments=False, pattern_column=False)
    page = write_report(run_dir, out=tmp_path / "elsewhere" / "r.html").read_text()
    assert "assigns no primitives" in page
    assert "no segments.parquet with primitive ids" in page
    assert page.count('data-figure="') == 0


def test_gallery_reasons_for_missing_video_and_unknown_camera(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "ds", n_episodes=4, lengths=LENGTHS, with_video=False)
    run_dir = _write_run(tmp_path / "run", dataset=root)
    assert "has no camera (video) features" in write_report(run_dir).read_text()
    with pytest.raises(ConfigError, match="camera 'wrist' is not in the dataset"):
        write_report(run_dir, config=ReportConfig(camera="wrist"))
    missing = write_report(run_dir, dataset=tmp_path / "gone").read_text()
    assert "does not exist here" in missing


def test_gallery_frames_come_from_the_dataset(tmp_path: Path) -> None:
    root = make_dataset(tmp_path / "ds", n_episodes=4, lengths=LENGTHS, image_size=(32, 48))
    run_dir = _write_run(tmp_path / "run", dataset=root)
    page = write_report(run_dir, config=ReportConfig(examples_per_primitive=2)).read_text()
    # the fingerprint recorded by the run ("abc") differs from the real one: said so
    assert "is not the one this run selected from" in page
    # primitive 1: member segments in episodes 0, 1, 3 -> 2 examples x 3 frames
    block = page.split('id="primitive-1"')[1].split('class="prim"')[0]
    uris = re.findall(r'src="(data:image/jpeg;base64,[^"]+)"', block)
    assert len(uris) == 6
    assert re.search(r"episode \d · segment \d · frames \d+–\d+", block)


def test_cli_report_writes_the_file_and_reports_errors(tmp_path: Path, capsys) -> None:
    run_dir = _write_run(tmp_path / "run")
    assert main(["report", str(run_dir), "--examples", "1"]) == 0
    assert (run_dir / "report.html").is_file()
    assert "wrote" in capsys.readouterr().out
    assert main(["report", str(tmp_path / "missing")]) == 1
    assert "does not exist" in capsys.readouterr().err


# ---- in a real browser -------------------------------------------------------------------


@pytest.mark.browser
def test_report_of_a_real_run_on_the_embedded_dataset_in_headless_chromium(
    tmp_path: Path,
) -> None:
    from sieve.io.embedded import default_dataset_path
    from sieve.report.browser import ChromiumPage

    run_dir = tmp_path / "run"
    # the whole pipeline on the embedded Meta-World dataset, report written by --report
    code = main(
        ["select", str(default_dataset_path()), "--budget", "0.3", "--out", str(run_dir),
         "--k-range", "2:8", "--k-candidates", "7", "--k-sample", "0.5", "--report"]
    )  # fmt: skip
    assert code == 0
    path = run_dir / "report.html"
    assert path.is_file()
    run = load_run(run_dir)
    assert run.patterns is not None
    assert run.k is not None
    common = max(sorted(set(run.patterns)), key=run.patterns.count)
    expected_matches = run.patterns.count(common)
    assert expected_matches < run.num_episodes
    label = "-".join(map(str, common))
    page_text = path.read_text()
    _no_network_references(page_text)
    n_images = page_text.count('src="data:image/jpeg;base64,')
    assert n_images == 3 * 3 * run.k  # 3 examples x (start, middle, end) per primitive

    with ChromiumPage(width=1400, height=1000) as page:
        page.navigate(path.resolve().as_uri())
        check = page.evaluate("window.sieveReport.ready", timeout=120)
        assert check["figures"] == 4  # K curve, patterns, primitives, transitions
        assert check["figuresDrawn"] == 4
        assert check["galleryImages"] == n_images
        assert check["galleryImagesLoaded"] == n_images  # every JPEG decoded
        assert check["tableReady"]
        assert check["tableMatches"] == run.num_episodes
        # typing a query filters the rows
        page.type_text("#episode-search", f"pattern={label}")
        matches = page.evaluate(
            "new Promise(r => setTimeout(() => r(Number(document.getElementById('episodes')"
            ".getAttribute('data-matches'))), 400))"
        )
        assert matches == expected_matches
        rows = page.evaluate("document.querySelectorAll('table.episodes tbody tr').length")
        assert rows == min(expected_matches, 50)
        # sorting by distance puts the smallest of the filtered rows first
        page.click('th[data-col="distance"]')
        first = page.evaluate(
            "Number(document.querySelector('table.episodes tbody td.distance').textContent)"
        )
        dists = run.episodes.column("distance").to_pylist()
        in_bucket = [d for d, p in zip(dists, run.patterns, strict=True) if p == common]
        assert first == pytest.approx(min(in_bucket), abs=1e-4)
        page.evaluate("document.getElementById('episode-search').value = ''")
        page.type_text("#episode-search", "kept:yes")
        kept = page.evaluate(
            "new Promise(r => setTimeout(() => r(Number(document.getElementById('episodes')"
            ".getAttribute('data-matches'))), 400))"
        )
        assert kept == run.num_selected
        page.evaluate("window.scrollTo(0, 0)")
        shot = page.screenshot(tmp_path / "report.png")
        errors = page.errors()
        outside = [u for u in page.requests if not u.startswith(("file:", "data:", "blob:"))]
    assert errors == []
    assert outside == []
    assert shot.stat().st_size > 50_000
    artifacts = os.environ.get("SIEVE_TEST_ARTIFACTS")
    if artifacts:
        Path(artifacts).mkdir(parents=True, exist_ok=True)
        shutil.copy(shot, Path(artifacts) / "report.png")
        shutil.copy(path, Path(artifacts) / "report.html")


def test_synthetic_run_is_a_consistent_run_directory(tmp_path: Path) -> None:
    from sieve.report.synthetic import write_synthetic_run

    run = load_run(write_synthetic_run(tmp_path / "run", num_episodes=500, budget=0.2, seed=3))
    assert run.num_episodes == 500
    assert run.num_selected == 100
    ranks = np.asarray(run.episodes.column("rank"))
    budgets = np.asarray(run.episodes.column("bucket_budget"))
    np.testing.assert_array_equal(run.selected, ranks < budgets)
    assert max(run.k_curve, key=lambda p: p["score"])["k"] == run.k
    seg = run.segments
    assert seg is not None
    assert sorted(set(seg.column("primitive").to_pylist())) <= list(range(run.k))

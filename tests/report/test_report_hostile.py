"""Everything a run folder holds reaches the report page as text, never as markup or script.

The run folder below is written through the real writers with hostile strings everywhere a
run can carry one: column names and values of episodes.parquet, task strings, the method,
the configuration, the dataset path and its keys, the camera (a video feature key), stage
names of the timings and the quality outcome column. The page must show each of them as
text, create no element of its own from them and run none of their scripts; its
Content-Security-Policy must also stop any inline handler that got in some other way.
"""

from __future__ import annotations

import base64
import hashlib
import json
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest

from factories import make_dataset
from sieve.io.selection_files import write_selection
from sieve.methods.base import MethodResult
from sieve.report import ReportConfig, write_report
from sieve.report.figures import script_json
from sieve.report.html import PageParts, render_page

IMG = '<img src=x onerror="window.__pwned=1">'
BREAKOUT = "</script><script>window.__pwned=1</script>"
SVG = '"><svg onload="window.__pwned=1">'
QUOTE = "' onmouseover='window.__pwned=1' x='"
URL = "javascript:window.__pwned=1"
COMMENT = "<!--<script>window.__pwned=1</script>"
SEPARATORS = "line\u2028para\u2029end"
HOSTILE = (IMG, BREAKOUT, SVG, QUOTE, URL, COMMENT, SEPARATORS)

PATTERNS = [(0, 1), (0, 1), (2,), (1, 2, 1)]
KEPT = [True, False, True, False]
LENGTHS = [30, 36, 42, 48]
# A directory name cannot hold "/", so the path spells BREAKOUT across three directories.
DATASET_DIRS = (IMG, "<", "script><script>window.__pwned=1<", "script>")
CAMERA = SVG
TASKS = [IMG, BREAKOUT]
METHOD = "sieve" + SVG


def _episodes(n: int) -> pa.Table:
    """The method's episode table with a hostile column name per hostile string."""
    cols: dict[str, pa.Array] = {
        "episode_index": pa.array(range(n), pa.int64()),
        "pattern": pa.array([list(p) for p in PATTERNS], pa.list_(pa.int64())),
        "bucket": pa.array([0, 0, 1, 2], pa.int64()),
        "rank": pa.array([0, 1, 0, 0], pa.int64()),
        "distance": pa.array([0.1, 0.2, 0.3, 0.4], pa.float64()),
        "selected": pa.array(KEPT, pa.bool_()),
        "quality_flag": pa.array([True, True, False, False], pa.bool_()),
        "quality_reason": pa.array([IMG, SVG, None, None], pa.string()),
    }
    for j, name in enumerate(HOSTILE):
        # values: the hostile strings in a rotated order, so each column sorts differently
        cols[name] = pa.array([HOSTILE[(j + i) % len(HOSTILE)] for i in range(n)], pa.string())
    cols["constructor"] = pa.array([URL] * n, pa.string())
    return pa.table(cols)


def _segments() -> pa.Table:
    rows: dict[str, list[int]] = {
        k: [] for k in ("episode_index", "segment_index", "start_frame", "end_frame", "primitive")
    }
    for ep, (p, length) in enumerate(zip(PATTERNS, LENGTHS, strict=True)):
        cuts = np.linspace(0, length, len(p) + 1).round().astype(int)
        for j, c in enumerate(p):
            for key, value in zip(rows, (ep, j, int(cuts[j]), int(cuts[j + 1]), c), strict=True):
                rows[key].append(value)
    return pa.table({k: pa.array(v, pa.int64()) for k, v in rows.items()})


def _hostile_run(tmp_path: Path) -> tuple[Path, Path]:
    """A run directory (itself under a hostile name) and the dataset it was selected from."""
    root = make_dataset(
        tmp_path.joinpath(*DATASET_DIRS),
        n_episodes=4,
        lengths=LENGTHS,
        tasks=TASKS,
        cameras=[CAMERA],
        image_size=(32, 48),
    )
    assert BREAKOUT in str(root)
    assert IMG in str(root)
    curve = [{"k": k, "J": 0.5 - 0.05 * k, "R": 2.0 * k, "score": 0.1 * k} for k in (2, 3, 4)]
    result = MethodResult(
        selected=np.flatnonzero(KEPT).astype(np.int64),
        episodes=_episodes(len(PATTERNS)),
        info={
            "k": 3,
            "k_curve": curve,
            "k_sample_episodes": BREAKOUT,
            "quality": {"outcome_column": COMMENT},
        },
        segments=_segments(),
    )
    run_dir = tmp_path / SVG / "run"
    write_selection(
        run_dir,
        result,
        method=METHOD,
        budget=0.5,
        seed=7,
        config={IMG: BREAKOUT, "features": [SVG, URL], "note": SEPARATORS},
        dataset={"path": str(root), "fingerprint": QUOTE, COMMENT: URL},
        timings={"segment": 0.25, IMG: 0.1},
        tasks={ep: TASKS[ep % 2] for ep in range(len(PATTERNS))},
    )
    return run_dir, root


class _Elements(HTMLParser):
    """Every element of a page as (tag, attributes), the text of each <script> and the
    page's text outside scripts and styles (character references decoded)."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.elements: list[tuple[str, dict[str, str]]] = []
        self.scripts: list[tuple[dict[str, str], str]] = []
        self.text: list[str] = []
        self._in_script: dict[str, str] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        values = {k: v or "" for k, v in attrs}
        self.elements.append((tag, values))
        if tag == "script":
            self._in_script = values
            self.scripts.append((values, ""))

    def handle_data(self, data: str) -> None:
        if self._in_script is not None:
            attrs, text = self.scripts[-1]
            self.scripts[-1] = (attrs, text + data)
        elif not self.elements or self.elements[-1][0] != "style":
            self.text.append(data)

    def handle_endtag(self, tag: str) -> None:
        if tag == "script":
            self._in_script = None


def _policy(elements: list[tuple[str, dict[str, str]]]) -> dict[str, list[str]]:
    metas = [
        a["content"]
        for tag, a in elements
        if tag == "meta" and a.get("http-equiv", "").lower() == "content-security-policy"
    ]
    assert len(metas) == 1
    out: dict[str, list[str]] = {}
    for directive in metas[0].split(";"):
        name, *values = directive.split()
        out[name] = values
    return out


def test_script_json_keeps_values_and_leaves_no_way_out_of_a_script() -> None:
    value = {name: [name, {"x": name}] for name in HOSTILE}
    text = script_json(json.dumps(value, ensure_ascii=False))
    assert json.loads(text) == value
    for bad in ("<", ">", "&", "\u2028", "\u2029"):
        assert bad not in text


def test_page_text_that_would_end_its_element_is_refused(tmp_path: Path) -> None:
    from sieve.report.data import load_run
    from sieve.report.gallery import Gallery

    run_dir, _ = _hostile_run(tmp_path)
    parts = PageParts(
        run=load_run(run_dir),
        coverage=None,
        figures={},
        notices={},
        gallery=Gallery([]),
        table_blob="",
        plotly_js="var a = '</SCRIPT><script>alert(1)</script>';",
    )
    with pytest.raises(ValueError, match="</script"):
        render_page(parts)


def test_hostile_run_gives_a_page_with_a_strict_policy_and_no_injected_markup(
    tmp_path: Path,
) -> None:
    run_dir, _ = _hostile_run(tmp_path)
    page = write_report(run_dir, config=ReportConfig(examples_per_primitive=1)).read_text()
    parsed = _Elements()
    parsed.feed(page)
    policy = _policy(parsed.elements)
    assert policy["default-src"] == ["'none'"]
    assert policy["img-src"] == ["data:", "blob:"]
    assert policy["base-uri"] == ["'none'"]
    script_src = policy["script-src"]
    for loose in ("'unsafe-inline'", "'unsafe-eval'", "'unsafe-hashes'", "*", "data:", "file:"):
        assert loose not in script_src
    # exactly one inline script runs, and the policy allows it by its hash
    runnable = [text for attrs, text in parsed.scripts if "type" not in attrs]
    assert len(runnable) == 1
    digest = base64.b64encode(hashlib.sha256(runnable[0].encode()).digest()).decode()
    assert script_src == [f"'sha256-{digest}'", "blob:"]
    # the page's own elements only: no handler, no URL scheme that runs code, nothing the
    # hostile strings could have opened
    for tag, attrs in parsed.elements:
        assert not [a for a in attrs if a.startswith("on")], (tag, attrs)
        for value in attrs.values():
            assert not value.strip().lower().startswith("javascript:"), (tag, attrs)
        assert tag not in ("svg", "iframe", "object", "embed", "base", "form", "link")
        if tag == "img":
            assert attrs["src"].startswith("data:image/jpeg;base64,")
    ids = sorted(attrs.get("id", "") for attrs, _ in parsed.scripts)
    specs = ["fig-kcurve-spec", "fig-patterns-spec", "fig-primitives-spec", "fig-transitions-spec"]
    assert ids == sorted(["", "episode-data", "plotly-js", *specs])
    # the hostile strings are in the page as text
    text = "".join(parsed.text)
    for shown in (IMG, BREAKOUT, SVG, QUOTE, URL, COMMENT, METHOD, *TASKS):
        assert shown in text, shown
    for attrs, text in parsed.scripts:
        if attrs.get("type") == "application/json":
            json.loads(text)  # each figure's spec is still whole


# ---- in a real browser -------------------------------------------------------------------

# Collects Content-Security-Policy violations from the first moment of the page on.
_WATCH_POLICY = (
    "window.__violations = [];"
    "document.addEventListener('securitypolicyviolation', function (e) {"
    " window.__violations.push(e.effectiveDirective + ' ' + e.blockedURI + ' ' + e.sample);"
    "});"
)

# Elements and attributes of the page that the page itself did not create.
_AUDIT = """(function () {
  var out = {handlers: [], urls: [], imgs: [], svgs: [], scripts: [], frames: 0};
  document.querySelectorAll("*").forEach(function (el) {
    Array.prototype.forEach.call(el.attributes, function (a) {
      if (/^on/i.test(a.name)) { out.handlers.push(el.tagName + " " + a.name); }
      var link = /^(href|src|srcset|action|formaction|xlink:href|poster|data)$/i.test(a.name);
      if (link && /^\\s*javascript:/i.test(a.value)) {
        out.urls.push(el.tagName + " " + a.name);
      }
    });
  });
  document.querySelectorAll("img").forEach(function (im) {
    var ok = im.closest("#gallery figure") &&
      im.getAttribute("src").indexOf("data:image/jpeg;base64,") === 0;
    if (!ok) { out.imgs.push(im.outerHTML.slice(0, 120)); }
  });
  document.querySelectorAll("svg").forEach(function (s) {
    if (!s.closest("[data-figure]") && s.id !== "js-plotly-tester") {
      out.svgs.push(s.outerHTML.slice(0, 120));
    }
  });
  document.querySelectorAll("script").forEach(function (s) {
    out.scripts.push(s.src ? s.src.slice(0, 5) : (s.id || "(report.js)"));
  });
  out.frames = document.querySelectorAll("iframe, object, embed, form, base, link").length;
  return out;
})()"""


def _settled(page: Any, expression: str) -> Any:
    """``expression`` after the table's 120 ms input delay and any pending image errors."""
    return page.evaluate(f"new Promise(r => setTimeout(() => r({expression}), 400))")


@pytest.mark.browser
def test_hostile_run_in_headless_chromium_runs_nothing_and_shows_every_string(
    tmp_path: Path,
) -> None:
    from sieve.report.browser import ChromiumPage

    run_dir, root = _hostile_run(tmp_path)
    path = write_report(run_dir, config=ReportConfig(examples_per_primitive=1))
    with ChromiumPage(width=1400, height=1000) as page:
        page.send("Page.addScriptToEvaluateOnNewDocument", {"source": _WATCH_POLICY})
        page.navigate(path.resolve().as_uri())
        check = page.evaluate("window.sieveReport.ready", timeout=120)
        assert check["figuresDrawn"] == 4
        assert check["tableReady"]
        assert check["tableMatches"] == 4
        assert check["galleryImagesLoaded"] == check["galleryImages"] == 3 * 3
        assert _settled(page, "typeof window.__pwned") == "undefined"
        audit = page.evaluate(_AUDIT)
        assert audit == {
            "handlers": [],
            "urls": [],
            "imgs": [],
            "svgs": [],
            "scripts": [
                "fig-kcurve-spec",
                "fig-patterns-spec",
                "fig-primitives-spec",
                "fig-transitions-spec",
                "episode-data",
                "(report.js)",
                "plotly-js",
                "blob:",
            ],
            "frames": 0,
        }
        # every hostile string is shown as text where it belongs
        page.evaluate("document.querySelectorAll('details').forEach(d => d.open = true)")
        heads = page.evaluate(
            "Array.from(document.querySelectorAll('table.episodes thead th'))"
            ".map(t => t.textContent)"
        )
        cells = page.evaluate("document.querySelector('table.episodes tbody').textContent")
        text = {
            sel: page.evaluate(f"document.querySelector({json.dumps(sel)}).innerText")
            for sel in ("#tasks", "#quality", "#summary", "#gallery", "#k-search", "footer")
        }
        # sorting by a hostile column and filtering work as for any other column
        page.evaluate(
            "Array.from(document.querySelectorAll('th[data-col]'))"
            f".find(t => t.getAttribute('data-col') === {json.dumps(IMG)}).click()"
        )
        sorted_col = page.evaluate(
            "Array.from(document.querySelectorAll('table.episodes tbody tr'))"
            f".map(r => r.children[{heads.index(IMG)}].textContent)"
        )
        page.type_text("#episode-search", "kept:no")
        dropped = _settled(page, "document.getElementById('episodes').getAttribute('data-matches')")
        page.evaluate("document.getElementById('episode-search').value = ''")
        page.type_text("#episode-search", "ep:99")
        empty = _settled(page, "document.querySelector('table.episodes tbody').textContent")
        assert _settled(page, "typeof window.__pwned") == "undefined"
        own_violations = page.evaluate("window.__violations")
        errors = page.errors()
        # the policy itself: markup with a handler or an inline script that got into the
        # page some other way does not run
        page.evaluate(
            "document.body.insertAdjacentHTML('beforeend', "
            '\'<img id="probe" src="data:," onerror="window.__probe=1">\');'
            "var s = document.createElement('script'); s.textContent = 'window.__probe=2';"
            "document.body.appendChild(s);"
        )
        probe = _settled(page, "[typeof window.__probe, window.__violations.slice()]")
    for name in HOSTILE:
        assert name in heads
        assert name in cells
    assert "constructor" in heads  # a plain column, not Object's constructor
    assert "function Object()" not in cells
    for task in TASKS:
        assert task in text["#tasks"]
    for shown in (IMG, SVG, COMMENT):
        assert shown in text["#quality"], shown
    for shown in (METHOD, str(root), QUOTE, COMMENT, URL, IMG, BREAKOUT, SVG):
        assert shown in text["#summary"], shown
    assert CAMERA in text["#gallery"]
    assert BREAKOUT in text["#k-search"]
    assert str(run_dir) in text["footer"]
    assert sorted_col == sorted(sorted_col)
    assert dropped == "2"
    assert empty == "no episode matches"
    assert own_violations == []
    assert errors == []
    assert probe[0] == "undefined"
    assert {v.split(" ")[0] for v in probe[1]} == {"script-src-attr", "script-src-elem"}

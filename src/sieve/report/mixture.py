"""The report of a mixture run: ``sieve report runs/mix`` / ``sieve select A B --report``.

One static page, no script at all: the mixture's summary, a per-dataset table (episodes
and frames before and after, the share kept, the sampling weights, and with the exposure
split the proportional and guaranteed counts) and, when the datasets share primitives, the
cross-dataset coverage: which primitives and transitions only one dataset supplies, before
and after the selection. Every value from ``mixture.json`` (dataset names, sources, robot
types) is escaped as text; the Content-Security-Policy lets nothing load or run, and allows
only the page's own style (by its hash). Each dataset's own report, where it was written,
is linked by its folder name (a plain name, checked when the mixture was made).
"""

from __future__ import annotations

import html
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any
from urllib.parse import quote

from sieve._version import __version__
from sieve.io.atomic import write_text_atomic
from sieve.io.mixture_files import MIXTURE_FILE
from sieve.report.html import _asset, _raw_text, _source_hash, content_security_policy

__all__ = ["mixture_policy", "render_mixture_page", "write_mixture_report"]

REPORT_FILE = "report.html"


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _pct(value: Any) -> str:
    return f"{float(value):.1%}"


def mixture_policy(style: str) -> str:
    """Nothing loads, nothing runs; only ``style`` (by its hash) applies."""
    base = content_security_policy([])
    rest = [p for p in base.split("; ") if not p.startswith(("script-src", "style-src"))]
    return "; ".join([*rest, "script-src 'none'", f"style-src {_source_hash(style)}"])


def _dataset_rows(doc: Mapping[str, Any], run_dir: Path | None) -> str:
    exposure = doc.get("dataset_split") == "exposure"
    head = [
        "dataset", "source", "robot", "episodes before", "episodes after", "frames before",
        "frames after", "kept (episodes)", "kept (frames)", "weight (frames)",
        "weight (episodes)",
    ]  # fmt: skip
    if exposure:
        head += ["proportional", "guaranteed"]
    head.append("report")
    rows = ["<tr>" + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr>"]
    for r in doc.get("datasets", []):
        cells = [
            r.get("name"), r.get("source"), r.get("robot_type") or "",
            f"{int(r['episodes_before']):,}", f"{int(r['episodes_after']):,}",
            f"{int(r['frames_before']):,}", f"{int(r['frames_after']):,}",
            _pct(r["kept_share"]), _pct(r["kept_share_frames"]),
            f"{float(r['weight_by_frames']):.3f}", f"{float(r['weight_by_episodes']):.3f}",
        ]  # fmt: skip
        if exposure:
            cells += [r.get("proportional_episodes", ""), r.get("guaranteed_episodes", "")]
        body = "".join(f"<td>{_e(c)}</td>" for c in cells)
        rows.append(f"<tr>{body}<td>{_report_link(r.get('folder'), run_dir)}</td></tr>")
    return '<table class="kv" id="datasets-table">' + "".join(rows) + "</table>"


def _report_link(folder: Any, run_dir: Path | None) -> str:
    """A relative link to the dataset's own report, where one exists."""
    if not isinstance(folder, str) or run_dir is None:
        return ""
    if not (run_dir / folder / REPORT_FILE).is_file():
        return ""
    href = quote(folder, safe="") + "/" + REPORT_FILE
    return f'<a href="{_e(href)}">{_e(folder)}</a>'


def _term_label(term: Mapping[str, Any]) -> str:
    if term.get("kind") == "primitive":
        return f"p{int(term['primitive'])}"
    to = term.get("to")
    return f"p{int(term['from'])}→{'END' if to is None else f'p{int(to)}'}"


def _names(items: Sequence[Any]) -> str:
    return ", ".join(str(x) for x in items) if items else "none"


def _coverage(doc: Mapping[str, Any]) -> str:
    title = "<h2>Coverage across datasets</h2>"
    coverage = doc.get("coverage")
    if doc.get("dataset_split") != "exposure":
        note = (
            "The budget was split in proportion to the datasets' sizes; coverage across"
            " datasets is computed by --dataset-split exposure with shared primitives."
        )
        return f'<section id="coverage">{title}<p class="notice">{_e(note)}</p></section>'
    if not coverage:
        note = (
            "The primitives are per dataset (different feature spaces, or --primitives"
            " per-dataset): no primitive is the same term in two datasets, so each dataset"
            " supplies all of its own. See each dataset's report for its coverage."
        )
        return f'<section id="coverage">{title}<p class="notice">{_e(note)}</p></section>'
    per = coverage.get("datasets", {})
    rows = ["<tr><th>dataset</th><th>terms only it supplies (pool)</th><th>(kept)</th></tr>"]
    for name, counts in per.items():
        rows.append(
            f"<tr><th>{_e(name)}</th><td>{int(counts['only_here_before'])}</td>"
            f"<td>{int(counts['only_here_after'])}</td></tr>"
        )
    single = [t for t in coverage.get("terms", []) if len(t.get("before", [])) == 1]
    terms = ["<tr><th>term</th><th>supplied by (pool)</th><th>kept in</th></tr>"]
    for t in single:
        terms.append(
            f"<tr><td>{_e(_term_label(t))}</td><td>{_e(_names(t['before']))}</td>"
            f"<td>{_e(_names(t['after']))}</td></tr>"
        )
    lead = (
        f"{int(coverage.get('num_primitives', 0))} primitives shared by every dataset (one"
        " clustering of all their segments). A term (a primitive, or a transition between"
        " consecutive primitives; a one-segment episode ends in END) that only one dataset"
        " supplies is lost when that dataset's kept episodes do not show it."
        f" Terms no kept episode shows: {int(coverage.get('lost', 0))}."
    )
    return (
        f'<section id="coverage">{title}<p class="lead">{_e(lead)}</p>'
        f'<table class="kv" id="unique-per-dataset">{"".join(rows)}</table>'
        "<h3>Terms only one dataset supplies</h3>"
        f'<table class="kv" id="unique-terms">{"".join(terms)}</table></section>'
    )


def _summary(doc: Mapping[str, Any]) -> str:
    split = doc.get("dataset_split")
    facts = [
        ("method", doc.get("method")), ("seed", doc.get("seed")),
        ("budget", f"{doc.get('budget')} ({int(doc.get('budget_episodes', 0)):,} episodes)"),
        ("split", split),
        ("episodes", f"{int(doc['episodes_after']):,} of {int(doc['episodes_before']):,}"),
        ("frames", f"{int(doc['frames_after']):,} of {int(doc['frames_before']):,}"),
    ]  # fmt: skip
    if split == "exposure":
        facts += [
            ("dataset floor", doc.get("dataset_floor")),
            ("primitives", f"{doc.get('primitives')} (asked: {doc.get('primitives_asked')})"),
        ]
        if doc.get("primitives_reason"):
            facts.append(("primitives because", doc.get("primitives_reason")))
    rows = "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in facts)
    return f'<section id="summary"><h2>Summary</h2><table class="kv">{rows}</table></section>'


def render_mixture_page(doc: Mapping[str, Any], run_dir: Path | None = None) -> str:
    """The whole page for a ``mixture.json`` document (``run_dir``: for the links)."""
    style = _raw_text("style", _asset("report.css"))
    n = len(doc.get("datasets", []))
    title = f"SIEVE mixture report: {n} datasets"
    datasets = (
        '<section id="datasets"><h2>Datasets</h2><p class="lead">Per dataset: its episodes'
        " and frames before and after the selection, the share kept, and the sampling weights"
        " the snippets beside mixture.json use (weight by frames: its share of all kept"
        f" frames).</p>{_dataset_rows(doc, run_dir)}</section>"
    )
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en"><head><meta charset="utf-8">'
        f'<meta http-equiv="Content-Security-Policy" content="{mixture_policy(style)}">'
        '<meta name="generator" content="sieve ' + _e(__version__) + '">'
        f"<title>{_e(title)}</title><style>{style}</style></head><body>"
        f"<header><h1>{_e(title)}</h1></header>"
        f"<main>{_summary(doc)}{datasets}{_coverage(doc)}</main>"
        f"<footer>Written by sieve {_e(__version__)} from mixture.json.</footer>"
        "</body></html>\n"
    )


def write_mixture_report(run_dir: str | Path, out: Path | None = None) -> Path:
    """Write the report of the mixture folder ``run_dir`` (default ``run_dir/report.html``)."""
    run_dir = Path(run_dir)
    doc = json.loads((run_dir / MIXTURE_FILE).read_text(encoding="utf-8"))
    target = Path(out) if out is not None else run_dir / REPORT_FILE
    if out is None:  # listed in the folder's marker: a rerun of the mixture may replace it
        from sieve.io.output_guard import claim

        claim(run_dir, [REPORT_FILE], command="select-mixture")
    write_text_atomic(target, render_mixture_page(doc, run_dir))
    return target

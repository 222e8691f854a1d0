"""Assemble the report page: one HTML file with its CSS, JS, plotly.js, figures and data inline."""

from __future__ import annotations

import base64
import hashlib
import html
import json
import re
from dataclasses import dataclass
from importlib import resources
from typing import Any

import numpy as np

from sieve._version import __version__
from sieve.report.data import END, Coverage, RunData, pattern_label
from sieve.report.gallery import Gallery

__all__ = ["PageParts", "content_security_policy", "render_page"]


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _asset(name: str) -> str:
    return resources.files("sieve.report").joinpath("assets", name).read_text(encoding="utf-8")


@dataclass
class PageParts:
    """Everything the page is built from (figure values are JSON strings or None)."""

    run: RunData
    coverage: Coverage | None
    figures: dict[str, str | None]
    notices: dict[str, str]
    gallery: Gallery
    table_blob: str
    plotly_js: str


def _card(value: Any, label: str) -> str:
    return (
        f'<div class="card"><div class="v">{_e(value)}</div><div class="k">{_e(label)}</div></div>'
    )


def _fmt_seconds(s: float) -> str:
    if s >= 120:
        return f"{s / 60:.1f} min"
    if s >= 1:
        return f"{s:.2f} s"
    return f"{s * 1000:.0f} ms"


def _summary(run: RunData, cov: Coverage | None) -> str:
    n, kept = run.num_episodes, run.num_selected
    sel = run.selection
    share = f"{100.0 * kept / n:.1f}% of {n:,}" if n else "of 0"
    cards = [
        _card(f"{n:,}", "episodes before"),
        _card(f"{kept:,}", f"episodes kept ({share})"),
        _card(run.method, "method"),
        _card(run.k if run.k is not None else "—", "K (primitives)"),
    ]
    if cov is not None:
        after_pats = len(cov.patterns_after)
        cards.append(
            _card(f"{after_pats:,} / {len(cov.patterns_before):,}", "patterns kept / before")
        )
        prim_kept = sum(
            1 for b, a in zip(cov.primitive_before, cov.primitive_after, strict=True) if b and a
        )
        prim_any = sum(1 for b in cov.primitive_before if b)
        cards.append(_card(f"{prim_kept} / {prim_any}", "primitives still exposed"))
        tr_kept = sum(1 for a in cov.transition_after if a)
        cards.append(_card(f"{tr_kept:,} / {len(cov.transitions):,}", "transitions still exposed"))
    ds = sel.get("dataset")
    ds_path = run.dataset_path()
    rows = [
        ("dataset", str(ds_path) if ds_path else "(not recorded)"),
        ("dataset fingerprint", run.dataset_fingerprint() or "—"),
        (
            "budget",
            f"{sel.get('budget', '—')} → {sel.get('budget_episodes', kept):,} episodes"
            if isinstance(sel.get("budget_episodes", kept), int)
            else str(sel.get("budget")),
        ),
        ("method", run.method),
        ("K", run.k if run.k is not None else "—"),
        ("seed", run.seed if run.seed is not None else "—"),
        ("SIEVE version of the run", sel.get("version", "—")),
        ("report written by", f"sieve {__version__}"),
        ("run directory", str(run.run_dir)),
    ]
    if run.segments is not None:
        rows.insert(3, ("segments", f"{run.segments.num_rows:,}"))
    if isinstance(ds, dict):
        for key, value in ds.items():
            if key not in ("path", "root", "fingerprint") and isinstance(value, str | int | float):
                rows.append((f"dataset {key}", value))
    kv = "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in rows)
    if run.timings:
        # "stage.part" entries are parts of "stage": shown indented, left out of the total
        top = {k: v for k, v in run.timings.items() if "." not in k and k != "total"}
        total = run.timings.get("total", sum(top.values()))
        order = sorted((k for k in run.timings if k != "total"), key=lambda k: k.split("."))
        trows = "".join(
            f"<tr><th>{'&nbsp;&nbsp;· ' + _e(k.split('.', 1)[1]) if '.' in k else _e(k)}</th>"
            f"<td>{_e(_fmt_seconds(run.timings[k]))}</td></tr>"
            for k in order
        )
        trows += f"<tr><th><b>total</b></th><td><b>{_e(_fmt_seconds(total))}</b></td></tr>"
        timings = f'<div><h3>Timings</h3><table class="kv">{trows}</table></div>'
    else:
        timings = '<div><h3>Timings</h3><p class="lead">The run recorded no timings.</p></div>'
    config = sel.get("config")
    config_html = ""
    if config:
        config_html = (
            "<details><summary>Configuration of the run</summary><pre>"
            + _e(json.dumps(config, indent=2, sort_keys=True, default=str))
            + "</pre></details>"
        )
    return (
        '<section id="summary"><h2>Run summary</h2>'
        f"{_features_line(sel.get('proprio_features'))}{_warnings_box(sel.get('warnings'))}"
        f'<div class="cards">{"".join(cards)}</div>'
        f'<div class="cols"><div><h3>Run</h3><table class="kv">{kv}</table></div>{timings}</div>'
        f"{_tasks_table(sel.get('tasks'))}{_quality_table(run)}{config_html}</section>"
    )


def _features_line(switch: Any) -> str:
    """The one line of a run whose proprio features ``auto`` switched to motion
    (sieve.pipeline.auto_features); nothing otherwise."""
    if not isinstance(switch, dict) or not switch.get("line"):
        return ""
    return (
        '<p class="notice" id="proprio-features"><b>Proprio features</b>:'
        f" {_e(str(switch['line']))}.</p>"
    )


def _warnings_box(warnings: Any) -> str:
    """The setup warnings of ``selection.json`` (sieve.stages.setup_warnings), each with
    its fix; nothing when the run has none. Every string is escaped: a message can quote
    the dataset's column and dimension names."""
    if not isinstance(warnings, list) or not warnings:
        return ""
    items = "".join(
        f"<li><b>{_e(w.get('code', ''))}</b>: {_e(w.get('message', ''))}."
        f' <span class="fix">Fix: {_e(w.get("fix", ""))}.</span></li>'
        for w in warnings
        if isinstance(w, dict)
    )
    return (
        '<div class="notice warnings" id="warnings"><h3>Warnings about the setup</h3>'
        '<p class="lead">The selection finished, but these checks suggest its input was set'
        f" up badly; the selection does not change because of them.</p><ul>{items}</ul></div>"
    )


def _quality_table(run: RunData) -> str:
    """Flagged episodes per reason, in the pool and in the selection (``sieve-plus`` and
    the other methods with ``--quality``): what the quality signals found and how much of
    it the selection still keeps."""
    names = run.episodes.column_names
    if "quality_flag" not in names:
        return ""
    flag = np.asarray(
        run.episodes.column("quality_flag").fill_null(False).to_numpy(zero_copy_only=False),
        dtype=bool,
    )
    kept = run.selected
    reasons = (
        run.episodes.column("quality_reason").to_pylist()
        if "quality_reason" in names
        else [None] * flag.size
    )
    counts: dict[str, list[int]] = {}
    for is_kept, text in zip(kept.tolist(), reasons, strict=True):
        for reason in filter(None, (text or "").split(",")):
            row = counts.setdefault(reason, [0, 0])
            row[0] += 1
            row[1] += int(is_kept)

    def share(part: int, whole: int) -> str:
        return f"{100.0 * part / whole:.1f}%" if whole else "—"

    n, n_kept = flag.size, int(kept.sum())
    rows = [
        f"<tr><th>{_e(reason)}</th><td>{pool}</td><td>{sel}</td></tr>"
        for reason, (pool, sel) in sorted(counts.items(), key=lambda kv: (-kv[1][0], kv[0]))
    ]
    total_kept = int((flag & kept).sum())
    rows.append(
        f"<tr><th><b>flagged (any reason)</b></th><td><b>{int(flag.sum())}</b> "
        f"({share(int(flag.sum()), n)})</td><td><b>{total_kept}</b> "
        f"({share(total_kept, n_kept)})</td></tr>"
    )
    info = run.selection.get("quality")
    outcome = info.get("outcome_column") if isinstance(info, dict) else None
    note = (
        f" The dataset's own outcome column <code>{_e(outcome)}</code> was read." if outcome else ""
    )
    return (
        '<div id="quality"><h3>Quality flags</h3><p class="lead">Episodes the quality'
        " signals flag, by reason (an episode can have several), in the pool and among the"
        f" kept ones. Each episode's reasons are in <code>episodes.parquet</code>"
        f" (<code>quality_reason</code>).{note}</p>"
        '<table class="kv"><tr><th>reason</th><th>episodes</th><th>kept</th></tr>'
        + "".join(rows)
        + "</table></div>"
    )


def _tasks_table(tasks: Any) -> str:
    """Episodes per task before and after the selection; starved tasks stand out."""
    if not tasks:
        return ""
    rows = []
    for t in tasks:
        starved = bool(t.get("starved"))
        flag = ' <b class="warn">starved: under a quarter of its share</b>' if starved else ""
        rows.append(
            f"<tr><th>{_e(str(t.get('task', '')))}</th><td>{int(t.get('episodes', 0))}</td>"
            f"<td>{int(t.get('selected', 0))}</td><td>{float(t.get('proportional', 0)):.1f}</td>"
            f"<td>{flag}</td></tr>"
        )
    return (
        '<div id="tasks"><h3>Episodes per task</h3><table class="kv"><tr><th>task</th>'
        "<th>episodes</th><th>kept</th><th>proportional share</th><th></th></tr>"
        + "".join(rows)
        + "</table></div>"
    )


def _figure_or_notice(fig_id: str, parts: PageParts, notice_key: str) -> str:
    if parts.figures.get(fig_id):
        return f'<div class="figure" id="{fig_id}" data-figure="{fig_id}-spec"></div>'
    return f'<p class="notice">{_e(parts.notices.get(notice_key, "not available"))}</p>'


def _k_search(parts: PageParts) -> str:
    run = parts.run
    sampled = run.selection.get("k_sample_episodes")
    sample = f"the segments of {sampled} sampled episodes" if sampled else "a sample of segments"
    lead = (
        f"SIEVE clusters {_e(sample)} for each candidate K and scores the "
        "clustering by (1 − J) · log R: episodes should differ in which primitives they use "
        "(low J) while each primitive is shared by many episodes (high R). The dashed line "
        f"marks the chosen K = {_e(run.k)}."
    )
    if len(run.k_curve) == 1:
        lead += " Only one K was evaluated (K was fixed, or the range held one value)."
    return (
        f'<section id="k-search"><h2>K search</h2><p class="lead">{lead}</p>'
        f"{_figure_or_notice('fig-kcurve', parts, 'k_curve')}</section>"
    )


def _patterns(parts: PageParts) -> str:
    cov = parts.coverage
    lead = (
        "A composition pattern is the ordered list of primitives of an episode. Selection "
        "flattens the distribution: frequent patterns give up share to rare ones."
    )
    if cov is not None and cov.patterns_before:
        top = cov.patterns_before[:50]
        n = max(parts.run.num_episodes, 1)
        kept = max(parts.run.num_selected, 1)
        before = 100.0 * sum(c for _, c in top) / n
        after = 100.0 * sum(cov.patterns_after.get(p, 0) for p, _ in top) / kept
        lead += (
            f" The {len(top)} patterns shown hold {before:.1f}% of the episodes before "
            f"selection and {after:.1f}% of the kept ones."
        )
    return (
        f'<section id="patterns"><h2>Composition patterns (top 50)</h2><p class="lead">{lead}</p>'
        f"{_figure_or_notice('fig-patterns', parts, 'patterns')}</section>"
    )


def _coverage(parts: PageParts) -> str:
    cov = parts.coverage
    if cov is None:
        return (
            '<section id="coverage"><h2>Primitive and transition coverage</h2>'
            f'<p class="notice">{_e(parts.notices.get("coverage", ""))}</p></section>'
        )
    lost_p = [
        c
        for c, b, a in zip(cov.primitives, cov.primitive_before, cov.primitive_after, strict=True)
        if b and not a
    ]
    lost_t = [t for t, a in zip(cov.transitions, cov.transition_after, strict=True) if not a]

    def tr(t: tuple[int, int]) -> str:
        return f"p{t[0]}→{'END' if t[1] == END else f'p{t[1]}'}"

    def chips(items: list[str], limit: int = 40) -> str:
        if not items:
            return "none"
        more = f" and {len(items) - limit:,} more" if len(items) > limit else ""
        return "".join(f'<span class="chip">{_e(x)}</span>' for x in items[:limit]) + more

    return (
        '<section id="coverage"><h2>Primitive and transition coverage</h2>'
        '<p class="lead">For each primitive (and each transition between consecutive '
        "primitives; a one-segment episode ends in END) the number of episodes that expose "
        "it, before and after selection. The buttons switch between counts and shares.</p>"
        f"{_figure_or_notice('fig-primitives', parts, 'coverage')}"
        '<div class="chips"><b>Primitives no kept episode exposes:</b> '
        f"{chips([f'p{c}' for c in lost_p])}</div>"
        f"{_figure_or_notice('fig-transitions', parts, 'coverage')}"
        '<div class="chips"><b>Transitions no kept episode exposes:</b> '
        f"{chips([tr(t) for t in lost_t])}</div>"
        "</section>"
    )


def _gallery(parts: PageParts) -> str:
    g = parts.gallery
    head = '<section id="gallery"><h2>Primitive gallery</h2>'
    lead = (
        '<p class="lead">A few member segments of each primitive (from different episodes, '
        "picked with the run's seed): their first, middle and last frame"
        + (f" from camera <code>{_e(g.camera)}</code>" if g.camera else "")
        + ".</p>"
    )
    notice = f'<p class="notice">{_e(g.notice)}</p>' if g.notice else ""
    cov = parts.coverage
    exposure = {}
    if cov is not None:
        exposure = {
            c: (b, a)
            for c, b, a in zip(
                cov.primitives, cov.primitive_before, cov.primitive_after, strict=True
            )
        }
    cards = []
    for prim in g.primitives:
        b, a = exposure.get(prim.primitive, (prim.episodes, 0))
        stats = (
            f"{prim.segments:,} segments in {prim.episodes:,} episodes · mean length "
            f"{prim.mean_length:.1f} frames · exposed by {b:,} → {a:,} episodes"
        )
        examples = []
        for ex in prim.examples:
            if not ex.frames:
                continue
            status = (
                '<span class="kept">kept</span>'
                if ex.kept
                else '<span class="dropped">dropped</span>'
            )
            figs = "".join(
                f'<figure><img src="{_e(uri)}" alt="primitive {prim.primitive}, episode '
                f'{ex.episode}, frame {f}" decoding="async">'
                f"<figcaption>{label} · f{f}</figcaption></figure>"
                for (f, uri), label in zip(ex.frames, ("start", "middle", "end"), strict=False)
            )
            examples.append(
                f'<div class="example"><div class="label">episode {ex.episode} · segment '
                f"{ex.segment} · frames {ex.start}–{ex.end - 1} · {status}</div>"
                f'<div class="frames">{figs}</div></div>'
            )
        if not examples and g.notice:
            continue
        body = "".join(examples) or '<div class="label">no frames could be read</div>'
        cards.append(
            f'<div class="prim" id="primitive-{prim.primitive}">'
            f"<h3>Primitive p{prim.primitive}</h3>"
            f'<div class="stats">{_e(stats)}</div>{body}</div>'
        )
    grid = f'<div class="prims">{"".join(cards)}</div>' if cards else ""
    return head + lead + notice + grid + "</section>"


def _episodes(parts: PageParts) -> str:
    return (
        '<section id="episodes"><h2>Episodes</h2>'
        '<p class="lead">Every episode with its pattern, bucket (the episodes sharing its '
        "pattern), the bucket's budget, its rank and distance to the bucket's medoid, and "
        "whether it was kept. Click a column to sort.</p>"
        '<div class="controls">'
        '<input type="search" id="episode-search" '
        'placeholder="filter: 3-1  ep:12  bucket:4  budget>0  kept:no" '
        'aria-label="filter episodes" autocomplete="off" spellcheck="false">'
        '<select id="episode-kept" aria-label="kept or dropped"><option value="all">all</option>'
        '<option value="kept">kept</option><option value="dropped">dropped</option></select>'
        '<select id="episode-page-size" aria-label="rows per page"><option>25</option>'
        "<option selected>50</option><option>100</option><option>500</option></select>"
        '<button id="episode-first" type="button">«</button>'
        '<button id="episode-prev" type="button">‹</button>'
        '<span id="episode-page"></span>'
        '<button id="episode-next" type="button">›</button>'
        '<button id="episode-last" type="button">»</button>'
        '<span class="count" id="episode-count">loading the episode table …</span>'
        '<button id="episode-csv" type="button" title="download the filtered rows">CSV</button>'
        '<span class="error" id="episode-query-error"></span></div>'
        '<p class="help">Terms must all hold. <code>3-1</code>: the pattern has primitives '
        "3, 1 in a row (a bare number also matches that episode index); "
        "<code>pattern=3-1-4</code>: exactly that pattern; <code>ep:</code>, "
        "<code>bucket:</code>, <code>size</code>, <code>budget</code>, <code>rank</code>, "
        "<code>distance</code>, <code>score</code> with <code>: = != &lt; &gt; &lt;= &gt;=</code>; "
        "<code>kept:yes</code> / <code>kept:no</code>.</p>"
        '<div class="tablewrap"><table class="episodes">'
        "<thead></thead><tbody></tbody></table></div>"
        "</section>"
    )


def _source_hash(text: str) -> str:
    """The CSP source expression that allows exactly this inline script or style text."""
    digest = hashlib.sha256(text.encode("utf-8")).digest()
    return "'sha256-" + base64.b64encode(digest).decode("ascii") + "'"


def content_security_policy(scripts: list[str]) -> str:
    """The page's Content-Security-Policy: nothing may load from anywhere (no network, no
    other file); the only scripts that run are the inline ones in ``scripts`` (allowed by
    their hashes) and ``blob:`` URLs, which only a script already running in the page can
    make (report.js starts plotly.js that way), so inline event handlers and injected
    ``<script>`` elements never run. Images: ``data:`` (the gallery) and ``blob:``
    (plotly's image export). Inline styles are allowed because plotly.js adds ``<style>``
    elements of its own at run time whose text the page cannot know in advance; with
    every load blocked, a style can change only how the page looks."""
    script_src = " ".join([*(_source_hash(t) for t in scripts), "blob:"])
    return (
        "default-src 'none'; "
        f"script-src {script_src}; "
        "style-src 'unsafe-inline'; "
        "img-src data: blob:; "
        "base-uri 'none'; form-action 'none'"
    )


def _raw_text(tag: str, text: str) -> str:
    """``text`` checked to stay inside a ``<tag>`` element: it must not close the element
    or open an HTML comment (which changes how a browser finds the end of a script)."""
    if re.search(rf"</{tag}|<!--", text, flags=re.IGNORECASE):
        raise ValueError(f"text for a <{tag}> element contains '</{tag}' or '<!--'")
    return text


def render_page(parts: PageParts) -> str:
    """The complete HTML document."""
    run = parts.run
    ds_path = run.dataset_path()
    title = f"SIEVE report: {ds_path.name if ds_path else run.run_dir.name}"
    sub = (
        f"{run.method} · kept {run.num_selected:,} of {run.num_episodes:,} episodes"
        + (f" · K = {run.k}" if run.k is not None else "")
        + (f" · seed {run.seed}" if run.seed is not None else "")
    )
    nav = "".join(
        f'<a href="#{anchor}">{label}</a>'
        for anchor, label in (
            ("summary", "Summary"),
            ("k-search", "K search"),
            ("patterns", "Patterns"),
            ("coverage", "Coverage"),
            ("gallery", "Gallery"),
            ("episodes", "Episodes"),
        )
    )
    specs = "".join(
        f'<script type="application/json" id="{_e(fig_id)}-spec">'
        f"{_raw_text('script', spec)}</script>"
        for fig_id, spec in parts.figures.items()
        if spec
    )
    body = "".join(
        (
            _summary(run, parts.coverage),
            _k_search(parts),
            _patterns(parts),
            _coverage(parts),
            _gallery(parts),
            _episodes(parts),
        )
    )
    css = _raw_text("style", _asset("report.css"))
    js = _raw_text("script", _asset("report.js"))
    csp = content_security_policy([js])
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en"><head><meta charset="utf-8">'
        # the policy holds no '"', '<', '>' or '&' (hashes are base64), so it reads as is
        f'<meta http-equiv="Content-Security-Policy" content="{csp}">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        '<meta name="generator" content="sieve ' + _e(__version__) + '">'
        f"<title>{_e(title)}</title><style>{css}</style></head><body>"
        f'<header><h1>{_e(title)}</h1><p class="sub">{_e(sub)}</p><nav>{nav}</nav></header>'
        f"<main>{body}</main>"
        f"<footer>Written by sieve {_e(__version__)} from {_e(run.run_dir)}. "
        f"Pattern labels such as {_e(pattern_label((3, 1, 4)))} list an episode's primitives "
        "in order.</footer>"
        f"{specs}"
        '<script type="application/octet-stream" id="episode-data">'
        f"{_raw_text('script', parts.table_blob)}</script>"
        f"<script>{js}</script>"
        f'<script type="text/plain" id="plotly-js">{_raw_text("script", parts.plotly_js)}</script>'
        "</body></html>\n"
    )

"""The report's plotly figures, as JSON specs the page renders with the embedded plotly.js.

Each builder returns a plotly ``Figure`` or None (with the reason the section shows
instead). Figures are serialised with :func:`figure_json` and drawn in the page by
``Plotly.newPlot``, so plotly.js is embedded once however many figures there are.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from sieve._deps import require
from sieve.report.data import END, Coverage, RunData, pattern_label

if TYPE_CHECKING:
    import plotly.graph_objects as go

__all__ = [
    "coverage_figures",
    "figure_json",
    "k_curve_figure",
    "pattern_figure",
    "plotly_js",
    "script_json",
]

BEFORE_COLOR = "#9aa5b1"
AFTER_COLOR = "#d9480f"
_FONT = {"family": "system-ui, -apple-system, 'Segoe UI', sans-serif", "size": 12}


def _go() -> Any:
    return require("plotly.graph_objects", extra="report", purpose="the HTML report's figures")


def plotly_js() -> str:
    """The plotly.js bundle shipped with the installed plotly (embedded once, inline)."""
    offline = require("plotly.offline", extra="report", purpose="the HTML report's figures")
    text: str = offline.get_plotlyjs()
    return text


def figure_json(fig: go.Figure) -> str:
    """The figure as JSON that is safe inside a ``<script>`` element."""
    pio = require("plotly.io", extra="report", purpose="the HTML report's figures")
    text: str = pio.to_json(fig, validate=False, pretty=False)
    return script_json(text)


_SCRIPT_UNSAFE = str.maketrans(
    {"<": "\\u003c", ">": "\\u003e", "&": "\\u0026", "\u2028": "\\u2028", "\u2029": "\\u2029"}
)


def script_json(text: str) -> str:
    """JSON text made safe to place between ``<script>`` tags: ``<``, ``>``, ``&`` and the
    line separators U+2028/U+2029 become ``\\uXXXX`` escapes. They can only occur inside
    JSON strings, where the escape means the same character, so ``JSON.parse`` gives the
    same value while no ``</script>`` or ``<!--`` is left in the page source."""
    return text.translate(_SCRIPT_UNSAFE)


def _layout(fig: go.Figure, *, height: int, **extra: Any) -> None:
    fig.update_layout(
        template="plotly_white",
        height=height,
        margin={"l": 60, "r": 20, "t": 40, "b": 50},
        font=_FONT,
        legend={"orientation": "h", "yanchor": "bottom", "y": 1.02, "x": 0},
        hoverlabel={"font_size": 12},
        **extra,
    )


def k_curve_figure(run: RunData) -> tuple[go.Figure | None, str]:
    """score, J and R against K with the chosen K marked; None if the run has no curve."""
    curve = sorted((p for p in run.k_curve if p.get("k") is not None), key=lambda p: float(p["k"]))
    if not curve and run.selection.get("k") is not None:
        return None, (
            f"K = {run.k} was not searched in this run (selection.json has no k_curve), so "
            "there is no curve to plot."
        )
    if not curve:
        return None, (
            f"The method {run.method!r} recorded no K-search curve (selection.json has no "
            "k_curve), so there is nothing to plot here."
        )
    go_ = _go()
    subplots = require("plotly.subplots", extra="report", purpose="the HTML report's figures")
    ks = [float(p["k"]) for p in curve]

    def series(key: str) -> list[float | None]:
        out: list[float | None] = []
        for p in curve:
            v = p.get(key)
            out.append(float(v) if v is not None and math.isfinite(float(v)) else None)
        return out

    fig = subplots.make_subplots(
        rows=3,
        cols=1,
        shared_xaxes=True,
        vertical_spacing=0.06,
        subplot_titles=(
            "score(K) = (1 − J) · log R",
            "J: median Jaccard similarity of episodes' primitive sets",
            "R: median number of sampled episodes per primitive",
        ),
    )
    rows = (("score", "#1f6feb"), ("J", "#6f42c1"), ("R", "#2da44e"))
    for row, (key, color) in enumerate(rows, start=1):
        fig.add_trace(
            go_.Scatter(
                x=ks,
                y=series(key),
                mode="lines+markers",
                name=key,
                line={"color": color, "width": 2},
                marker={"size": 6},
                hovertemplate=f"K=%{{x}}<br>{key}=%{{y:.4g}}<extra></extra>",
            ),
            row=row,
            col=1,
        )
    chosen = run.k
    if chosen is not None:
        for row in (1, 2, 3):
            fig.add_vline(
                x=chosen, line={"color": AFTER_COLOR, "dash": "dash", "width": 2}, row=row, col=1
            )
        best = next((p for p in curve if float(p["k"]) == float(chosen)), None)
        if best is not None and best.get("score") is not None:
            fig.add_trace(
                go_.Scatter(
                    x=[chosen],
                    y=[float(best["score"])],
                    mode="markers",
                    name=f"chosen K = {chosen}",
                    marker={"size": 14, "color": AFTER_COLOR, "symbol": "star"},
                    hovertemplate="chosen K=%{x}<br>score=%{y:.4g}<extra></extra>",
                ),
                row=1,
                col=1,
            )
    fig.update_xaxes(title_text="K (number of primitives)", row=3, col=1)
    _layout(fig, height=620, showlegend=True)
    fig.update_annotations(font_size=12)
    return fig, ""


def pattern_figure(
    cov: Coverage | None, run: RunData, *, top: int = 50
) -> tuple[go.Figure | None, str]:
    """Share of episodes in each of the ``top`` most common patterns, before and after."""
    if cov is None or not cov.patterns_before:
        return None, (
            f"The method {run.method!r} recorded no composition patterns (episodes.parquet "
            "has no pattern column and there is no segments.parquet)."
        )
    go_ = _go()
    shown = cov.patterns_before[:top]
    n_before = max(run.num_episodes, 1)
    n_after = max(run.num_selected, 1)
    labels = [pattern_label(p) for p, _ in shown]
    ticks = [lab if len(lab) <= 16 else lab[:15] + "…" for lab in labels]
    before = [n for _, n in shown]
    after = [cov.patterns_after.get(p, 0) for p, _ in shown]
    fig = go_.Figure()
    for name, counts, total, color in (
        (f"before ({run.num_episodes:,} episodes)", before, n_before, BEFORE_COLOR),
        (f"after ({run.num_selected:,} kept)", after, n_after, AFTER_COLOR),
    ):
        fig.add_trace(
            go_.Bar(
                x=list(range(len(shown))),
                y=[100.0 * c / total for c in counts],
                name=name,
                marker_color=color,
                customdata=[[lab, c] for lab, c in zip(labels, counts, strict=True)],
                hovertemplate="pattern %{customdata[0]}<br>%{customdata[1]:,} episodes"
                " (%{y:.2f}%)<extra>" + name.split(" ")[0] + "</extra>",
            )
        )
    fig.update_xaxes(
        tickmode="array",
        tickvals=list(range(len(shown))),
        ticktext=ticks,
        tickangle=-60,
        title_text=f"composition pattern (top {len(shown)} of {len(cov.patterns_before):,}"
        " by count before selection)",
    )
    fig.update_yaxes(title_text="share of episodes (%)")
    _layout(fig, height=460, barmode="group", bargap=0.15)
    return fig, ""


def _exposure_bars(
    labels: list[str], before: list[int], after: list[int], run: RunData, *, title: str, height: int
) -> go.Figure:
    go_ = _go()
    n_before = max(run.num_episodes, 1)
    n_after = max(run.num_selected, 1)
    fig = go_.Figure()
    series = (
        ("before", before, n_before, BEFORE_COLOR),
        ("after", after, n_after, AFTER_COLOR),
    )
    for name, counts, total, color in series:
        fig.add_trace(
            go_.Bar(
                x=labels,
                y=counts,
                name=name,
                marker_color=color,
                customdata=[100.0 * c / total for c in counts],
                hovertemplate="%{x}<br>%{y:,} episodes (%{customdata:.1f}% of "
                + name
                + ")<extra></extra>",
            )
        )
    share = [[100.0 * c / n_before for c in before], [100.0 * c / n_after for c in after]]
    # counts on a log axis when they span orders of magnitude (large datasets, small budgets)
    log_axis = max(before, default=0) >= 100
    fig.update_layout(
        updatemenus=[
            {
                "type": "buttons",
                "direction": "right",
                "x": 0.22,
                "xanchor": "left",
                "y": 1.02,
                "yanchor": "bottom",
                "pad": {"t": 0, "b": 0},
                "showactive": True,
                "active": 0,
                "buttons": [
                    {
                        "label": "episodes (log)" if log_axis else "episodes",
                        "method": "update",
                        "args": [
                            {"y": [before, after]},
                            {
                                "yaxis.type": "log" if log_axis else "linear",
                                "yaxis.dtick": 1 if log_axis else None,
                                "yaxis.title.text": "episodes exposing it",
                            },
                        ],
                    },
                    {
                        "label": "share of episodes (%)",
                        "method": "update",
                        "args": [
                            {"y": share},
                            {
                                "yaxis.type": "linear",
                                "yaxis.dtick": None,
                                "yaxis.title.text": "share of episodes (%)",
                            },
                        ],
                    },
                ],
            }
        ]
    )
    if log_axis:
        fig.update_yaxes(type="log", dtick=1)
    fig.update_yaxes(title_text="episodes exposing it")
    fig.update_xaxes(title_text=title, type="category")
    _layout(fig, height=height, barmode="group", bargap=0.15)
    return fig


def coverage_figures(
    cov: Coverage | None, run: RunData, *, max_transitions: int = 60
) -> tuple[go.Figure | None, go.Figure | None, str]:
    """Primitive and transition exposure (episodes that contain each), before and after."""
    if cov is None:
        return (
            None,
            None,
            (f"The method {run.method!r} assigns no primitives, so there is no coverage to show."),
        )
    prim = _exposure_bars(
        [f"p{c}" for c in cov.primitives],
        cov.primitive_before,
        cov.primitive_after,
        run,
        title="primitive",
        height=380,
    )
    shown = cov.transitions[:max_transitions]
    labels = [f"p{a}→{'END' if b == END else f'p{b}'}" for a, b in shown]
    trans = _exposure_bars(
        labels,
        cov.transition_before[: len(shown)],
        cov.transition_after[: len(shown)],
        run,
        title=(
            "transition"
            + (
                f" (the {len(shown)} most common of {len(cov.transitions):,})"
                if len(cov.transitions) > len(shown)
                else ""
            )
        ),
        height=420,
    )
    trans.update_xaxes(tickangle=-60)
    return prim, trans, ""

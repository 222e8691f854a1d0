"""The HTML selection report: ``sieve report DIR`` / ``sieve select ... --report``.

:func:`write_report` reads a run directory (``selection.json``, ``episodes.parquet``,
``segments.parquet``, optional ``timings.json``) and writes one self-contained
``report.html``: run summary, K-search curve, the top-50 composition patterns before and
after selection, primitive and transition coverage, a primitive gallery with frames from
the dataset's camera, and a searchable, sortable, paginated per-episode table that the
page decodes from an embedded gzip blob (so 100K episodes open quickly).

Modules: :mod:`~sieve.report.data` (loading, derived counts), :mod:`~sieve.report.figures`
(plotly), :mod:`~sieve.report.gallery` (frames), :mod:`~sieve.report.html` (the page),
:mod:`~sieve.report.browser` (headless Chromium, for checking a report).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from sieve.errors import ConfigError
from sieve.io.atomic import write_text_atomic
from sieve.io.output_guard import claim
from sieve.report.data import ReportError, RunData, coverage, episode_table_blob, load_run

__all__ = [
    "REPORT_FILE",
    "REPORT_SIGNATURE",
    "ReportConfig",
    "ReportError",
    "RunData",
    "load_run",
    "write_report",
]

log = logging.getLogger(__name__)

REPORT_FILE = "report.html"
#: Bytes in the first 4 KB of every report: how ``--overwrite`` knows a file is one.
REPORT_SIGNATURE = b'<meta name="generator" content="sieve '


@dataclass(frozen=True)
class ReportConfig:
    """Options of the report (the defaults suit datasets of any size)."""

    camera: str | None = None
    """Camera (video feature key) for the gallery; default: the dataset's first camera."""
    examples_per_primitive: int = 3
    """Member segments shown per primitive in the gallery (0 = no gallery frames)."""
    thumb_width: int = 160
    """Width in pixels of each gallery frame."""
    top_patterns: int = 50
    """Composition patterns shown in the distribution figure."""
    max_transitions: int = 60
    """Transitions shown in the coverage figure (the most common ones)."""

    def __post_init__(self) -> None:
        if not 0 <= self.examples_per_primitive <= 50:
            raise ConfigError(
                f"examples_per_primitive must be in [0, 50], got {self.examples_per_primitive!r}"
            )
        if not 16 <= self.thumb_width <= 1024:
            raise ConfigError(f"thumb_width must be in [16, 1024] pixels, got {self.thumb_width!r}")
        if not 1 <= self.top_patterns <= 500:
            raise ConfigError(f"top_patterns must be in [1, 500], got {self.top_patterns!r}")
        if not 1 <= self.max_transitions <= 1000:
            raise ConfigError(f"max_transitions must be in [1, 1000], got {self.max_transitions!r}")


def write_report(
    run_dir: str | Path,
    *,
    dataset: str | Path | None = None,
    out: Path | None = None,
    config: ReportConfig | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Write the HTML report of a run directory and return its path.

    ``dataset``: the LeRobot dataset for the gallery frames (default: the path recorded in
    ``selection.json``; without one the gallery says so). ``out``: the HTML file (default
    ``run_dir/report.html``). ``progress(done, total)`` is called while frames are read.
    The file is written to a temporary name and renamed, so it is never half-written.
    """
    from sieve.report import figures
    from sieve.report.gallery import Gallery, build_gallery
    from sieve.report.html import PageParts, render_page

    cfg = config or ReportConfig()
    started = time.perf_counter()
    run = load_run(run_dir)
    cov = coverage(run)
    notices: dict[str, str] = {}
    figs: dict[str, str | None] = {}
    kfig, notices["k_curve"] = figures.k_curve_figure(run)
    figs["fig-kcurve"] = figures.figure_json(kfig) if kfig is not None else None
    pfig, notices["patterns"] = figures.pattern_figure(cov, run, top=cfg.top_patterns)
    figs["fig-patterns"] = figures.figure_json(pfig) if pfig is not None else None
    prim, trans, notices["coverage"] = figures.coverage_figures(
        cov, run, max_transitions=cfg.max_transitions
    )
    figs["fig-primitives"] = figures.figure_json(prim) if prim is not None else None
    figs["fig-transitions"] = figures.figure_json(trans) if trans is not None else None
    if cfg.examples_per_primitive == 0:
        gallery = Gallery([], notice="The gallery was turned off (examples_per_primitive = 0).")
    else:
        gallery = build_gallery(
            run,
            dataset,
            camera=cfg.camera,
            per_primitive=cfg.examples_per_primitive,
            thumb_width=cfg.thumb_width,
            progress=progress,
        )
    blob, blob_info = episode_table_blob(run)
    page = render_page(
        PageParts(
            run=run,
            coverage=cov,
            figures=figs,
            notices=notices,
            gallery=gallery,
            table_blob=blob,
            plotly_js=figures.plotly_js(),
        )
    )
    target = Path(out) if out is not None else run.run_dir / REPORT_FILE
    target.parent.mkdir(parents=True, exist_ok=True)
    if out is None:
        claim(run.run_dir, [REPORT_FILE])
    write_text_atomic(target, page)
    log.info(
        "wrote %s (%.1f MB; episode table %d rows, %.1f MB gzip) in %.2f s",
        target,
        target.stat().st_size / 1e6,
        blob_info["rows"],
        blob_info["gzip_bytes"] / 1e6,
        time.perf_counter() - started,
    )
    return target

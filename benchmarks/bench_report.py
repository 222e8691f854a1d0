"""How fast the HTML report of a large run is written and opens in headless Chromium.

Writes a synthetic SIEVE run (``sieve.report.synthetic``, the real results writer) with
N episodes, writes its report, then opens it in headless Chromium several times and
measures: the load event, the moment the episode table is on screen (decoded from the
gzip blob and its first page drawn), the moment every figure is drawn, and how long a
filter and a sort take. The reference is the simple way to show such a table: every row
as a plain HTML ``<tr>`` in the page (same columns), opened the same way.

    .venv/bin/python benchmarks/bench_report.py               # 100,000 episodes
    .venv/bin/python benchmarks/bench_report.py --episodes 20000 --repeats 2

Target (issue 7): the 100K-episode report shows its table in under 5 s.
"""

from __future__ import annotations

import argparse
import html
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import pyarrow.parquet as pq

from sieve.report import write_report
from sieve.report.browser import ChromiumPage
from sieve.report.data import load_run, pattern_label
from sieve.report.synthetic import write_synthetic_run


def reference_page(run_dir: Path, out: Path) -> Path:
    """Every episode as a plain HTML table row (no JS, no compression)."""
    run = load_run(run_dir)
    table = pq.read_table(run_dir / "episodes.parquet")
    cols = [c for c in table.column_names if c != "pattern"]
    data = {c: table.column(c).to_pylist() for c in cols}
    pats = [pattern_label(p) for p in run.patterns or []]
    rows = []
    for i in range(table.num_rows):
        cells = [str(data["episode_index"][i]), pats[i] if pats else ""]
        cells += [html.escape(str(data[c][i])) for c in cols if c != "episode_index"]
        rows.append("<tr><td>" + "</td><td>".join(cells) + "</td></tr>")
    head = "<tr><th>" + "</th><th>".join(["episode", "pattern", *cols[1:]]) + "</th></tr>"
    out.write_text(
        "<!DOCTYPE html><html><head><meta charset='utf-8'><title>reference</title></head><body>"
        f"<table id='t'>{head}{''.join(rows)}</table>"
        "<script>window.sieveReport={ready: Promise.resolve({rows: "
        "document.querySelectorAll('#t tr').length - 1})};</script></body></html>"
    )
    return out


def open_report(path: Path) -> dict[str, float]:
    with ChromiumPage(width=1400, height=1000) as page:
        load = page.navigate(path.resolve().as_uri(), timeout=120)
        check = page.evaluate("window.sieveReport.ready", timeout=120)
        wall_ready = page.evaluate("performance.now()")
        result = {"load_s": load, "wall_s": wall_ready / 1000.0}
        timings = check.get("timings") if isinstance(check, dict) else None
        if timings:
            result["table_s"] = timings["table"] / 1000.0
            result["figures_s"] = timings["figures"] / 1000.0
            # a filter: type a pattern query and wait for the rows to change
            t0 = time.perf_counter()
            page.type_text("#episode-search", "1")
            page.evaluate(
                "(function(){var el=document.getElementById('episode-search');"
                "el.dispatchEvent(new KeyboardEvent('keydown',{key:'Enter'}));})()"
            )
            result["filter_s"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            page.click('th[data-col="distance"]')
            page.evaluate("document.querySelector('table.episodes tbody tr') !== null")
            result["sort_s"] = time.perf_counter() - t0
            result["matches"] = float(
                page.evaluate("Number(document.getElementById('episodes').dataset.matches)")
            )
        errors = page.errors()
        if errors:
            raise SystemExit(f"console errors in {path}: {errors}")
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=100_000)
    parser.add_argument("--primitives", type=int, default=24)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="bench-report-") as tmp:
        run_dir = Path(tmp) / "run"
        t0 = time.perf_counter()
        write_synthetic_run(run_dir, num_episodes=args.episodes, num_primitives=args.primitives)
        t_run = time.perf_counter() - t0
        t0 = time.perf_counter()
        report = write_report(run_dir)
        t_write = time.perf_counter() - t0
        t0 = time.perf_counter()
        ref = reference_page(run_dir, Path(tmp) / "reference.html")
        t_ref_write = time.perf_counter() - t0

        ours = [open_report(report) for _ in range(args.repeats)]
        # the plain table takes about a minute per open on a shared machine: open it once
        theirs = [open_report(ref)]
        size = report.stat().st_size / 1e6
        ref_size = ref.stat().st_size / 1e6

    def med(rows: list[dict[str, float]], key: str) -> float:
        return statistics.median(r[key] for r in rows)

    print(
        f"\nreport of a synthetic run with {args.episodes:,} episodes, {args.primitives} primitives"
    )
    print(
        f"(machine: {os.cpu_count()} cores, shared; median of {args.repeats} opens of the report, "
        "1 of the plain table)\n"
    )
    print(f"{'':34} {'report.html':>12} {'plain <table>':>14} {'ratio':>7}")
    print(f"{'write (s)':34} {t_write:12.2f} {t_ref_write:14.2f} {t_write / t_ref_write:7.2f}")
    print(f"{'file size (MB)':34} {size:12.1f} {ref_size:14.1f} {size / ref_size:7.2f}")
    lo, lr = med(ours, "load_s"), med(theirs, "load_s")
    print(f"{'load event (s)':34} {lo:12.2f} {lr:14.2f} {lo / lr:7.2f}")
    to, tr = med(ours, "table_s"), med(theirs, "wall_s")
    print(f"{'table on screen (s)':34} {to:12.2f} {tr:14.2f} {to / tr:7.2f}")
    print(f"{'all figures drawn (s)':34} {med(ours, 'figures_s'):12.2f} {'—':>14}")
    print(f"{'filter by a pattern query (s)':34} {med(ours, 'filter_s'):12.2f} {'—':>14}")
    sort_label = f"sort {args.episodes:,} rows by distance (s)"
    print(f"{sort_label:34} {med(ours, 'sort_s'):12.2f} {'—':>14}")
    print(
        f"\n(run files written in {t_run:.1f} s; target: table on screen < 5 s:"
        f" {'met' if to < 5 else 'NOT met'})"
    )


if __name__ == "__main__":
    main()

"""Do primitives follow the recording session or the motion? (issue 37, item 4)

Writes pools of two-arm recordings in three sessions (episode blocks of 10, 20 and 10)
whose idle arm and hand rest at a per-session offset (:mod:`sieve.sim.session_offsets`),
finds primitives with the proprio encoder's ``pose`` features, with ``motion`` and with
``auto`` (the default: pose, and motion where the session check fires), and prints, per
offset scale, the mean over pool seeds of the normalised mutual information (NMI) and
adjusted Rand index (ARI) of the primitive id with the session and with the segment's
motion class, the K found and on how many pools ``auto`` switched to motion::

    OMP_NUM_THREADS=1 python research/bench_session_offsets.py \\
        --out research/results/session_offsets.md

``--interleaved`` shuffles the sessions over the episode indices and records them in a
``recorded_at`` column of ``meta/episodes`` (no block of episodes shows them; only that
field can).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

import sieve
from sieve.bench.tables import emit_lines as emit
from sieve.sim.session_offsets import add_session_field, primitive_agreement, write_session_pool

_KEYS = ("nmi_session", "nmi_motion", "ari_session", "ari_motion", "k")


def _speed(episodes: int, repeats: int = 3) -> list[str]:
    """Fit + encode time of both feature sets on one pool of ``episodes`` (interleaved,
    best of ``repeats``)."""
    with tempfile.TemporaryDirectory() as tmp:
        n = episodes // 4
        pool = write_session_pool(Path(tmp) / "ds", sessions=(n, 2 * n, episodes - 3 * n))
        reader = sieve.open_dataset(pool.root)
        best = {"pose": float("inf"), "motion": float("inf")}
        for _ in range(repeats):
            for features in best:
                t = time.perf_counter()
                enc = sieve.make_encoder("proprio", features=features).fit(reader, pool.spans)
                for _ep, _rows in enc.encode_episodes(reader, pool.spans, sorted(pool.spans)):
                    pass
                best[features] = min(best[features], time.perf_counter() - t)
    segments = 3 * episodes
    return [
        f"Fit + encode, {episodes} episodes ({segments} segments), best of {repeats}: "
        + ", ".join(f"{f} {t:.2f} s ({segments / t:,.0f} segments/s)" for f, t in best.items())
    ]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, default=5, help="pool seeds 0..N-1 (default 5)")
    p.add_argument("--scales", type=float, nargs="+", default=[0.0, 0.3, 0.6])
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--speed", type=int, default=0, metavar="N", help="also time N episodes")
    p.add_argument(
        "--interleaved",
        action="store_true",
        help="sessions shuffled over the episode indices, named by a recorded_at column",
    )
    args = p.parse_args()
    if args.speed:
        emit(_speed(args.speed), None)
        if not args.seeds:
            return
    t0 = time.perf_counter()
    lines = [
        "| offset scale | features | NMI session | NMI motion | ARI session | ARI motion | K"
        " | switched |",
        "|---|---|---|---|---|---|---|---|",
    ]
    with tempfile.TemporaryDirectory() as tmp:
        for scale in args.scales:
            per: dict[str, list[dict[str, float]]] = {"pose": [], "motion": [], "auto": []}
            for seed in range(args.seeds):
                pool = write_session_pool(
                    Path(tmp) / f"s{scale:g}-{seed}",
                    offset_scale=scale,
                    seed=seed,
                    interleaved=args.interleaved,
                )
                if args.interleaved:
                    add_session_field(pool)
                for features, out in per.items():
                    out.append(primitive_agreement(pool, features, seed=seed))
            for features, out in per.items():
                cells = []
                for key in _KEYS:
                    v = np.array([o[key] for o in out])
                    cells.append(f"{v.mean():.2f} ({v.min():.2f}-{v.max():.2f})")
                switched = sum(int(o["switched"]) for o in out)
                cells.append(f"{switched}/{len(out)}")
                lines.append(f"| {scale:g} | {features} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Mean (min-max) over pool seeds 0-{args.seeds - 1}; 40 episodes of 3 segments,"
        " 4 motion classes, sessions of 10, 20 and 10 episodes"
        + (
            " shuffled over the episode indices and named by a `recorded_at` column"
            if args.interleaved
            else ""
        )
        + f"; noise 0.005 on every dim; {time.perf_counter() - t0:.0f} s.",
        "",
        "Command: `OMP_NUM_THREADS=1 python research/bench_session_offsets.py"
        f" --seeds {args.seeds} --scales {' '.join(f'{s:g}' for s in args.scales)}"
        + (
            " --interleaved --out research/results/session_offsets_interleaved.md`"
            if args.interleaved
            else " --out research/results/session_offsets.md`"
        ),
    ]
    emit(lines, args.out)


if __name__ == "__main__":
    main()

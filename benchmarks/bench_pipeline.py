"""Speed and memory of the post-encoding SIEVE pipeline on synthetic clustered features.

Two cases (each run in a fresh subprocess, so peak RSS belongs to that case alone):

``scale``    the whole library pipeline (``sieve.pipeline.run.select_from_arrays``: PCA, K search
             over 20 candidates, final clustering, patterns, allocation, medoid ranking) on
             N episodes x 3 segments x 256 dims, once per k-means backend. Reports wall time
             per stage and peak RSS against the feature matrix's size.
             Targets: < 10 min and < 3x the feature matrix at 1,000,000 episodes.
``compare``  the same pipeline side by side with a straightforward reference in one run:
             J and R computed pairwise (blocked dense products over all sampled episode
             pairs), the naive greedy (every bucket's gain every step) and the pairwise
             medoid (full cosine matrix per bucket). Both use the same PCA and the same
             k-means calls with the same seeds; the script checks they select the same
             episodes and reports the speed-up. Target: >= 20x at 100,000 episodes.

``wide``     the selection from a features parquet at a real encoder width (``--dims 3072``:
             V-JEPA 2 ViT-L, 3 frames x 1024), as ``sieve select --features F --budget
             0.5 --k-range 2:200 --kmeans faiss`` runs it: the file is written first
             (block by block, snappy, as ``sieve embed`` writes it), then selected from in
             three ways, each in its own process: ``stream`` (this version: vectors read
             block by block, only the 256-dim projection in memory), ``memory`` (this
             version, every vector loaded first: the selections must be identical) and,
             with ``--reference-src``, ``reference`` (an older checkout's ``src``, e.g.
             0.1, which loads everything and falls back to IncrementalPCA). A mode runs
             only where its memory estimate fits this machine. Targets (2 threads):
             10K x 3 x 3072 < 10 s, 50K < 45 s, both < 2x the features in memory;
             300K < 5 min, < 6 GB; 1M (37 GB) < 15 min, < 8 GB.

Usage::

    python benchmarks/bench_pipeline.py              # scale 1M (sklearn, faiss) + compare 100K
    python benchmarks/bench_pipeline.py --case compare --episodes 20000
    python benchmarks/bench_pipeline.py --case scale --episodes 100000 --kmeans faiss
    python benchmarks/bench_pipeline.py --quick              # small sizes, a smoke run
    python benchmarks/bench_pipeline.py --case wide --dims 3072 --threads 2 \
        --sizes 10000 50000 150000 300000 1000000 --reference-src OLD_CHECKOUT/src

Threads: numeric libraries are limited to ``--threads`` (default 1; on the shared 2-core
machine two threads ran slower). The K search range is ``--k-range`` (default 2:200; the
default K_max = sampled segments // 20 would be 15,000 at 1M episodes).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _out import emit

HERE = Path(__file__).resolve().parent


# ---- synthetic data ---------------------------------------------------------------------------


def make_features(
    n_episodes: int,
    *,
    dim: int = 256,
    n_primitives: int = 60,
    n_templates: int = 300,
    seed: int = 0,
):
    """(values float32 (3N, dim), episode, segment, true labels): 3 segments per episode.

    Primitive centres ~ N(0, 1) per dimension, noise 0.35 per dimension; every episode
    follows one of ``n_templates`` primitive triples, drawn with Zipf-like frequencies.
    """
    import numpy as np

    rng = np.random.default_rng(seed)
    centres = rng.standard_normal((n_primitives, dim)).astype(np.float32)
    templates = rng.integers(0, n_primitives, size=(n_templates, 3))
    freq = 1.0 / np.arange(1, n_templates + 1) ** 0.8
    choice = rng.choice(n_templates, size=n_episodes, p=freq / freq.sum())
    labels = templates[choice].reshape(-1)
    values = np.empty((labels.size, dim), dtype=np.float32)
    step = 1 << 18
    for a in range(0, labels.size, step):
        block = rng.standard_normal((min(step, labels.size - a), dim), dtype=np.float32)
        block *= np.float32(0.35)
        block += centres[labels[a : a + step]]
        values[a : a + step] = block
    episode = np.repeat(np.arange(n_episodes, dtype=np.int64), 3)
    segment = np.tile(np.arange(3, dtype=np.int64), n_episodes)
    return values, episode, segment, labels


# ---- reference implementations -----------------------------------------------------------


def pairwise_j_and_r(labels, episodes, k):
    """J and R straight from their definitions, over all pairs of sampled episodes."""
    import numpy as np

    uniq, inv = np.unique(episodes, return_inverse=True)
    n = uniq.size
    member = np.zeros((n, k), dtype=np.float64)
    member[inv, labels] = 1.0
    size = member.sum(axis=1)
    per_episode = np.empty(n, dtype=np.float64)
    block = max(1, (1 << 24) // max(n, 1))
    for a in range(0, n, block):
        inter = member[a : a + block] @ member.T
        union = size[a : a + block, None] + size[None, :] - inter
        jac = inter / union
        per_episode[a : a + block] = (jac.sum(axis=1, dtype=np.float64) - 1.0) / (n - 1)
    j = float(np.median(per_episode))
    r = float(np.median(member.sum(axis=0)))
    return j, r


# ---- workers (run in a subprocess) --------------------------------------------------------------


def _limit_threads(threads: int):
    from threadpoolctl import threadpool_limits

    return threadpool_limits(threads)


def _peak_rss_bytes() -> int:
    import resource

    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def worker_scale(args: argparse.Namespace) -> dict:

    from sieve.pipeline.run import SelectConfig, select_from_arrays
    from sieve.stages.primitives import PrimitiveConfig

    _limit_threads(args.threads)
    _warm_up()
    rss_start = _peak_rss_bytes()
    t0 = time.perf_counter()
    values, episode, segment, _ = make_features(args.episodes, seed=args.seed)
    t_gen = time.perf_counter() - t0
    base_rss = _peak_rss_bytes()
    k_min, k_max = args.k_range
    cfg = SelectConfig(
        primitives=PrimitiveConfig(k_min=k_min, k_max=k_max, k_candidates=20, kmeans=args.kmeans),
        seed=args.seed,
    )
    t0 = time.perf_counter()
    run = select_from_arrays(values, episode, segment, args.budget, config=cfg)
    wall = time.perf_counter() - t0
    return {
        "case": "scale",
        "kmeans": args.kmeans,
        "episodes": args.episodes,
        "segments": int(values.shape[0]),
        "dim": int(values.shape[1]),
        "feature_bytes": int(values.nbytes),
        "generate_s": t_gen,
        "wall_s": wall,
        "timings": run.timings,
        "k": run.k,
        "patterns": run.patterns.num_patterns,
        "selected": int(run.selected.size),
        "rss_start": rss_start,
        "rss_after_generate": base_rss,
        "peak_rss": _peak_rss_bytes(),
        "threads": args.threads,
        "numba": _numba(),
        "k_range": list(args.k_range),
    }


def write_wide_features(
    path: Path, n_episodes: int, dim: int, *, seed: int = 0, n_primitives: int = 60
) -> dict:
    """Write N episodes x 3 segments x ``dim`` clustered features to ``path``, block by
    block (never all in memory): primitive centres ~ N(0, 1) per dimension, noise 0.35,
    one of 300 primitive triples per episode with Zipf-like frequencies."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    rng = np.random.default_rng(seed)
    centres = rng.standard_normal((n_primitives, dim)).astype(np.float32)
    templates = rng.integers(0, n_primitives, size=(300, 3))
    freq = 1.0 / np.arange(1, 301) ** 0.8
    choice = rng.choice(300, size=n_episodes, p=freq / freq.sum())
    labels = templates[choice].reshape(-1)
    n = labels.size
    rows = max(1, (32 * 1024**2) // (4 * dim))
    schema = pa.schema(
        [
            ("episode_index", pa.int64()),
            ("segment_index", pa.int64()),
            ("feature", pa.list_(pa.float32())),
        ]
    )
    tmp = path.with_name(path.name + ".tmp")
    from sieve.features.table import FEATURES_WRITE_OPTIONS

    with pq.ParquetWriter(tmp, schema, **FEATURES_WRITE_OPTIONS) as writer:
        for a in range(0, n, rows):
            m = min(rows, n - a)
            block_rng = np.random.default_rng([seed, a])
            block = block_rng.standard_normal((m, dim), dtype=np.float32)
            block *= np.float32(0.35)
            block += centres[labels[a : a + m]]
            r = np.arange(a, a + m, dtype=np.int64)
            offsets = pa.array(np.arange(0, m * dim + 1, dim, dtype=np.int32))
            writer.write_table(
                pa.table(
                    {
                        "episode_index": r // 3,
                        "segment_index": r % 3,
                        "feature": pa.ListArray.from_arrays(offsets, pa.array(block.reshape(-1))),
                    },
                    schema=schema,
                )
            )
    os.replace(tmp, path)
    return {"segments": int(n), "file_bytes": path.stat().st_size, "feature_bytes": n * dim * 4}


def worker_wide(args: argparse.Namespace) -> dict:
    """One selection from the features parquet ``args.features`` in ``args.mode``."""
    import numpy as np

    from sieve.pipeline.run import SelectConfig, select_from_features

    _limit_threads(args.threads)
    rss_start = _peak_rss_bytes()
    k_min, k_max = args.k_range
    fit_rows = None
    if args.mode in ("sampled", "reference-sampled"):  # axes fitted on a sample (--pca-fit-rows)
        import pyarrow.parquet as pq

        segments = pq.ParquetFile(args.features).metadata.num_rows
        fit_rows = max(1, int(segments * args.pca_fit_fraction))
    cfg = SelectConfig.from_options(
        k_min=k_min,
        k_max=k_max,
        k_candidates=20,
        kmeans=args.kmeans,
        seed=args.seed,
        pca_fit_rows=fit_rows,
    )
    t0 = time.perf_counter()
    if args.mode == "memory":
        from sieve.features.table import SegmentFeatures

        source = SegmentFeatures.from_parquet(args.features)
    else:  # stream (this version) or reference (an older version, which loads the file)
        source = args.features
    run = select_from_features(source, args.budget, config=cfg)
    wall = time.perf_counter() - t0
    np.save(args.selection_out, np.asarray(run.selected, dtype=np.int64))
    return {
        "mode": args.mode,
        "wall_s": wall,
        "timings": run.timings,
        "k": int(run.k),
        "patterns": int(run.patterns.num_patterns),
        "selected": int(run.selected.size),
        "pca": run.extra.get("pca", {}),
        "rss_start": rss_start,
        "peak_rss": _peak_rss_bytes(),
    }


def _warm_up() -> None:
    """Import everything and load the compiled kernels once, on a tiny input."""
    from sieve.pipeline.run import SelectConfig, select_from_arrays
    from sieve.stages.allocation import allocate
    from sieve.stages.primitives import PrimitiveConfig

    values, episode, segment, _ = make_features(300, dim=16, n_primitives=4, n_templates=5)
    run = select_from_arrays(
        values, episode, segment, 0.5, config=SelectConfig(primitives=PrimitiveConfig(k=4))
    )
    allocate(run.patterns, 10, backend="numba" if _numba() else "python")


def _numba() -> bool:
    from sieve.stages.allocation import numba_available

    return numba_available()


def worker_compare(args: argparse.Namespace) -> dict:
    import numpy as np

    from sieve.features.table import SegmentFeatures
    from sieve.pipeline.run import SelectConfig, resolve_budget, select_from_arrays
    from sieve.stages.allocation import allocate, allocate_naive
    from sieve.stages.criterion import (
        cluster_reach,
        cluster_sets,
        criterion_score,
        jaccard_concentration,
    )
    from sieve.stages.kmeans import fit_kmeans
    from sieve.stages.patterns import build_patterns
    from sieve.stages.primitives import PrimitiveConfig, _stage_seed, candidate_ks, sample_episodes
    from sieve.stages.reduction import reduce_dimensions
    from sieve.stages.within_bucket import rank_within_buckets, rank_within_buckets_pairwise

    _limit_threads(args.threads)
    _warm_up()
    values, episode, segment, _ = make_features(args.episodes, seed=args.seed)
    k_min, k_max = args.k_range
    prim_cfg = PrimitiveConfig(k_min=k_min, k_max=k_max, k_candidates=20, kmeans=args.kmeans)
    cfg = SelectConfig.from_options(primitives=prim_cfg, seed=args.seed)

    # Fast: the library pipeline, end to end.
    t0 = time.perf_counter()
    fast = select_from_arrays(values, episode, segment, args.budget, config=cfg)
    fast_wall = time.perf_counter() - t0
    fast_stage = {
        "pca": fast.timings["pca"],
        "k-means (search + final)": fast.timings["primitives"],
        "patterns": fast.timings["patterns"],
        "allocation": fast.timings["allocation"],
        "within-bucket": fast.timings["within_bucket"],
        "tables": fast.timings.get("tables", 0.0),
    }

    # Reference: same PCA and k-means calls, straightforward J/R, naive greedy, pairwise medoid.
    ref: dict[str, float] = {}
    t_all = time.perf_counter()
    t0 = time.perf_counter()
    feats = SegmentFeatures.from_arrays(values, episode, segment)
    z = reduce_dimensions(feats.values, n_components=cfg.n_components, seed=args.seed).z
    ref["pca"] = time.perf_counter() - t0
    ep_ids, counts = np.unique(feats.episode_index, return_counts=True)
    sample = sample_episodes(
        ep_ids, counts, fraction=prim_cfg.k_sample, min_segments=k_max, seed=args.seed
    )
    in_sample = np.isin(feats.episode_index, sample)
    z_s, ep_s = z[in_sample], feats.episode_index[in_sample]
    ks = candidate_ks(prim_cfg, int(z_s.shape[0]))
    t_km = 0.0
    t_jr_ref = 0.0
    t_jr_fast = 0.0
    curve = []
    max_dj = 0.0
    for k in ks:
        t0 = time.perf_counter()
        fit = fit_kmeans(
            z_s,
            k,
            backend=prim_cfg.kmeans,
            seed=_stage_seed(args.seed, 2, k),
            batch_size=prim_cfg.batch_size,
        )
        t_km += time.perf_counter() - t0
        t0 = time.perf_counter()
        j, r = pairwise_j_and_r(fit.labels, ep_s, k)
        t_jr_ref += time.perf_counter() - t0
        t0 = time.perf_counter()
        sets = cluster_sets(fit.labels, ep_s)
        j_fast, r_fast = jaccard_concentration(sets), cluster_reach(sets, k)
        t_jr_fast += time.perf_counter() - t0
        max_dj = max(max_dj, abs(j - j_fast))
        assert r == r_fast, (k, r, r_fast)
        curve.append((k, criterion_score(j, r)))
    k_star = max(curve, key=lambda e: (e[1], -e[0]))[0]
    t0 = time.perf_counter()
    final = fit_kmeans(
        z,
        k_star,
        backend=prim_cfg.kmeans,
        seed=_stage_seed(args.seed, 3, k_star),
        batch_size=prim_cfg.batch_size,
    )
    t_km += time.perf_counter() - t0
    ref["k-means (search + final)"] = t_km + t_jr_ref
    ref["  of which J, R"] = t_jr_ref
    t0 = time.perf_counter()
    pats = build_patterns(final.labels, feats.offsets, feats.episodes, num_primitives=k_star)
    ref["patterns"] = time.perf_counter() - t0
    budget_n = resolve_budget(args.budget, feats.num_episodes)
    t0 = time.perf_counter()
    alloc_ref = allocate_naive(pats, budget_n)
    ref["allocation"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    within_ref = rank_within_buckets_pairwise(z, feats.offsets, pats.bucket_of_episode)
    ref["within-bucket"] = time.perf_counter() - t0
    keep_ref = within_ref.rank < alloc_ref[pats.bucket_of_episode]
    ref_wall = time.perf_counter() - t_all
    selected_ref = feats.episodes[keep_ref]

    # The fast J/R and allocation timed on the same inputs, for per-stage ratios.
    t0 = time.perf_counter()
    alloc_fast = allocate(pats, budget_n)
    t_alloc_fast = time.perf_counter() - t0
    t0 = time.perf_counter()
    within_fast = rank_within_buckets(z, feats.offsets, pats.bucket_of_episode)
    t_within_fast = time.perf_counter() - t0
    fast_stage["  of which J, R"] = t_jr_fast
    return {
        "case": "compare",
        "kmeans": args.kmeans,
        "episodes": args.episodes,
        "sample_episodes": int(sample.size),
        "k_star": int(k_star),
        "k_fast": int(fast.k),
        "patterns": pats.num_patterns,
        "fast_wall": fast_wall,
        "ref_wall": ref_wall,
        "fast": fast_stage,
        "ref": ref,
        "same_selection": bool(np.array_equal(selected_ref, fast.selected)),
        "same_allocation": bool(np.array_equal(alloc_ref, alloc_fast)),
        "same_medoids": bool(np.array_equal(within_ref.medoid, within_fast.medoid)),
        "max_abs_dJ": max_dj,
        "alloc_fast_same_inputs": t_alloc_fast,
        "within_fast_same_inputs": t_within_fast,
        "threads": args.threads,
        "peak_rss": _peak_rss_bytes(),
    }


def worker_alloc(args: argparse.Namespace) -> dict:
    """The greedy allocation alone: naive vs lazy (Python heapq) vs lazy (numba)."""
    import numpy as np

    from sieve.stages.allocation import allocate, allocate_naive, numba_available
    from sieve.stages.patterns import build_patterns

    _limit_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    n_patterns = args.patterns
    budget = args.alloc_budget
    pats: set[tuple[int, ...]] = set()
    while len(pats) < n_patterns:
        pats.add(tuple(int(v) for v in rng.integers(0, 40, size=rng.integers(1, 6))))
    patterns = sorted(pats)
    # bucket sizes: Zipf-like, scaled so that the pool holds twice the budget
    w = 1.0 / np.arange(1, n_patterns + 1) ** 0.7
    sizes = np.maximum(1, np.round(w / w.sum() * 2 * budget)).astype(np.int64)
    labels = np.concatenate([np.tile(p, s) for p, s in zip(patterns, sizes, strict=True)])
    lengths = np.repeat([len(p) for p in patterns], sizes)
    offsets = np.r_[0, np.cumsum(lengths)]
    built = build_patterns(labels, offsets, np.arange(lengths.size))
    out: dict = {
        "case": "alloc",
        "patterns": built.num_patterns,
        "budget": budget,
        "episodes": int(lengths.size),
        "threads": args.threads,
    }
    if numba_available():
        allocate(built, 10, backend="numba")  # load the compiled kernel
    runs = [
        ("lazy, numba", lambda: allocate(built, budget, backend="numba")),
        ("lazy, Python heapq", lambda: allocate(built, budget, backend="python")),
        ("naive (all gains every step)", lambda: allocate_naive(built, budget)),
    ]
    results = {}
    for name, fn in runs:
        t0 = time.perf_counter()
        results[name] = fn()
        out[name] = time.perf_counter() - t0
    first = next(iter(results.values()))
    out["identical"] = all(np.array_equal(first, r) for r in results.values())
    return out


def format_alloc(rows: list[dict]) -> list[str]:
    out = ["", "## Greedy allocation alone", ""]
    for r in rows:
        out.append(
            f"budget {r['budget']:,} over {r['patterns']:,} patterns "
            f"({r['episodes']:,} episodes), threads={r['threads']}"
        )
        out.append("")
        out.append(f"| {'implementation':<30} | {'seconds':>8} | {'vs naive':>9} |")
        out.append("|" + "-" * 32 + "|" + "-" * 10 + "|" + "-" * 11 + "|")
        naive = r["naive (all gains every step)"]
        for name in ("naive (all gains every step)", "lazy, Python heapq", "lazy, numba"):
            out.append(f"| {name:<30} | {r[name]:>8.2f} | {naive / r[name]:>8.1f}x |")
        out.append("")
        out.append(f"identical allocations: {r['identical']}")
    return out


# ---- driver ----------------------------------------------------------------------------


def _worker_env(args: argparse.Namespace) -> dict[str, str]:
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        env[var] = str(args.threads)
    return env


def _worker_cmd(case: str, args: argparse.Namespace, kmeans: str, extra: list[str]) -> list[str]:
    """This script as a worker of ``case`` with the shared settings, then ``extra``."""
    return [
        sys.executable,
        str(Path(__file__).resolve()),
        "--worker",
        case,
        "--threads",
        str(args.threads),
        "--seed",
        str(args.seed),
        "--budget",
        str(args.budget),
        "--k-range",
        f"{args.k_range[0]}:{args.k_range[1]}",
        "--kmeans",
        kmeans,
        *extra,
    ]


def _run_worker(case: str, args: argparse.Namespace, **over) -> dict:
    extra = [
        "--episodes",
        str(over.get("episodes", args.episodes or 0)),
        "--patterns",
        str(args.patterns),
        "--alloc-budget",
        str(args.alloc_budget),
    ]
    cmd = _worker_cmd(case, args, over.get("kmeans", "sklearn"), extra)
    proc = subprocess.run(cmd, env=_worker_env(args), capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr)
        raise SystemExit(f"worker {case} failed ({proc.returncode})")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _run_wide_worker(mode: str, path: Path, sel_out: Path, args: argparse.Namespace) -> dict:
    env = _worker_env(args)
    if mode.startswith("reference"):
        env["PYTHONPATH"] = os.pathsep.join(
            [str(Path(args.reference_src).resolve()), env.get("PYTHONPATH", "")]
        ).rstrip(os.pathsep)
    extra = ["--mode", mode, "--features", str(path), "--selection-out", str(sel_out)]
    extra += ["--pca-fit-fraction", str(args.pca_fit_fraction)]
    cmd = _worker_cmd("wide", args, args.kmeans[0], extra)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-3:]
        if proc.returncode < 0:  # a signal; SIGKILL here is the out-of-memory killer's
            why = f"killed by signal {-proc.returncode}"
            why += " (likely out of memory)" if proc.returncode == -9 else ""
        else:
            why = f"exit {proc.returncode}: {' | '.join(tail)}"
        return {
            "mode": mode,
            "failed": why,
            "process_s": time.perf_counter() - t0,
        }
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["process_s"] = time.perf_counter() - t0
    return out


def _ram_bytes() -> int:
    return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))


def _wide_estimate(mode: str, n_seg: int, dim: int) -> float:
    """Rough peak memory of one mode (bytes), to skip what cannot fit."""
    feats = n_seg * dim * 4
    z = n_seg * 256 * 4
    if mode in ("stream", "sampled", "reference-sampled"):
        return 2.2 * z + 1.0e9
    if mode == "memory":  # loading the file: 3.6x the float32 features measured at 50K
        return 3.6 * feats + 2.2 * z + 1.0e9
    svd = 3 * n_seg * dim * 8 if n_seg * dim * 8 <= 2 * 1024**3 else 0
    return 4.0 * feats + svd + 0.5e9  # 0.1: 3.9x the features measured at 150K episodes


def run_wide(args: argparse.Namespace) -> list[dict]:
    import numpy as np

    work = args.work_dir or Path(tempfile.mkdtemp(prefix="sieve-wide-"))
    work.mkdir(parents=True, exist_ok=True)
    modes = args.modes or ["stream", "memory"] + (["reference"] if args.reference_src else [])
    ram = _ram_bytes()
    results = []
    for n in args.sizes:
        path = work / f"wide-{n}x3x{args.dims}.parquet"
        t0 = time.perf_counter()
        if args.reuse_files and path.exists():  # written by an earlier run (--keep-files)
            import pyarrow.parquet as pq

            segments = pq.ParquetFile(path).metadata.num_rows
            gen = {
                "segments": segments,
                "file_bytes": path.stat().st_size,
                "feature_bytes": segments * args.dims * 4,
                "reused": True,
            }
        else:
            print(f"wide: writing {n:,} x 3 x {args.dims} ...", file=sys.stderr, flush=True)
            gen = write_wide_features(path, n, args.dims, seed=args.seed)
        gen["generate_s"] = time.perf_counter() - t0
        entry: dict = {"episodes": n, "dim": args.dims, **gen, "modes": {}}
        selections = {}
        for mode in modes:
            est = _wide_estimate(mode, gen["segments"], args.dims)
            if est > 0.9 * ram:
                entry["modes"][mode] = {"mode": mode, "skipped": f"needs ~{est / 1e9:.0f} GB"}
                continue
            print(f"wide: {n:,} episodes, {mode} ...", file=sys.stderr, flush=True)
            sel = work / f"selected-{n}-{mode}.npy"
            res = _run_wide_worker(mode, path, sel, args)
            entry["modes"][mode] = res
            if "failed" not in res:
                selections[mode] = np.load(sel)
        base = selections.get("stream")
        for mode, chosen in selections.items():
            if base is None or mode == "stream":
                continue
            same = np.array_equal(base, chosen)
            inter = np.intersect1d(base, chosen).size
            union = np.union1d(base, chosen).size
            entry["modes"][mode]["identical_to_stream"] = bool(same)
            entry["modes"][mode]["jaccard_to_stream"] = inter / union if union else 1.0
        if "sampled" in selections and "reference-sampled" in selections:
            a, b = selections["sampled"], selections["reference-sampled"]
            union = np.union1d(a, b).size
            jac = np.intersect1d(a, b).size / union if union else 1.0
            entry["modes"]["sampled"]["jaccard_to_reference_sampled"] = jac
        results.append(entry)
        if not args.keep_files:
            path.unlink()
    return results


def format_wide(results: list[dict], args: argparse.Namespace) -> list[str]:
    out = [
        "",
        f"## Selection from a features parquet at {args.dims} dims (select_from_features)",
        "",
        f"3 segments per episode, 60 primitives, budget {args.budget}, K search 20 candidates in"
        f" [{args.k_range[0]}, {args.k_range[1]}], kmeans {args.kmeans[0]}, threads"
        f" {args.threads}. Peak RSS is the whole selecting process (imports included);"
        " 'features' is the float32 size of all vectors; 'peak - start' leaves out what"
        " the process held before the selection began (interpreter and libraries).",
        "",
        "| episodes | file | mode | wall | PCA fit | eig | project | primitives | other |"
        " peak RSS | RSS / features | peak - start | K | selection vs stream |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for e in results:
        for mode, r in e["modes"].items():
            head = f"| {e['episodes']:,} | {e['file_bytes'] / 1e9:.1f} GB | {mode} |"
            if "skipped" in r or "failed" in r:
                out.append(head + f" {r.get('skipped') or r.get('failed')} |" + " |" * 11)
                continue
            t = r["timings"]
            pca_total = t.get("pca", 0.0)
            fit = t.get("pca.fit", float("nan"))
            eig = t.get("pca.eig", float("nan"))
            proj = t.get("pca.project", float("nan"))
            prim = t.get("primitives", 0.0)
            other = r["wall_s"] - pca_total - prim
            if mode == "stream":
                agree = "-"
            elif r.get("identical_to_stream"):
                agree = "identical"
            else:
                agree = f"Jaccard {r.get('jaccard_to_stream', float('nan')):.3f}"
            if "jaccard_to_reference_sampled" in r:
                agree += f"; Jaccard {r['jaccard_to_reference_sampled']:.3f} to reference-sampled"
            if mode in ("stream", "sampled", "reference-sampled"):
                kind = r["pca"].get("fit_sample")
                agree += (
                    f"; fitted on {r['pca'].get('fit_rows', 0):,} segments"
                    + (f" ({kind})" if kind else "")
                    + ", explained"
                    f" variance {r['pca'].get('explained_variance', float('nan')):.4f}"
                )
            pca_note = (
                "" if "pca.fit" in t else f" ({r['pca'].get('method', '?')} {pca_total:.1f} s)"
            )
            out.append(
                head
                + f" {r['wall_s']:.1f} s | {fit:.1f} s | {eig:.1f} s | {proj:.1f} s{pca_note} |"
                f" {prim:.1f} s | {other:.1f} s | {r['peak_rss'] / 1e9:.2f} GB |"
                f" {r['peak_rss'] / e['feature_bytes']:.2f}x |"
                f" {(r['peak_rss'] - r['rss_start']) / 1e9:.2f} GB | {r['k']} | {agree} |"
            )
    out.append("")
    for e in results:
        made = (
            "file from an earlier run"
            if e.get("reused")
            else f"file written in {e['generate_s']:.0f} s"
        )
        out.append(
            f"{e['episodes']:,} episodes: {made}"
            f" ({e['file_bytes'] / 1e9:.2f} GB on disk,"
            f" {e['feature_bytes'] / 1e9:.2f} GB of float32)"
        )
    return out


def _gb(x: float) -> str:
    return f"{x / 1e9:.2f} GB"


def format_scale(rows: list[dict]) -> list[str]:
    out = ["", "## Whole post-encoding pipeline (library, select_from_arrays)", ""]
    if not rows:
        return out
    r0 = rows[0]
    out.append(
        f"{r0['episodes']:,} episodes x 3 segments x {r0['dim']} dims = {r0['segments']:,} "
        f"segments; feature matrix {_gb(r0['feature_bytes'])} float32; K search 20 candidates "
        f"in [{r0['k_range'][0]}, {r0['k_range'][1]}] on a 10% episode sample; budget 0.5; "
        f"threads={r0['threads']}; numba={'yes' if r0['numba'] else 'no'}"
    )
    out.append("")
    stages = [
        "pca",
        "primitives",
        "primitives.k_search",
        "primitives.final_fit",
        "patterns",
        "allocation",
        "within_bucket",
        "tables",
    ]
    head = f"| {'stage':<22} | " + " | ".join(f"{r['kmeans']:>10}" for r in rows) + " |"
    out += [head, "|" + "-" * 24 + "|" + "|".join("-" * 12 for _ in rows) + "|"]
    for s in stages:
        out.append(
            f"| {s:<22} | "
            + " | ".join(f"{r['timings'].get(s, float('nan')):>9.1f}s" for r in rows)
            + " |"
        )
    out.append(
        f"| {'TOTAL wall':<22} | " + " | ".join(f"{r['wall_s']:>9.1f}s" for r in rows) + " |"
    )
    out.append(
        f"| {'K* / patterns':<22} | "
        + " | ".join(f"{str(r['k']) + ' / ' + str(r['patterns']):>10}" for r in rows)
        + " |"
    )
    out.append(
        f"| {'peak RSS':<22} | " + " | ".join(f"{_gb(r['peak_rss']):>10}" for r in rows) + " |"
    )
    out.append(
        f"| {'peak RSS / features':<22} | "
        + " | ".join(f"{r['peak_rss'] / r['feature_bytes']:>9.2f}x" for r in rows)
        + " |"
    )
    out.append(
        f"| {'RSS before features':<22} | "
        + " | ".join(f"{_gb(r['rss_start']):>10}" for r in rows)
        + " |"
    )
    out.append(
        f"| {'(peak - that) / feat.':<22} | "
        + " | ".join(
            f"{(r['peak_rss'] - r['rss_start']) / r['feature_bytes']:>9.2f}x" for r in rows
        )
        + " |"
    )
    out.append("")
    for r in rows:
        ok_t = r["wall_s"] < 600
        ok_m = r["peak_rss"] < 3 * r["feature_bytes"]
        out.append(
            f"{r['kmeans']}: time target (< 600 s) {'MET' if ok_t else 'NOT MET'}; "
            f"memory target (< 3x features) {'MET' if ok_m else 'NOT MET'} "
            "(peak RSS of the whole process, the feature matrix included)"
        )
    return out


def format_compare(rows: list[dict]) -> list[str]:
    out = ["", "## Side by side with the straightforward reference", ""]
    for r in rows:
        out.append(
            f"{r['episodes']:,} episodes (K-search sample {r['sample_episodes']:,} episodes), "
            f"kmeans={r['kmeans']}, K*={r['k_star']} (library {r['k_fast']}), "
            f"{r['patterns']} patterns, threads={r['threads']}"
        )
        out.append("")
        out.append(f"| {'stage':<26} | {'reference':>10} | {'SIEVE':>10} | {'speed-up':>9} |")
        out.append("|" + "-" * 28 + "|" + "-" * 12 + "|" + "-" * 12 + "|" + "-" * 11 + "|")
        fast = dict(r["fast"])
        fast["allocation"] = r["alloc_fast_same_inputs"]
        fast["within-bucket"] = r["within_fast_same_inputs"]
        for stage in [
            "pca",
            "k-means (search + final)",
            "  of which J, R",
            "patterns",
            "allocation",
            "within-bucket",
        ]:
            a, b = r["ref"].get(stage, 0.0), fast.get(stage, 0.0)
            ratio = f"{a / b:>8.1f}x" if b > 0 else "       - "
            out.append(f"| {stage:<26} | {a:>9.2f}s | {b:>9.2f}s | {ratio} |")
        out.append(
            f"| {'TOTAL wall':<26} | {r['ref_wall']:>9.2f}s | {r['fast_wall']:>9.2f}s | "
            f"{r['ref_wall'] / r['fast_wall']:>8.1f}x |"
        )
        differing = r["ref"]["  of which J, R"] + r["ref"]["allocation"] + r["ref"]["within-bucket"]
        fast_diff = fast["  of which J, R"] + fast["allocation"] + fast["within-bucket"]
        out.append(
            f"| {'stages that differ (J,R + alloc + medoid)':<26} | {differing:>9.2f}s | "
            f"{fast_diff:>9.2f}s | {differing / fast_diff:>8.1f}x |"
        )
        out.append("")
        out.append(
            f"same selection: {r['same_selection']}; same allocation: {r['same_allocation']}; "
            f"same medoids: {r['same_medoids']}; max |J_fast - J_pairwise| = {r['max_abs_dJ']:.1e}"
        )
        out.append(
            f"whole-pipeline target (>= 20x): "
            f"{'MET' if r['ref_wall'] / r['fast_wall'] >= 20 else 'NOT MET'}"
        )
        out.append("")
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--case", choices=["all", "scale", "compare", "alloc", "wide"], default="all")
    p.add_argument("--dims", type=int, default=None, help="wide case: feature width (3072)")
    p.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        default=None,
        help="wide case: episode counts (default 10000 50000)",
    )
    p.add_argument(
        "--reference-src",
        type=Path,
        default=None,
        help="wide case: an older checkout's src/ to compare against (e.g. 0.1)",
    )
    p.add_argument("--work-dir", type=Path, default=None, help="wide case: where files go")
    p.add_argument(
        "--modes",
        nargs="+",
        choices=["stream", "memory", "reference", "sampled", "reference-sampled"],
        default=None,
        help="wide case: which modes to run (default: all that apply)",
    )
    p.add_argument("--keep-files", action="store_true", help="wide case: keep the parquets")
    p.add_argument(
        "--reuse-files",
        action="store_true",
        help="wide case: select from the parquets an earlier --keep-files run left in --work-dir",
    )
    p.add_argument(
        "--mode",
        choices=["stream", "memory", "reference", "sampled", "reference-sampled"],
        help=argparse.SUPPRESS,
    )
    p.add_argument(
        "--pca-fit-fraction",
        type=float,
        default=0.1,
        help="wide case, mode sampled: fit the PCA axes on this share of the segments",
    )
    p.add_argument("--features", type=Path, help=argparse.SUPPRESS)
    p.add_argument("--selection-out", type=Path, help=argparse.SUPPRESS)
    p.add_argument("--patterns", type=int, default=1000, help="alloc case: unique patterns")
    p.add_argument("--alloc-budget", type=int, default=1_000_000, help="alloc case: budget")
    p.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="episodes (default: 1,000,000 for scale, 100,000 for compare)",
    )
    p.add_argument(
        "--kmeans",
        nargs="+",
        default=["sklearn", "faiss"],
        choices=["sklearn", "faiss"],
        help="backends to run (default both)",
    )
    p.add_argument(
        "--compare-kmeans",
        nargs="+",
        default=["faiss"],
        choices=["sklearn", "faiss"],
        help="backends for the side-by-side case (default faiss)",
    )
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--budget", type=float, default=0.5)
    p.add_argument(
        "--k-range", type=lambda s: tuple(int(v) for v in s.split(":")), default=(2, 200)
    )
    p.add_argument("--quick", action="store_true", help="small sizes (20K / 10K episodes)")
    p.add_argument("--out", type=Path, default=None, help="also write the table here")
    p.add_argument(
        "--worker", choices=["scale", "compare", "alloc", "wide"], help=argparse.SUPPRESS
    )
    args = p.parse_args(argv)
    if args.dims is not None and args.case == "all":
        args.case = "wide"  # --dims 3072 alone runs the wide case

    if args.worker:
        args.kmeans = args.kmeans[0]
        fn = {
            "scale": worker_scale,
            "compare": worker_compare,
            "alloc": worker_alloc,
            "wide": worker_wide,
        }[args.worker]
        print(json.dumps(fn(args)))
        return 0

    lines = [
        "# bench_pipeline.py: post-encoding SIEVE pipeline on synthetic clustered features",
        f"# command: python benchmarks/bench_pipeline.py {' '.join(argv or sys.argv[1:])}",
        f"# machine: {os.cpu_count()} cores, shared with other jobs (timings are noisy)",
    ]
    if args.case in ("all", "scale"):
        n = args.episodes or (20_000 if args.quick else 1_000_000)
        rows = []
        for backend in args.kmeans:
            print(f"scale: {n:,} episodes, {backend} ...", file=sys.stderr, flush=True)
            rows.append(_run_worker("scale", args, episodes=n, kmeans=backend))
        lines += format_scale(rows)
    if args.case in ("all", "compare"):
        n = (
            args.episodes
            if args.case == "compare" and args.episodes
            else (10_000 if args.quick else 100_000)
        )
        rows = []
        for backend in args.compare_kmeans:
            print(f"compare: {n:,} episodes, {backend} ...", file=sys.stderr, flush=True)
            rows.append(_run_worker("compare", args, episodes=n, kmeans=backend))
        lines += format_compare(rows)
    if args.case == "wide":
        args.dims = args.dims or 3072
        args.sizes = args.sizes or [10_000, 50_000]
        if args.kmeans == ["sklearn", "faiss"]:
            args.kmeans = ["faiss"]  # the command: --kmeans faiss
        results = run_wide(args)
        lines += format_wide(results, args)
        if args.out is not None:
            raw = args.out.with_suffix(".json")
            raw.write_text(json.dumps(results, indent=1, default=str))
    if args.case in ("all", "alloc"):
        print(f"alloc: budget {args.alloc_budget:,} ...", file=sys.stderr, flush=True)
        lines += format_alloc([_run_worker("alloc", args)])
    emit(lines, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

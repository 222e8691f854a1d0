"""Run the Meta-World selection benchmark end to end, with every stage cached.

Stages (each writes under the output directory and is skipped when its result exists):

1. ``pool/``        the demonstration pool (LeRobot v3.0) and its hidden quality labels;
2. ``selections/``  one ``sieve select`` run per (method, budget, selection seed);
3. ``policies/``    one behaviour-cloning policy per selection and training seed;
4. ``evals/``       held-out success per policy and task;
5. ``results.md``, ``results.json``, ``composition.md`` and plots.

Only this module reads the hidden quality labels, and only to report what each method kept.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from collections import Counter, defaultdict
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sieve.bench.config import BenchConfig
from sieve.bench.policy import BCPolicy, DemoArrays, PolicyCacheError, train_bc_policy
from sieve.bench.tables import (
    SummaryRow,
    format_markdown,
    format_paired,
    noise_floor,
    paired_differences,
    summarise,
)
from sieve.errors import SieveError
from sieve.io.atomic import write_text_atomic

__all__ = ["BenchResult", "build_pool", "pool_path", "run_benchmark", "task_rollouts"]

logger = logging.getLogger(__name__)

Progress = Callable[[str], None]

STATE_KEY = "observation.state"
ACTION_KEY = "action"


@dataclass
class BenchResult:
    out_dir: Path
    summary: list[SummaryRow]
    composition: dict[str, dict[str, float]]
    table_markdown: str
    wall_seconds: float


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:12]


def _write_json(path: Path, obj: Any) -> None:
    write_text_atomic(path, json.dumps(obj, indent=2, sort_keys=True))


# --------------------------------------------------------------------------- pool


def pool_path(config: BenchConfig, out_dir: Path) -> Path:
    """Where the benchmark keeps the pool of ``config`` under ``out_dir`` (a digest of the
    pool's settings: the same settings, the same pool)."""
    from sieve.sim.annotations import TaskTextStyle
    from sieve.sim.quality import QualityMix

    pool_cfg = asdict(config.pool)
    text = TaskTextStyle(
        config.pool.task_text, config.pool.empty_task_fraction, seed=config.pool.seed
    )
    if text.is_clean:  # pools written before these options keep their cache key
        pool_cfg.pop("task_text")
        pool_cfg.pop("empty_task_fraction")
    if config.pool.release_steps == QualityMix.release_steps:  # and those of the default release
        pool_cfg.pop("release_steps")
    return out_dir / "pool" / f"metaworld-{_digest(pool_cfg)}"


def build_pool(config: BenchConfig, out_dir: Path, say: Progress) -> Path:
    """The pool of ``config`` under ``out_dir``: reused where it is there, else generated."""
    from sieve.sim.annotations import TaskTextStyle
    from sieve.sim.generate import generate_metaworld_dataset
    from sieve.sim.quality import QualityMix

    text = TaskTextStyle(
        config.pool.task_text, config.pool.empty_task_fraction, seed=config.pool.seed
    )
    root = pool_path(config, out_dir)
    if (root / "meta" / "info.json").is_file():
        say(f"pool: reusing {root}")
        return root
    say(
        f"pool: generating {config.pool.num_episodes} demonstrations"
        f" over {len(config.pool.tasks)} tasks"
    )
    root.parent.mkdir(parents=True, exist_ok=True)
    mix = QualityMix(
        fractions=dict(config.pool.mix),
        noise_sigma=config.pool.noise_sigma,
        release_steps=config.pool.release_steps,
    )
    generate_metaworld_dataset(
        root,
        tasks=list(config.pool.tasks),
        episodes_per_task=dict(config.pool.episodes_per_task),
        mix=mix,
        seed=config.pool.seed,
        image_size=config.pool.image_size,
        max_steps=config.pool.max_steps,
        workers=min(2, os.cpu_count() or 1),
        annotate=None if text.is_clean else text.text,
    )
    return root


@dataclass
class _PoolData:
    episode_indices: np.ndarray
    task_names: list[str]
    task_of_episode: dict[int, int]
    states: dict[int, np.ndarray]
    actions: dict[int, np.ndarray]
    labels: dict[int, str]


def _load_pool(root: Path, tasks: tuple[str, ...]) -> _PoolData:
    from sieve.io.dispatch import open_dataset
    from sieve.sim.generate import load_labels
    from sieve.sim.metaworld_env import task_text

    reader = open_dataset(root)
    # The policy's task input is the true task: the dataset's own text where it is the
    # clean instruction, else (messy annotations, sieve.sim.annotations) the hidden label's.
    # The labels are otherwise read only to report what each subset holds.
    task_of_text = {task_text(t): i for i, t in enumerate(tasks)}
    task_of_name = {t: i for i, t in enumerate(tasks)}
    labels_table = load_labels(root)
    true_task = {
        int(e): str(t)
        for e, t in zip(
            labels_table.column("episode_index").to_pylist(),
            labels_table.column("task").to_pylist(),
            strict=True,
        )
    }
    labels = {
        int(e): str(q)
        for e, q in zip(
            labels_table.column("episode_index").to_pylist(),
            labels_table.column("quality").to_pylist(),
            strict=True,
        )
    }
    states, actions, task_of = {}, {}, {}
    for ep, data in reader.iter_episodes(columns=[STATE_KEY, ACTION_KEY]):
        states[ep] = np.asarray(data[STATE_KEY], np.float32)
        actions[ep] = np.asarray(data[ACTION_KEY], np.float32)
        text = reader.episode_task(ep)
        if text in task_of_text:
            task_of[ep] = task_of_text[text]
        elif true_task.get(ep) in task_of_name:
            task_of[ep] = task_of_name[true_task[ep]]
        else:
            raise SieveError(
                f"episode {ep} of the pool has task {text!r}, which is none of the"
                f" benchmark's tasks {list(tasks)}: regenerate the pool (delete {root})"
            )
    return _PoolData(reader.episode_indices, list(tasks), task_of, states, actions, labels)


def _demos(pool: _PoolData, episodes: list[int]) -> DemoArrays:
    return DemoArrays(
        states=np.concatenate([pool.states[e] for e in episodes]),
        task_ids=np.concatenate(
            [np.full(len(pool.states[e]), pool.task_of_episode[e]) for e in episodes]
        ),
        actions=np.concatenate([pool.actions[e] for e in episodes]),
        num_tasks=len(pool.task_names),
    )


# --------------------------------------------------------------------------- selection


def _select(
    config: BenchConfig, pool_root: Path, method: str, budget: float, seed: int, out_dir: Path
) -> list[int]:
    from sieve._version import __version__
    from sieve.methods.select import select
    from sieve.methods.sieve_method import VARIANTS
    from sieve.pipeline.variants import METHODS

    options = dict(config.selection.options.get(method, {}))
    if method in VARIANTS:
        # The recorded tables were measured with the paper's k-means; the default ("auto")
        # would switch to faiss wherever it is installed.
        options.setdefault("kmeans", "sklearn")
        options["encoder"] = config.selection.encoder
    # The cache key of 0.3's first runs (made from CLI flags) where no option is set, so
    # that their cached selections stay valid.
    flags = ["--kmeans", "sklearn"] if method in VARIANTS else []
    extra = {k: v for k, v in options.items() if k not in ("kmeans", "encoder")}
    what: list[Any] = [config.selection.encoder, flags, __version__]
    if method in VARIANTS:  # a SIEVE variant's options are part of what it selects
        what.append(VARIANTS[method])
    if extra or options.get("kmeans", "sklearn") != "sklearn":
        what.append(sorted(options.items()))
    key = _digest(what)
    run_dir = out_dir / "selections" / f"{method}-b{budget:g}-s{seed}-{key}"
    sel_file = run_dir / "selection.json"
    if not sel_file.is_file():
        # a preset's name (sieve-plus-cross, ...): the paper's method with the preset's
        # options, as `sieve select --preset NAME` runs it
        preset = method in VARIANTS and method not in METHODS
        selection = select(
            pool_root,
            budget,
            method="sieve" if preset else method,
            seed=seed,
            options={**VARIANTS[method], **options}
            if preset
            else (options if method in VARIANTS else options or None),
        )
        selection.write(run_dir)
        if not sel_file.is_file():
            raise SieveError(f"selection {method} wrote no {sel_file}")
    return [int(e) for e in json.loads(sel_file.read_text())["selected_episodes"]]


# --------------------------------------------------------------------------- evaluation


def task_rollouts(
    policy: BCPolicy, task: str, task_id: int, config: BenchConfig
) -> tuple[int, list[np.ndarray]]:
    """Roll ``policy`` out on ``task``'s held-out layouts; returns the number of successes
    and each roll-out's last observation (a roll-out stops at its first success)."""
    from sieve.sim.metaworld_env import make_env

    ev = config.evaluation
    wins, last = 0, []
    # One env per task; each held-out layout is a reset with its own seed.
    with make_env(task, seed=ev.seed, max_path_length=ev.max_steps + 1) as env:
        for i in range(ev.rollouts_per_task):
            obs, _ = env.reset(seed=ev.seed + i)
            for _ in range(ev.max_steps):
                obs, _, terminated, truncated, info = env.step(policy.act(obs, task_id))
                if info.get("success", 0) > 0.5:
                    wins += 1
                    break
                if terminated or truncated:
                    break
            last.append(obs)
    return wins, last


def _evaluate(policy: BCPolicy, config: BenchConfig) -> dict[str, float]:
    results = {}
    for task_id, task in enumerate(config.pool.tasks):
        wins, _ = task_rollouts(policy, task, task_id, config)
        results[task] = wins / config.evaluation.rollouts_per_task
    return results


# --------------------------------------------------------------------------- driver


def _oracle(pool: _PoolData, budget: float, seed: int) -> list[int]:
    """Reference row: the hidden labels' clean episodes first (seeded order), then the rest.

    No selection method can see the labels; this row says what a perfect quality filter
    of the same size would give, nothing more (it is not an upper bound: it ignores
    coverage).
    """
    from sieve.pipeline.run import resolve_budget

    rng = np.random.default_rng(seed)
    eps = np.asarray(pool.episode_indices, dtype=np.int64)
    clean = np.array([pool.labels.get(int(e)) == "clean" for e in eps])
    order = np.concatenate([rng.permutation(eps[clean]), rng.permutation(eps[~clean])])
    n = resolve_budget(budget, len(eps))
    return sorted(int(e) for e in order[:n])


@dataclass
class _Job:
    method: str
    budget: float
    selection_seed: int
    training_seed: int
    episodes: list[int]
    eval_file: Path
    policy_file: Path


def _train_and_evaluate(job: _Job, demos: DemoArrays, config: BenchConfig) -> dict[str, float]:
    """One policy: train (or load) it and roll it out; the result is cached in eval_file."""
    import torch

    torch.set_num_threads(1)
    policy = None
    if job.policy_file.is_file():
        try:
            policy = BCPolicy.load(job.policy_file)
        except PolicyCacheError as exc:
            logger.warning("%s; retraining it", exc)
    if policy is None:
        policy = train_bc_policy(
            demos,
            steps=config.training.steps_for(job.budget),
            batch_size=config.training.batch_size,
            lr=config.training.lr,
            hidden=config.training.hidden,
            weight_decay=config.training.weight_decay,
            seed=job.training_seed,
            lr_schedule=config.training.lr_schedule,
        )
        policy.save(job.policy_file)
    success = _evaluate(policy, config)
    _write_json(job.eval_file, success)
    return success


def _worker(args: tuple[_Job, DemoArrays, BenchConfig]) -> dict[str, float]:
    os.environ.setdefault("MUJOCO_GL", "egl")
    return _train_and_evaluate(*args)


def run_benchmark(
    config: BenchConfig, out_dir: Path, *, progress: Progress | None = None
) -> BenchResult:
    """Run (or resume) the whole benchmark and write its tables and plots into ``out_dir``.

    Every method trains with the same training seeds and is evaluated on the same held-out
    layouts, so methods are compared *paired*: the tables give, besides each method's
    success, the mean difference to ``random`` (same selection and training seed) and to
    ``full`` (same training seed) with 95% intervals. Policies are trained and evaluated in
    ``evaluation.workers`` processes; results do not depend on their number.
    """
    import torch

    torch.set_num_threads(1)
    say: Progress = progress or (lambda msg: logger.info(msg))
    t0 = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    _write_json(out_dir / "config.json", config.to_dict())
    pool, choose, pool_key = _setup_pool(config, out_dir, say)
    for sub in ("policies", "evals"):
        (out_dir / sub).mkdir(exist_ok=True)

    plan = _plan_jobs(config, pool, choose, pool_key, out_dir, say)
    jobs = plan.jobs
    results, todo = _cached_results(jobs, config)
    reused = len(results)
    say(f"policies: {len(todo)} to train and evaluate, {reused} cached")
    workers = _train_all(jobs, todo, results, pool, config, say)

    rows: list[dict[str, Any]] = [
        dict(
            method=job.method,
            budget=job.budget,
            task=task,
            success=value,
            selection_seed=job.selection_seed,
            training_seed=job.training_seed,
        )
        for i, job in enumerate(jobs)
        for task, value in results[i].items()
    ]
    total = len(jobs)
    summary = summarise(rows)
    table = format_markdown(summary, config.pool.tasks)
    paired = paired_differences(rows)
    comp_frac = {
        label: {q: c / sum(counter.values()) for q, c in sorted(counter.items())}
        for label, counter in plan.composition.items()
    }
    wall = time.perf_counter() - t0
    timing = (
        f"{wall:.0f} s ({total - reused} of {total} policies trained and evaluated,"
        f" {reused} reused from the cache; {workers} worker process(es))"
    )
    _write_results(
        out_dir,
        config,
        summary,
        table,
        rows,
        comp_frac,
        plan.composition,
        plan.per_task,
        wall,
        timing,
        paired,
    )
    from sieve.bench.plots import plot_results

    plot_results(out_dir, summary, config.pool.tasks)
    return BenchResult(out_dir, summary, comp_frac, table + "\n\n" + format_paired(paired), wall)


@dataclass
class _Plan:
    """Every (method, budget, selection seed, training seed) to run, with what each
    method's selections hold (quality labels and tasks, per method label)."""

    jobs: list[_Job]
    composition: dict[str, Counter[str]]
    per_task: dict[str, Counter[str]]


Chooser = Callable[[str, float, int], list[int]]


def _setup_pool(
    config: BenchConfig, out_dir: Path, say: Progress
) -> tuple[_PoolData, Chooser, str]:
    """The pool (one dataset, or the union of ``[[pool.sources]]``), how a method's episodes
    are chosen from it, and the pool's name in the policies' cache keys."""
    if not config.pool.sources:
        pool_root = build_pool(config, out_dir, say)

        def choose(method: str, budget: float, seed: int) -> list[int]:
            return _select(config, pool_root, method, budget, seed, out_dir)

        return _load_pool(pool_root, config.pool.tasks), choose, pool_root.name
    from sieve._version import __version__
    from sieve.bench.sources import build_sources, load_union, source_selection

    roots = build_sources(config, out_dir, say, _digest)
    pool, offsets, sizes = load_union(config, roots, _load_pool)
    pool_key = _digest([r.name for r in roots])
    select_key = _digest([pool_key, config.selection.encoder, __version__])

    def choose_source(method: str, budget: float, seed: int) -> list[int]:
        run_dir = out_dir / "selections" / f"{method}-b{budget:g}-s{seed}-{select_key}"
        return source_selection(method, budget, seed, config, roots, offsets, sizes, run_dir)

    return pool, choose_source, pool_key


def _plan_jobs(
    config: BenchConfig,
    pool: _PoolData,
    choose: Chooser,
    pool_key: str,
    out_dir: Path,
    say: Progress,
) -> _Plan:
    """Select every method's episodes (cached) and name each policy by what it learns from."""
    train_key = _digest(asdict(config.training))
    # the number of worker processes does not change a result: not part of the cache key
    evaluation = {k: v for k, v in asdict(config.evaluation).items() if k != "workers"}
    eval_key = _digest([evaluation, list(config.pool.tasks)])
    plan = _Plan([], defaultdict(Counter), defaultdict(Counter))
    runs = [
        (m, b)
        for m in config.selection.methods
        for b in ([1.0] if m == "full" else config.selection.budgets)
    ]
    for method, budget in runs:
        label = f"{method}@{budget:g}"
        # "full" has nothing to draw: its repetitions are the training seeds alone.
        sel_seeds = (
            config.repeats.selection_seeds[:1]
            if method == "full"
            else config.repeats.selection_seeds
        )
        for sel_seed in sel_seeds:
            if method == "full":
                episodes = [int(e) for e in pool.episode_indices]
            elif method == "oracle":
                episodes = _oracle(pool, budget, sel_seed)
            else:
                say(f"select: {label} seed {sel_seed}")
                episodes = choose(method, budget, sel_seed)
            plan.composition[label].update(pool.labels.get(e, "unknown") for e in episodes)
            plan.per_task[label].update(pool.task_names[pool.task_of_episode[e]] for e in episodes)
            for train_seed in config.repeats.training_seeds:
                # Keyed by what the policy learns from: the episodes of this pool (its
                # directory name is a digest of the pool's config) and the recipe; not
                # by how --out was spelled, so a relative or absolute --out reuses it.
                tag = (
                    f"{method}-b{budget:g}-s{sel_seed}-t{train_seed}-"
                    f"{_digest([episodes, pool_key, train_key])}"
                )
                plan.jobs.append(
                    _Job(
                        method,
                        budget,
                        sel_seed,
                        train_seed,
                        episodes,
                        out_dir / "evals" / f"{tag}-{eval_key}.json",
                        out_dir / "policies" / f"{tag}.pt",
                    )
                )
    return plan


def _cached_results(
    jobs: list[_Job], config: BenchConfig
) -> tuple[dict[int, dict[str, float]], list[int]]:
    """The evaluations already on disk, and the jobs still to run."""
    results: dict[int, dict[str, float]] = {}
    todo = []
    for i, job in enumerate(jobs):
        if job.eval_file.is_file():
            cached = json.loads(job.eval_file.read_text())
            results[i] = {task: cached[task] for task in config.pool.tasks}
        else:
            todo.append(i)
    return results, todo


def _train_all(
    jobs: list[_Job],
    todo: list[int],
    results: dict[int, dict[str, float]],
    pool: _PoolData,
    config: BenchConfig,
    say: Progress,
) -> int:
    """Train and evaluate the jobs of ``todo`` into ``results``; returns the worker count."""
    demos_of: dict[int, DemoArrays] = {}

    def report(i: int, done: int) -> None:
        job = jobs[i]
        say(
            f"[{done}/{len(todo)}] {job.method}@{job.budget:g} sel-seed {job.selection_seed}"
            f" train-seed {job.training_seed}: {len(job.episodes)} episodes, mean success"
            f" {np.mean(list(results[i].values())):.2f}"
        )

    def demos(i: int) -> DemoArrays:
        key = id(jobs[i].episodes)
        if key not in demos_of:
            demos_of.clear()  # one subset's arrays at a time
            demos_of[key] = _demos(pool, jobs[i].episodes)
        return demos_of[key]

    workers = min(config.evaluation.workers, max(1, len(todo)))
    if workers <= 1:
        for done, i in enumerate(todo, start=1):
            results[i] = _train_and_evaluate(jobs[i], demos(i), config)
            report(i, done)
        return workers
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as executor:
        futures = {executor.submit(_worker, (jobs[i], demos(i), config)): i for i in todo}
        for done, future in enumerate(as_completed(futures), start=1):
            i = futures[future]
            results[i] = future.result()
            report(i, done)
    return workers


def _write_results(
    out_dir: Path,
    config: BenchConfig,
    summary: list[SummaryRow],
    table: str,
    rows: list[dict[str, Any]],
    comp_frac: dict[str, dict[str, float]],
    composition: dict[str, Counter[str]],
    per_task: dict[str, Counter[str]],
    wall: float,
    timing: str,
    paired: list[dict[str, Any]],
) -> None:
    floor = noise_floor(rows)
    _write_json(
        out_dir / "results.json",
        {
            "config": config.name,
            "summary": [asdict(r) for r in summary],
            "rows": rows,
            "composition": comp_frac,
            "episodes_per_task": {k: dict(v) for k, v in per_task.items()},
            "paired": paired,
            "noise_floor": floor,
            "wall_seconds": wall,
            "wall_time": timing,
        },
    )
    labels = sorted({q for c in composition.values() for q in c})
    comp_lines = [
        "| subset | episodes (mean over selection seeds) | " + " | ".join(labels) + " |",
        "|---|---|" + "---|" * len(labels),
    ]

    def n_sel(label: str) -> int:
        return 1 if label.startswith("full@") else len(config.repeats.selection_seeds)

    for label, counter in composition.items():
        n_ep = sum(counter.values()) / n_sel(label)
        comp_lines.append(
            f"| {label} | {n_ep:.1f} | "
            + " | ".join(f"{comp_frac[label].get(q, 0.0):.2f}" for q in labels)
            + " |"
        )
    tasks = list(config.pool.tasks)
    comp_lines += [
        "",
        "| subset | " + " | ".join(f"{t} episodes" for t in tasks) + " |",
        "|---|" + "---|" * len(tasks),
    ]
    for label, counter in per_task.items():
        comp_lines.append(
            f"| {label} | "
            + " | ".join(f"{counter.get(t, 0) / n_sel(label):.1f}" for t in tasks)
            + " |"
        )
    (out_dir / "composition.md").write_text(
        "Hidden quality labels (fractions) and tasks (mean episode counts over selection"
        " seeds) of the selected subsets\n\n" + "\n".join(comp_lines) + "\n"
    )
    (out_dir / "results.md").write_text(
        f"# Meta-World selection benchmark: {config.name}\n\n"
        "Success rate on held-out layouts, mean ± 95% interval over repetitions"
        f" (selection seeds {list(config.repeats.selection_seeds)} x training seeds"
        f" {list(config.repeats.training_seeds)}).\n\n"
        + table
        + "\n\nPaired differences (same selection and training seeds; `full`: same training"
        " seed), mean ± 95% interval; `oracle` reads the hidden labels and is a reference,"
        " not a method.\n\n"
        + format_paired(paired)
        + f"\n\nNoise floor: the same subset trained with two training seeds differs by"
        f" {floor['mean_abs_seed_difference']:.3f} in average success on average (largest"
        f" {floor['max_abs_seed_difference']:.3f}, over {floor['subsets']} subsets); a rerun"
        " with the same seeds reproduces every number exactly (training and roll-outs are"
        " seeded).\n" + f"\n\nWall time of this run: {timing}\n\n" + "\n".join(comp_lines) + "\n"
    )

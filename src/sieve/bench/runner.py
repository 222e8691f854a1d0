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
from sieve.bench.policy import BCPolicy, DemoArrays, train_bc_policy
from sieve.bench.tables import SummaryRow, format_markdown, summarise
from sieve.errors import SieveError

__all__ = ["BenchResult", "run_benchmark"]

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
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True))
    os.replace(tmp, path)


# --------------------------------------------------------------------------- pool


def _build_pool(config: BenchConfig, out_dir: Path, say: Progress) -> Path:
    from sieve.sim.generate import generate_metaworld_dataset
    from sieve.sim.quality import QualityMix

    pool_cfg = asdict(config.pool)
    root = out_dir / "pool" / f"metaworld-{_digest(pool_cfg)}"
    if (root / "meta" / "info.json").is_file():
        say(f"pool: reusing {root}")
        return root
    say(
        f"pool: generating {config.pool.num_episodes} demonstrations"
        f" over {len(config.pool.tasks)} tasks"
    )
    root.parent.mkdir(parents=True, exist_ok=True)
    mix = QualityMix(fractions=dict(config.pool.mix), noise_sigma=config.pool.noise_sigma)
    generate_metaworld_dataset(
        root,
        tasks=list(config.pool.tasks),
        episodes_per_task=dict(config.pool.episodes_per_task),
        mix=mix,
        seed=config.pool.seed,
        image_size=config.pool.image_size,
        max_steps=config.pool.max_steps,
        workers=min(2, os.cpu_count() or 1),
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
    from sieve.lerobot.reader import open_dataset
    from sieve.sim.generate import load_labels
    from sieve.sim.metaworld_env import task_text

    reader = open_dataset(root)
    # The policy's task input comes from the dataset's own task text; the hidden labels
    # are read only to report what each subset holds.
    task_of_text = {task_text(t): i for i, t in enumerate(tasks)}
    labels_table = load_labels(root)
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
        if text not in task_of_text:
            raise SieveError(
                f"episode {ep} of the pool has task {text!r}, which is none of the"
                f" benchmark's tasks {list(tasks)}: regenerate the pool (delete {root})"
            )
        task_of[ep] = task_of_text[text]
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

    extra = list(config.selection.extra_args.get(method, ()))
    key = _digest([config.selection.encoder, extra, __version__])
    run_dir = out_dir / "selections" / f"{method}-b{budget:g}-s{seed}-{key}"
    sel_file = run_dir / "selection.json"
    if not sel_file.is_file():
        from sieve.cli import main as sieve_main

        args = [
            "select",
            str(pool_root),
            "--method",
            method,
            "--budget",
            f"{budget:g}",
            "--seed",
            str(seed),
            "--out",
            str(run_dir),
            "--encoder",
            config.selection.encoder,
            *extra,
        ]
        code = sieve_main(args)
        if code != 0 or not sel_file.is_file():
            raise SieveError(f"sieve {' '.join(args)} failed with exit code {code}")
    return [int(e) for e in json.loads(sel_file.read_text())["selected_episodes"]]


# --------------------------------------------------------------------------- evaluation


def _evaluate(policy: BCPolicy, config: BenchConfig) -> dict[str, float]:
    from sieve.sim.metaworld_env import make_env

    results = {}
    ev = config.evaluation
    for task_id, task in enumerate(config.pool.tasks):
        wins = 0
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
        results[task] = wins / ev.rollouts_per_task
    return results


# --------------------------------------------------------------------------- driver


def run_benchmark(
    config: BenchConfig, out_dir: Path, *, progress: Progress | None = None
) -> BenchResult:
    """Run (or resume) the whole benchmark and write its tables and plots into ``out_dir``."""
    import torch

    torch.set_num_threads(1)
    say: Progress = progress or (lambda msg: logger.info(msg))
    t0 = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    _write_json(out_dir / "config.json", config.to_dict())
    pool_root = _build_pool(config, out_dir, say)
    pool = _load_pool(pool_root, config.pool.tasks)
    train_key = _digest(asdict(config.training))
    eval_key = _digest([asdict(config.evaluation), list(config.pool.tasks)])
    for sub in ("policies", "evals"):
        (out_dir / sub).mkdir(exist_ok=True)

    rows: list[dict[str, Any]] = []
    composition: dict[str, Counter[str]] = defaultdict(Counter)
    per_task: dict[str, Counter[str]] = defaultdict(Counter)
    plan = [
        (m, b)
        for m in config.selection.methods
        for b in ([1.0] if m == "full" else config.selection.budgets)
    ]
    n_sel, n_train = len(config.repeats.selection_seeds), len(config.repeats.training_seeds)
    total = sum((1 if m == "full" else n_sel) * n_train for m, _ in plan)
    done = 0
    reused = 0  # evaluations read from the cache instead of trained and run
    for method, budget in plan:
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
            else:
                episodes = _select(config, pool_root, method, budget, sel_seed, out_dir)
            composition[label].update(pool.labels.get(e, "unknown") for e in episodes)
            per_task[label].update(pool.task_names[pool.task_of_episode[e]] for e in episodes)
            demos = _demos(pool, episodes)
            for train_seed in config.repeats.training_seeds:
                done += 1
                # Keyed by what the policy learns from: the episodes and the recipe.
                tag = (
                    f"{method}-b{budget:g}-s{sel_seed}-t{train_seed}-"
                    f"{_digest([episodes, str(pool_root), train_key])}"
                )
                eval_file = out_dir / "evals" / f"{tag}-{eval_key}.json"
                if eval_file.is_file():
                    reused += 1
                    cached = json.loads(eval_file.read_text())
                    success = {task: cached[task] for task in config.pool.tasks}
                else:
                    policy_file = out_dir / "policies" / f"{tag}.pt"
                    if policy_file.is_file():
                        policy = BCPolicy.load(policy_file)
                    else:
                        policy = train_bc_policy(
                            demos,
                            steps=config.training.steps_for(budget),
                            batch_size=config.training.batch_size,
                            lr=config.training.lr,
                            hidden=config.training.hidden,
                            weight_decay=config.training.weight_decay,
                            seed=train_seed,
                        )
                        policy.save(policy_file)
                    success = _evaluate(policy, config)
                    _write_json(eval_file, success)
                say(
                    f"[{done}/{total}] {label} sel-seed {sel_seed} train-seed {train_seed}:"
                    f" {len(episodes)} episodes, mean success {np.mean(list(success.values())):.2f}"
                )
                for task, value in success.items():
                    rows.append(
                        dict(
                            method=method,
                            budget=budget,
                            task=task,
                            success=value,
                            selection_seed=sel_seed,
                            training_seed=train_seed,
                        )
                    )
    summary = summarise(rows)
    table = format_markdown(summary, config.pool.tasks)
    comp_frac = {
        label: {q: c / sum(counter.values()) for q, c in sorted(counter.items())}
        for label, counter in composition.items()
    }
    wall = time.perf_counter() - t0
    timing = (
        f"{wall:.0f} s ({total - reused} of {total} policies trained and evaluated,"
        f" {reused} reused from the cache)"
    )
    _write_results(
        out_dir, config, summary, table, rows, comp_frac, composition, per_task, wall, timing
    )
    from sieve.bench.plots import plot_results

    plot_results(out_dir, summary, config.pool.tasks)
    return BenchResult(out_dir, summary, comp_frac, table, wall)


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
) -> None:
    _write_json(
        out_dir / "results.json",
        {
            "config": config.name,
            "summary": [asdict(r) for r in summary],
            "rows": rows,
            "composition": comp_frac,
            "episodes_per_task": {k: dict(v) for k, v in per_task.items()},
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
        + f"\n\nWall time of this run: {timing}\n\n"
        + "\n".join(comp_lines)
        + "\n"
    )

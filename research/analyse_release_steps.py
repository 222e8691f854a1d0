"""Why door-open-v3 gets worse with more demonstrations: the recorded release after success.

Every benchmark demonstration goes on for ``[pool] release_steps`` scripted steps after its
first success (open the gripper, lift away), and the behaviour-cloning policy learns those
steps too. This script trains the benchmark's policy on one task's demonstrations alone,
``n`` of them at a time, twice per subset: on the demonstrations as recorded and on the same
demonstrations cut at their first success. It prints the task's success on the held-out
layouts for each. On ``imbalanced``'s door-open the policy trained on the recorded
demonstrations lets go of the handle short of the success line, and more often the more
demonstrations it has (docs/benchmark.md, "Why `imbalanced` is a tie").

    python research/analyse_release_steps.py --config imbalanced --task door-open-v3 \\
        --counts 6 12 23 45 --training-seeds 0 1 --out WORK/release

The pool is generated under ``--out`` (or reused from there: the benchmark's own cache,
so an earlier ``sieve bench metaworld --out DIR`` run's pool is found). An analysis of the
instrument, not a selection protocol: no selection method is involved.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from sieve.bench import runner
from sieve.bench.config import load_bench_config
from sieve.bench.policy import train_bc_policy
from sieve.sim.generate import load_labels


def _success_rate(policy, task: str, task_id: int, config) -> tuple[float, float]:
    """Success on the held-out layouts, and the mean last x of the task object (obs[4])."""
    wins, last = runner.task_rollouts(policy, task, task_id, config)
    return wins / config.evaluation.rollouts_per_task, float(np.mean([o[4] for o in last]))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="imbalanced")
    ap.add_argument("--task", default="door-open-v3")
    ap.add_argument("--counts", type=int, nargs="+", default=[6, 12, 23, 45])
    ap.add_argument("--training-seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--subset-seed", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True, help="benchmark folder (pool cache)")
    args = ap.parse_args(argv)

    config = load_bench_config(args.config)
    root = runner.build_pool(config, args.out, print)
    pool = runner._load_pool(root, config.pool.tasks)
    success_step = {
        int(e): int(s)
        for e, s in zip(
            load_labels(root).column("episode_index").to_pylist(),
            load_labels(root).column("success_step").to_pylist(),
            strict=True,
        )
    }
    task_id = config.pool.tasks.index(args.task)
    episodes = [e for e in map(int, pool.episode_indices) if pool.task_of_episode[e] == task_id]
    rng = np.random.default_rng(args.subset_seed)
    steps = config.training.steps
    print(f"{args.task}: {len(episodes)} demonstrations; {steps} training steps, cosine")
    print()
    print(
        "| demonstrations | training seed | success, as recorded | success, cut at first"
        " success | frames after success | last x, recorded / cut |"
    )
    print("|---|---|---|---|---|---|")
    rows: dict[str, list[float]] = {"recorded": [], "cut": []}
    for n in args.counts:
        subset = sorted(int(e) for e in rng.choice(episodes, min(n, len(episodes)), replace=False))
        recorded = runner._demos(pool, subset)
        # the same demonstrations, each ending with the step that reached success
        end = {e: success_step[e] + 1 if success_step[e] >= 0 else None for e in subset}
        cut_pool = runner._PoolData(
            pool.episode_indices,
            pool.task_names,
            pool.task_of_episode,
            {e: pool.states[e][: end[e]] for e in subset},
            {e: pool.actions[e][: end[e]] for e in subset},
            pool.labels,
        )
        cut = runner._demos(cut_pool, subset)
        after = len(recorded.states) - len(cut.states)
        for seed in args.training_seeds:
            out = []
            for demos in (recorded, cut):
                policy = train_bc_policy(
                    demos,
                    steps=steps,
                    batch_size=config.training.batch_size,
                    lr=config.training.lr,
                    hidden=config.training.hidden,
                    seed=seed,
                    lr_schedule=config.training.lr_schedule,
                )
                out.append(_success_rate(policy, args.task, task_id, config))
            rows["recorded"].append(out[0][0])
            rows["cut"].append(out[1][0])
            print(
                f"| {n} | {seed} | {out[0][0]:.2f} | {out[1][0]:.2f} |"
                f" {after} of {len(recorded.states)} | {out[0][1]:.3f} / {out[1][1]:.3f} |",
                flush=True,
            )
    print()
    print(
        f"mean over rows: as recorded {np.mean(rows['recorded']):.3f},"
        f" cut at first success {np.mean(rows['cut']):.3f}"
    )


if __name__ == "__main__":
    main()

"""Pools made of several sources (``[[pool.sources]]``) in ``sieve bench metaworld``.

Each source is its own LeRobot dataset, generated with its own tasks, counts, quality mix
and recording conventions (:class:`sieve.sim.recording.Recording`: gripper sign, state
and action scale, frame rate). The selection reads each source as it is stored, with that
source's own options (a mixture run, ``sieve select --mixture``: each source its
``gripper_invert``); the policy trains on the union mapped back to Meta-World's
convention. Episodes of the union are numbered source after source (global id = the
source's offset + its episode index).

The methods of such a pool (paired, as every method of the benchmark):

- ``full``: every episode of the union; ``oracle``: the hidden labels' clean episodes
  first over the union (a reference, not a method);
- ``random``: a uniform draw over the union;
- ``random-per-source``: the same budget split equally over the sources (a source with
  fewer episodes than its part gives the rest to the others), uniform inside each;
- ``sieve-plus-per-source``: ``sieve-plus`` on each source with its proportional count
  (``--dataset-split proportional``, byte-identical to separate runs per source);
- ``sieve-plus-exposure``: ``sieve-plus`` over the mixture with ``--dataset-split
  exposure`` (the budget moves across sources by the exposure objective).
"""

from __future__ import annotations

import argparse
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from sieve.bench.config import SOURCE_METHODS, BenchConfig, SourceConfig
from sieve.errors import ConfigError, SieveError
from sieve.io.atomic import write_text_atomic

__all__ = ["SOURCE_METHODS", "build_sources", "load_union", "source_selection"]

_MIXTURE_SPLITS = {"sieve-plus-per-source": "proportional", "sieve-plus-exposure": "exposure"}


def _source_key(config: BenchConfig, source: SourceConfig, digest: Callable[[Any], str]) -> str:
    shared = {k: getattr(config.pool, k) for k in ("max_steps", "image_size", "noise_sigma")}
    shared["release_steps"] = config.pool.release_steps
    return f"{source.name}-{digest([asdict(source), shared])}"


def build_sources(
    config: BenchConfig, out_dir: Path, say: Callable[[str], None], digest: Callable[[Any], str]
) -> list[Path]:
    """Generate (or reuse) every source's dataset under ``out_dir/pool``."""
    from sieve.sim.generate import generate_metaworld_dataset
    from sieve.sim.quality import QualityMix

    roots = []
    for source in config.pool.sources:
        root = out_dir / "pool" / _source_key(config, source, digest)
        roots.append(root)
        if (root / "meta" / "info.json").is_file():
            say(f"pool: reusing source {source.name} at {root}")
            continue
        say(
            f"pool: generating source {source.name}: {source.num_episodes} demonstrations over"
            f" {len(source.tasks)} tasks ({source.recording})"
        )
        root.parent.mkdir(parents=True, exist_ok=True)
        mix = QualityMix(
            fractions=dict(source.mix),
            noise_sigma=config.pool.noise_sigma,
            release_steps=config.pool.release_steps,
        )
        generate_metaworld_dataset(
            root,
            tasks=list(source.tasks),
            episodes_per_task=dict(source.episodes_per_task),
            mix=mix,
            seed=source.seed,
            image_size=config.pool.image_size,
            max_steps=config.pool.max_steps,
            workers=min(2, os.cpu_count() or 1),
            recording=source.recording,
        )
    return roots


def load_union(
    config: BenchConfig, roots: Sequence[Path], load_one: Callable[[Path, tuple[str, ...]], Any]
) -> tuple[Any, list[int], list[int]]:
    """The union of the sources as one pool (``load_one``: the runner's single-pool
    loader), every episode mapped back to Meta-World's convention; each source's offset in
    the global numbering, and its episode count."""
    tasks = list(config.pool.tasks)
    offsets, sizes, states, actions, task_of, labels, episodes = [], [], {}, {}, {}, {}, []
    first = None
    offset = 0
    for source, root in zip(config.pool.sources, roots, strict=True):
        pool = load_one(root, source.tasks)
        first = first if first is not None else pool
        offsets.append(offset)
        for ep in (int(e) for e in pool.episode_indices):
            g = offset + ep
            states[g], actions[g] = source.recording.canonical(pool.states[ep], pool.actions[ep])
            task_of[g] = tasks.index(source.tasks[pool.task_of_episode[ep]])
            labels[g] = pool.labels.get(ep, "unknown")
            episodes.append(g)
        if sorted(int(e) for e in pool.episode_indices) != list(range(len(pool.episode_indices))):
            raise SieveError(f"source {source.name} at {root}: episodes are not 0..n-1")
        sizes.append(len(pool.episode_indices))
        offset += sizes[-1]
    if first is None:
        raise ConfigError("[[pool.sources]] must list at least one source")
    union = replace(
        first,
        episode_indices=np.asarray(episodes, dtype=np.int64),
        task_names=tasks,
        task_of_episode=task_of,
        states=states,
        actions=actions,
        labels=labels,
    )
    return union, offsets, sizes


def _equal_counts(sizes: Sequence[int], total: int) -> list[int]:
    """``total`` split as equally as the sizes allow (earlier sources take a remainder)."""
    counts = [0] * len(sizes)
    left = total
    while left > 0:
        open_ = [i for i, n in enumerate(sizes) if counts[i] < n]
        if not open_:
            break
        share, extra = divmod(left, len(open_))
        for rank, i in enumerate(open_):
            take = min(sizes[i] - counts[i], share + (1 if rank < extra else 0))
            counts[i] += take
            left -= take
    return counts


def _mix_toml(config: BenchConfig, roots: Sequence[Path]) -> str:
    lines = []
    for source, root in zip(config.pool.sources, roots, strict=True):
        lines += [
            "[[datasets]]",
            f"source = {json.dumps(str(root.resolve()))}",
            f"name = {json.dumps(source.name)}",
            'gripper = "action[3]"',
            f"gripper_invert = {'true' if source.gripper_invert else 'false'}",
            "",
        ]
    return "\n".join(lines)


def _mixture_run(
    config: BenchConfig, roots: Sequence[Path], split: str, count: int, seed: int, out: Path
) -> dict[str, Any]:
    """``sieve select --mixture`` of the sources with ``count`` episodes; its mixture.json."""
    from sieve.cli import select_cmd

    toml = out.parent / f"{out.name}.mix.toml"
    toml.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(toml, _mix_toml(config, roots))
    parser = argparse.ArgumentParser(prog="sieve")
    select_cmd.register(parser.add_subparsers(dest="command"))
    argv = ["select", "--mixture", str(toml), "--budget", str(count), "--out", str(out),
            "--method", "sieve-plus", "--seed", str(seed), "--kmeans", "sklearn",
            "--encoder", config.selection.encoder, "--dataset-split", split,
            "--no-progress"]  # fmt: skip
    args = parser.parse_args(argv)
    code = args.func(args)
    if code != 0:
        raise SieveError(f"the mixture selection {out} failed ({code})")
    doc: dict[str, Any] = json.loads((out / "mixture.json").read_text(encoding="utf-8"))
    return doc


def source_selection(
    method: str,
    budget: float,
    seed: int,
    config: BenchConfig,
    roots: Sequence[Path],
    offsets: Sequence[int],
    sizes: Sequence[int],
    run_dir: Path,
) -> list[int]:
    """The global episode ids ``method`` keeps at ``budget`` (``random``, or one of
    :data:`SOURCE_METHODS`); the mixture runs are cached in ``run_dir``."""
    from sieve.pipeline.config import resolve_budget

    count = resolve_budget(budget, sum(sizes))
    rng = np.random.default_rng(seed)
    if method == "random":
        union = np.concatenate([np.arange(n) + o for n, o in zip(sizes, offsets, strict=True)])
        return sorted(int(e) for e in rng.permutation(union)[:count])
    if method == "random-per-source":
        picked: list[int] = []
        for n, o, k in zip(sizes, offsets, _equal_counts(sizes, count), strict=True):
            picked += [int(o + e) for e in rng.permutation(n)[:k]]
        return sorted(picked)
    if method not in _MIXTURE_SPLITS:
        raise ConfigError(
            f"method {method!r} is not one for a pool of several sources; use full, oracle,"
            f" random or {', '.join(SOURCE_METHODS)}"
        )
    if not (run_dir / "mixture.json").is_file():
        _mixture_run(config, roots, _MIXTURE_SPLITS[method], count, seed, run_dir)
    doc = json.loads((run_dir / "mixture.json").read_text(encoding="utf-8"))
    names = [s.name for s in config.pool.sources]
    rows = {r["name"]: r for r in doc["datasets"]}
    return sorted(
        int(offsets[i] + e) for i, name in enumerate(names) for e in rows[name]["selected_episodes"]
    )

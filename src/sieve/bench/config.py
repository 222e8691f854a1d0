"""Configuration of the Meta-World selection benchmark (``sieve bench metaworld``).

A benchmark config is a TOML file with one table per stage::

    [pool]       # the demonstration pool the methods select from
    [selection]  # methods and budgets
    [training]   # the behaviour-cloning recipe
    [evaluation] # held-out rollouts in the simulator
    [repeats]    # selection seeds x training seeds

The built-in configs (``BUILTIN_CONFIGS``, in ``sieve/configs/``) are ``quick`` (the CI
smoke), ``standard``, and the scenario suite ``polluted``, ``imbalanced``, ``mixed``,
``holdout``, ``degraded``, ``annotations`` (+ ``annotations-clean``, its pool with clean
task text), ``skewed``, ``longtail``, ``imbalanced-no-release`` (``imbalanced``'s pool
without the scripted release after success), ``tail``, ``steep`` and ``breakoff``; any
other name is read as a TOML path.
"""

from __future__ import annotations

import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from typing import Any

from sieve.errors import ConfigError

__all__ = [
    "BenchConfig",
    "EvalConfig",
    "PoolConfig",
    "RepeatConfig",
    "SelectionSpec",
    "TrainConfig",
    "load_bench_config",
]

BUILTIN_CONFIGS = (
    "quick",
    "standard",
    "polluted",
    "imbalanced",
    "mixed",
    "holdout",
    "degraded",
    "annotations",
    "annotations-clean",
    "skewed",
    "longtail",
    "imbalanced-no-release",
    "tail",
    "steep",
    "breakoff",
)


@dataclass(frozen=True)
class PoolConfig:
    tasks: tuple[str, ...]
    """Meta-World task names (v3), e.g. "pick-place-v3"."""
    episodes_per_task: dict[str, int]
    """Demonstrations generated per task (imbalance allowed)."""
    mix: dict[str, float]
    """Fraction of each quality label (clean, noisy, slow, hesitant, near-duplicate, ...)."""
    seed: int = 0
    """Seed of the pool (layouts and corruptions)."""
    max_steps: int = 300
    """Episode length cap of the scripted expert."""
    image_size: int = 64
    """Camera resolution of the recorded video (SIEVE's proprio encoder does not need it)."""
    noise_sigma: float = 0.3
    """Gaussian action-noise standard deviation of "noisy" episodes."""
    task_text: str = "clean"
    """How the task strings are written: "clean" (one per task), "paraphrase" or
    "per-episode" (a string of its own for almost every episode, as BridgeData's
    conversion has); the policy always gets the true task (sieve.sim.annotations)."""
    empty_task_fraction: float = 0.0
    """Fraction of episodes whose task string is empty."""
    release_steps: int = 15
    """Scripted steps recorded after the first success: open the gripper, then lift away
    (0: a demonstration ends at its first success). The policy learns these steps too; on
    door-open they teach it to let go a little before the door is open far enough
    (docs/benchmark.md, "Why `imbalanced` is a tie")."""

    def __post_init__(self) -> None:
        if not self.tasks:
            raise ConfigError("pool.tasks must name at least one Meta-World task")
        missing = [t for t in self.tasks if t not in self.episodes_per_task]
        if missing:
            raise ConfigError(f"pool.episodes_per_task has no count for {missing}")
        bad = {t: n for t, n in self.episodes_per_task.items() if int(n) < 1}
        if bad:
            raise ConfigError(f"pool.episodes_per_task must be >= 1, got {bad}")
        from sieve.sim.annotations import TaskTextStyle

        TaskTextStyle(self.task_text, self.empty_task_fraction)  # checks both
        if not 0 <= int(self.release_steps) <= 1000:
            raise ConfigError(f"pool.release_steps must be in [0, 1000], got {self.release_steps}")
        total = sum(self.mix.values())
        if not self.mix or any(v < 0 for v in self.mix.values()) or abs(total - 1.0) > 1e-6:
            raise ConfigError(f"pool.mix fractions must be >= 0 and sum to 1, got {self.mix}")

    @property
    def num_episodes(self) -> int:
        return sum(self.episodes_per_task[t] for t in self.tasks)


@dataclass(frozen=True)
class SelectionSpec:
    methods: tuple[str, ...]
    """`sieve select --method` names, plus "full" (train on every episode) and "oracle" (a
    reference no method can be: clean episodes first by the hidden labels, same budget)."""
    budgets: tuple[float, ...]
    """Fractions of the pool in (0, 1]."""
    encoder: str = "proprio"
    """Segment encoder SIEVE uses on the pool."""
    options: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Options per method, as ``sieve.select(options=...)`` takes them: SelectConfig fields
    for a SIEVE variant (e.g. ``{"sieve": {"k": 8}}``), ``--method-opt`` keys for a
    baseline."""
    ablations: tuple[str, ...] = ()
    """Methods run only with `sieve bench metaworld --ablations` (each part of a method
    alone): the scenario suite stays within its time budget without them."""

    def __post_init__(self) -> None:
        if not self.methods:
            raise ConfigError("selection.methods must list at least one method")
        both = sorted(set(self.methods) & set(self.ablations))
        if both:
            raise ConfigError(f"selection.ablations repeats methods already listed: {both}")
        bad = [b for b in self.budgets if not 0 < b <= 1]
        if bad:
            raise ConfigError(f"selection.budgets must be fractions in (0, 1], got {bad}")

    def with_ablations(self) -> SelectionSpec:
        """The same spec with the ablations appended to the methods."""
        return replace(self, methods=(*self.methods, *self.ablations), ablations=())


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 2000
    """Gradient steps when training on the full pool."""
    schedule: str = "fixed"
    """"fixed": every subset trains `steps`; "proportional": steps x budget (the paper's
    50% data, 50% steps); "equal": same as fixed, kept as an explicit name."""
    batch_size: int = 256
    lr: float = 1e-3
    hidden: tuple[int, ...] = (256, 256)
    weight_decay: float = 0.0
    lr_schedule: str = "constant"
    """"constant", or "cosine" (decay to 0 over the run: measured to cut the spread between
    training seeds of one subset; the scenario configs use it)."""

    def __post_init__(self) -> None:
        if self.schedule not in ("fixed", "proportional", "equal"):
            raise ConfigError(
                f"training.schedule must be fixed, proportional or equal, got {self.schedule!r}"
            )
        if self.lr_schedule not in ("constant", "cosine"):
            raise ConfigError(
                f"training.lr_schedule must be constant or cosine, got {self.lr_schedule!r}"
            )
        if self.steps < 1 or self.batch_size < 1 or self.lr <= 0:
            raise ConfigError("training.steps, batch_size must be >= 1 and lr > 0")

    def steps_for(self, budget: float) -> int:
        if self.schedule == "proportional":
            return max(1, round(self.steps * budget))
        return self.steps


@dataclass(frozen=True)
class EvalConfig:
    rollouts_per_task: int = 10
    """Held-out layouts per task (each one roll-out)."""
    max_steps: int = 300
    seed: int = 10_000
    """Held-out layout seeds start here (disjoint from pool seeds)."""
    workers: int = 2
    """Processes that train and evaluate policies side by side (results do not depend on it)."""

    def __post_init__(self) -> None:
        if self.rollouts_per_task < 1 or self.max_steps < 1:
            raise ConfigError("evaluation.rollouts_per_task and max_steps must be >= 1")
        if self.workers < 1:
            raise ConfigError("evaluation.workers must be >= 1")


@dataclass(frozen=True)
class RepeatConfig:
    selection_seeds: tuple[int, ...] = (0,)
    training_seeds: tuple[int, ...] = (0,)

    def __post_init__(self) -> None:
        if not self.selection_seeds or not self.training_seeds:
            raise ConfigError("repeats.selection_seeds and training_seeds must be non-empty")


@dataclass(frozen=True)
class BenchConfig:
    name: str
    pool: PoolConfig
    selection: SelectionSpec
    training: TrainConfig
    evaluation: EvalConfig
    repeats: RepeatConfig

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _build(cls: type, table: dict[str, Any], section: str) -> Any:
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(table) - known)
    if unknown:
        raise ConfigError(f"[{section}] has unknown keys {unknown}; known: {sorted(known)}")
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()}
    return cls(**values)


def load_bench_config(name_or_path: str | Path) -> BenchConfig:
    """Load a built-in config by name ("quick", "standard") or a TOML file by path."""
    text: str
    if str(name_or_path) in BUILTIN_CONFIGS:
        name = str(name_or_path)
        text = resources.files("sieve.configs").joinpath(f"bench_{name}.toml").read_text()
    else:
        path = Path(name_or_path)
        if not path.is_file():
            raise ConfigError(
                f"benchmark config {str(path)!r} not found; give a TOML path or one of"
                f" {', '.join(BUILTIN_CONFIGS)}"
            )
        name, text = path.stem, path.read_text()
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"benchmark config {name!r} is not valid TOML: {exc}") from exc
    for section in ("pool", "selection"):
        if section not in raw:
            raise ConfigError(f"benchmark config {name!r} needs a [{section}] table")
    pool = dict(raw["pool"])
    per_task = pool.get("episodes_per_task")
    tasks = tuple(pool.get("tasks", ()))
    if isinstance(per_task, int):
        pool["episodes_per_task"] = {t: per_task for t in tasks}
    selection = dict(raw["selection"])
    if "options" in selection:
        selection["options"] = {k: dict(v) for k, v in selection["options"].items()}
    return BenchConfig(
        name=str(raw.get("name", name)),
        pool=_build(PoolConfig, pool, "pool"),
        selection=_build(SelectionSpec, selection, "selection"),
        training=_build(TrainConfig, raw.get("training", {}), "training"),
        evaluation=_build(EvalConfig, raw.get("evaluation", {}), "evaluation"),
        repeats=_build(RepeatConfig, raw.get("repeats", {}), "repeats"),
    )

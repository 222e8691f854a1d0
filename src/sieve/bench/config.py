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
without the scripted release after success), ``tail``, ``steep`` and ``breakoff``; and
the pools made of several sources (``[[pool.sources]]``, :mod:`sieve.bench.sources`):
``mixture-redundant``, ``mixture-lowquality``, ``mixture-disjoint`` and the blind
``mixture-blind``. Any other name is read as a TOML path.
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
    "mixture-redundant",
    "mixture-lowquality",
    "mixture-disjoint",
    "mixture-blind",
)

#: The methods of a pool made of several sources (besides full, oracle and random; see
#: sieve.bench.sources).
SOURCE_METHODS = ("random-per-source", "sieve-plus-per-source", "sieve-plus-exposure")


@dataclass(frozen=True)
class SourceConfig:
    """One source of a pool made of several datasets (``[[pool.sources]]``): its own size,
    tasks, quality mix and recording conventions (:class:`sieve.sim.recording.Recording`).
    The pool's ``max_steps``, ``image_size``, ``noise_sigma`` and ``release_steps`` apply to
    every source."""

    name: str
    tasks: tuple[str, ...]
    episodes_per_task: dict[str, int]
    mix: dict[str, float]
    seed: int = 0
    gripper_invert: bool = False
    state_scale: float = 1.0
    action_scale: float = 1.0
    fps: int = 80

    def __post_init__(self) -> None:
        from sieve.io.names import bad_component

        if not self.name or bad_component(self.name) is not None:
            raise ConfigError(
                f"pool.sources: name {self.name!r} must be a plain folder name (letters,"
                " digits, '-', '_', '.')"
            )
        _check_counts(self.tasks, self.episodes_per_task, self.mix, f"source {self.name}")
        _ = self.recording  # checks the conventions

    @property
    def recording(self) -> Any:
        from sieve.sim.recording import Recording

        return Recording(
            gripper_invert=bool(self.gripper_invert),
            state_scale=float(self.state_scale),
            action_scale=float(self.action_scale),
            fps=int(self.fps),
        )

    @property
    def num_episodes(self) -> int:
        return sum(self.episodes_per_task[t] for t in self.tasks)


def _check_counts(
    tasks: tuple[str, ...], per_task: dict[str, int], mix: dict[str, float], where: str
) -> None:
    if not tasks:
        raise ConfigError(f"{where}: tasks must name at least one Meta-World task")
    missing = [t for t in tasks if t not in per_task]
    if missing:
        raise ConfigError(f"{where}: episodes_per_task has no count for {missing}")
    bad = {t: n for t, n in per_task.items() if int(n) < 1}
    if bad:
        raise ConfigError(f"{where}: episodes_per_task must be >= 1, got {bad}")
    total = sum(mix.values())
    if not mix or any(v < 0 for v in mix.values()) or abs(total - 1.0) > 1e-6:
        raise ConfigError(f"{where}: mix fractions must be >= 0 and sum to 1, got {mix}")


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
    sources: tuple[SourceConfig, ...] = ()
    """A pool made of several datasets (``[[pool.sources]]``); then ``tasks``,
    ``episodes_per_task`` and ``mix`` are the union's (filled in by the loader)."""

    def __post_init__(self) -> None:
        _check_counts(self.tasks, self.episodes_per_task, self.mix, "pool")
        names = [s.name for s in self.sources]
        if len(set(names)) != len(names):
            raise ConfigError(f"pool.sources: names must differ, got {names}")
        from sieve.sim.annotations import TaskTextStyle

        TaskTextStyle(self.task_text, self.empty_task_fraction)  # checks both
        if not 0 <= int(self.release_steps) <= 1000:
            raise ConfigError(f"pool.release_steps must be in [0, 1000], got {self.release_steps}")
        if self.sources and (self.task_text != "clean" or self.empty_task_fraction):
            raise ConfigError("pool.sources: messy task text is for a single-source pool")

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
    if "sources" in pool:
        pool = _union_of_sources(pool)
    per_task = pool.get("episodes_per_task")
    tasks = tuple(pool.get("tasks", ()))
    if isinstance(per_task, int):
        pool["episodes_per_task"] = {t: per_task for t in tasks}
    selection = dict(raw["selection"])
    if "options" in selection:
        selection["options"] = {k: dict(v) for k, v in selection["options"].items()}
    config = BenchConfig(
        name=str(raw.get("name", name)),
        pool=_build(PoolConfig, pool, "pool"),
        selection=_build(SelectionSpec, selection, "selection"),
        training=_build(TrainConfig, raw.get("training", {}), "training"),
        evaluation=_build(EvalConfig, raw.get("evaluation", {}), "evaluation"),
        repeats=_build(RepeatConfig, raw.get("repeats", {}), "repeats"),
    )
    if config.pool.sources:
        every = {*config.selection.methods, *config.selection.ablations}
        other = sorted(every - {"full", "oracle", "random", *SOURCE_METHODS})
        if other:
            raise ConfigError(
                f"benchmark config {name!r}: a pool of several sources runs full, oracle,"
                f" random and {', '.join(SOURCE_METHODS)}, not {other}"
            )
        if config.selection.options:
            raise ConfigError("[selection.options] is for a single-source pool")
    return config


_SOURCE_KEYS = {f.name for f in fields(SourceConfig)}


def _union_of_sources(pool: dict[str, Any]) -> dict[str, Any]:
    """``[[pool.sources]]``: each source checked, and the pool's tasks, counts and mix made
    the union's (tasks in first-seen order; the mix weighted by the sources' sizes)."""
    given = sorted({"tasks", "episodes_per_task", "mix"} & set(pool))
    if given:
        raise ConfigError(
            f"[pool] with sources gives {given} per source ([[pool.sources]]), not for the pool"
        )
    raw = pool.pop("sources")
    if not isinstance(raw, list) or not raw:
        raise ConfigError("[[pool.sources]] must list at least one source table")
    sources = []
    for i, table in enumerate(raw):
        unknown = sorted(set(table) - _SOURCE_KEYS)
        if unknown:
            raise ConfigError(
                f"[[pool.sources]] #{i + 1} has unknown keys {unknown}; known:"
                f" {sorted(_SOURCE_KEYS)}"
            )
        values: dict[str, Any] = {
            k: tuple(v) if isinstance(v, list) else v for k, v in table.items()
        }
        values.setdefault("name", f"source-{i + 1}")
        if isinstance(values.get("episodes_per_task"), int):
            count = values["episodes_per_task"]
            values["episodes_per_task"] = {t: count for t in values.get("tasks", ())}
        values["mix"] = dict(values.get("mix", {}))
        sources.append(SourceConfig(**values))
    tasks = list(dict.fromkeys(t for s in sources for t in s.tasks))
    counts = {t: sum(s.episodes_per_task.get(t, 0) for s in sources if t in s.tasks)
              for t in tasks}  # fmt: skip
    total = sum(s.num_episodes for s in sources)
    mix: dict[str, float] = {}
    for s in sources:
        for label, share in s.mix.items():
            mix[label] = mix.get(label, 0.0) + share * s.num_episodes / total
    return {**pool, "tasks": tasks, "episodes_per_task": counts, "mix": mix,
            "sources": tuple(sources)}  # fmt: skip

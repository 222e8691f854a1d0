"""Generate a Meta-World demonstration dataset (LeRobot v3.0) with a controlled quality mix.

Every episode is the scripted expert of its task, changed by the corruption of its hidden
quality label (:mod:`sieve.sim.quality`), on a random layout. Recorded per frame:
``observation.state`` (the 39-d observation), ``action`` (the executed, clipped 4-d action;
``action[3]`` is the gripper effort, +1 closes) and one camera,
``observation.images.main``; the task's instruction is the episode's task text.

The hidden labels go into ``meta/sieve_labels.parquet`` inside the dataset (written in the
same atomic rename as the dataset). It is not a LeRobot file: no reader, encoder or
selector in SIEVE opens it, and ``sieve export`` does not copy it. Only evaluation code
(the benchmark) reads it, through :func:`load_labels`. Columns:

``episode_index`` int64, ``task`` (Meta-World name), ``task_text``, ``quality`` (label),
``success`` bool (solved at any step), ``success_step`` int64 (-1 if never), ``length``
int64, ``ended_by`` ("release", "success", "corruption", "max_steps"), ``layout_seed``
int64, ``source_episode`` int64 (the copied episode of a near-duplicate, else -1),
``corruption`` (JSON of the corruption's parameters), ``episode_seed`` (JSON list: the
seed-sequence entropy of the episode).

Seeding is parallel-safe: episode ``i`` of task ``t`` is a pure function of
``(seed, t, i)`` and of the label list of ``t``, which depends on ``(seed, t,
episodes of t)`` only, so generating tasks or episodes in any order or on any machine
gives identical data.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import zlib
from collections.abc import Callable, Generator, Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from contextlib import closing
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sieve.errors import ConfigError, DatasetFormatError
from sieve.sim.metaworld_env import (
    ACTION_NAMES,
    DEFAULT_CAMERA,
    OBS_DIM,
    STATE_NAMES,
    TASKS,
    Rollout,
    expert_policy,
    make_env,
    rollout,
    task_text,
)
from sieve.sim.quality import EpisodePlan, QualityMix, assign_labels
from sieve.sim.recording import Recording

if TYPE_CHECKING:
    from sieve.io.lerobot.writer import LeRobotV3Writer

__all__ = [
    "CAMERA_KEY",
    "LABELS_PATH",
    "EpisodeRecord",
    "generate_metaworld_dataset",
    "labels_path",
    "load_labels",
]

logger = logging.getLogger(__name__)

#: Where the hidden labels live, relative to the dataset root.
LABELS_PATH = "meta/sieve_labels.parquet"
CAMERA_KEY = "observation.images.main"
STATE_KEY = "observation.state"
ACTION_KEY = "action"
ROBOT_TYPE = "sawyer"
#: Meta-World steps at 1 / dt = 80 Hz (frame_skip 5 x 2.5 ms); one frame per step.
FPS = 80
_LABEL_STREAM = 0x51A7  # separates the label-order stream from the per-episode streams
_LAYOUT_TRIES = 8  # candidate layouts per episode when solvable_layouts is on


@dataclass(frozen=True)
class EpisodeRecord:
    """One row of the hidden-label sidecar."""

    episode_index: int
    task: str
    task_text: str
    quality: str
    success: bool
    success_step: int
    length: int
    ended_by: str
    layout_seed: int
    source_episode: int
    corruption: str
    episode_seed: str


def _task_key(task: str) -> int:
    return zlib.crc32(task.encode())


def _episode_seq(seed: int, task: str, i: int) -> np.random.SeedSequence:
    return np.random.SeedSequence([int(seed), _task_key(task), int(i)])


def _layout_seed(seed: int, task: str, i: int, attempt: int = 0) -> int:
    seq = _episode_seq(seed, task, i)
    if attempt:
        seq = np.random.SeedSequence([int(seed), _task_key(task), int(i), int(attempt)])
    return int(seq.generate_state(1, np.uint32)[0] >> 1)


def _solvable_layout(
    env: Any, expert: Any, seed: int, task: str, i: int, max_steps: int, mix: QualityMix
) -> tuple[int, EpisodePlan]:
    """The first of episode i's candidate layouts that the clean expert solves in time."""
    for attempt in range(_LAYOUT_TRIES):
        layout = _layout_seed(seed, task, i, attempt)
        plan = _plan(
            rollout(
                env,
                expert,
                max_steps=max_steps,
                layout_seed=layout,
                release_steps=mix.release_steps,
            )
        )
        if plan.success_step is not None:
            return layout, plan
    logger.warning(
        "%s episode %d: the expert solved none of %d layouts within %d steps; keeping the last",
        task,
        i,
        _LAYOUT_TRIES,
        max_steps,
    )
    return layout, plan


def _plan(ro: Rollout) -> EpisodePlan:
    closed = ro.actions[:, 3] > 0.3
    return EpisodePlan(
        length=ro.length,
        grasp_step=int(np.argmax(closed)) if closed.any() else None,
        success_step=ro.success_step,
    )


def _resolve_counts(
    tasks: Sequence[str], episodes_per_task: int | Mapping[str, int]
) -> dict[str, int]:
    if isinstance(episodes_per_task, Mapping):
        missing = [t for t in tasks if t not in episodes_per_task]
        if missing:
            raise ConfigError(f"episodes_per_task has no count for task(s) {missing}")
        counts = {t: int(episodes_per_task[t]) for t in tasks}
    else:
        counts = {t: int(episodes_per_task) for t in tasks}
    bad = {t: n for t, n in counts.items() if n < 1}
    if bad:
        raise ConfigError(f"episodes_per_task must be >= 1 for every task, got {bad}")
    return counts


def generate_metaworld_dataset(
    out_root: str | Path,
    *,
    tasks: Sequence[str] = TASKS,
    episodes_per_task: int | Mapping[str, int] = 10,
    mix: QualityMix | None = None,
    seed: int = 0,
    image_size: int = 64,
    camera: str = DEFAULT_CAMERA,
    max_steps: int = 400,
    crf: int = 23,
    solvable_layouts: bool = True,
    workers: int = 1,
    overwrite: bool = False,
    progress: Callable[[dict[str, Any]], None] | None = None,
    annotate: Callable[[str, int], str] | None = None,
    recording: Recording | None = None,
) -> Path:
    """Roll out the experts with ``mix`` and write a LeRobot v3.0 dataset at ``out_root``.

    ``episodes_per_task`` is one count for every task or ``{task: count}`` (imbalance).
    With ``solvable_layouts`` (default) every episode gets a layout the clean expert solves
    within ``max_steps`` (up to 8 candidates, tried without rendering), so a failure is
    caused by the episode's corruption, never by an unlucky layout. ``workers`` > 1 rolls
    episodes out in that many processes (identical output: every episode is a pure
    function of its seed).
    ``progress``, if given, is called after every episode with a dict (``episode_index``,
    ``task``, ``quality``, ``length``, ``success``). ``annotate(instruction, episode_index)``,
    if given, writes each episode's task string instead of the clean instruction (messy
    annotations, :mod:`sieve.sim.annotations`); the labels keep the true task. Returns
    ``out_root``; the hidden
    labels are at :func:`labels_path` (``out_root / "meta/sieve_labels.parquet"``).
    ``recording`` stores the episodes with a source's own conventions (gripper sign,
    scales, frame rate: :class:`sieve.sim.recording.Recording`); the labels' lengths and
    success steps stay in simulator steps.
    """
    from sieve.io.lerobot.writer import LeRobotV3Writer

    recording = recording if recording is not None else Recording()

    mix = mix if mix is not None else QualityMix()
    tasks = list(tasks)
    _check_generate_args(tasks, max_steps=max_steps, workers=workers, crf=crf)
    counts = _resolve_counts(tasks, episodes_per_task)
    out_root = Path(out_root)

    features = _dataset_features(image_size)
    jobs, first_of_task = _make_jobs(
        tasks,
        counts,
        mix,
        seed=seed,
        image_size=image_size,
        camera=camera,
        max_steps=max_steps,
        solvable_layouts=solvable_layouts,
    )
    results = _serial_results(jobs) if workers == 1 else _parallel_results(jobs, workers)
    with (
        closing(results),
        LeRobotV3Writer(
            out_root,
            fps=recording.fps,
            features=features,
            robot_type=ROBOT_TYPE,
            crf=crf,
            overwrite=overwrite,
            command="generate",
        ) as writer,
    ):
        records = _write_episodes(
            writer, jobs, results, first_of_task, annotate=annotate, progress=progress,
            recording=recording,
        )  # fmt: skip
        writer.add_meta_file(LABELS_PATH, _labels_bytes(records, mix=mix, seed=seed))
    n_ok = sum(r.success for r in records)
    logger.info(
        "generated %d Meta-World episodes (%d successful) at %s", len(records), n_ok, out_root
    )
    return out_root


def _check_generate_args(tasks: list[str], *, max_steps: int, workers: int, crf: int) -> None:
    """Refuse an empty or repeating task list and out-of-range settings."""
    if not tasks:
        raise ConfigError("tasks must name at least one Meta-World task")
    if len(set(tasks)) != len(tasks):
        raise ConfigError(f"tasks must not repeat, got {tasks}")
    if max_steps < 1:
        raise ConfigError(f"max_steps must be >= 1, got {max_steps}")
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    if not (0 <= crf <= 51):
        raise ConfigError(f"crf must be in [0, 51], got {crf}")


def _dataset_features(image_size: int) -> dict[str, dict[str, Any]]:
    """The LeRobot features of a generated dataset: state, action and one camera."""
    return {
        STATE_KEY: {"dtype": "float32", "shape": [OBS_DIM], "names": list(STATE_NAMES)},
        ACTION_KEY: {"dtype": "float32", "shape": [4], "names": list(ACTION_NAMES)},
        CAMERA_KEY: {
            "dtype": "video",
            "shape": [image_size, image_size, 3],
            "names": ["height", "width", "channels"],
        },
    }


def _make_jobs(
    tasks: list[str],
    counts: dict[str, int],
    mix: QualityMix,
    *,
    seed: int,
    image_size: int,
    camera: str,
    max_steps: int,
    solvable_layouts: bool,
) -> tuple[list[_Job], dict[str, int]]:
    """One job per episode, task by task, and the position of each task's first job.

    Each task's quality labels are drawn from its own seeded stream.
    """
    jobs: list[_Job] = []
    first_of_task: dict[str, int] = {}
    for task in tasks:
        label_rng = np.random.default_rng(
            np.random.SeedSequence([int(seed), _task_key(task), _LABEL_STREAM])
        )
        labels = tuple(assign_labels(mix, counts[task], label_rng))
        first_of_task[task] = len(jobs)
        jobs.extend(
            _Job(
                task,
                i,
                labels,
                int(seed),
                mix,
                int(image_size),
                camera,
                int(max_steps),
                bool(solvable_layouts),
            )
            for i in range(counts[task])
        )
    return jobs, first_of_task


def _write_episodes(
    writer: LeRobotV3Writer,
    jobs: list[_Job],
    results: Iterable[_Result],
    first_of_task: dict[str, int],
    *,
    annotate: Callable[[str, int], str] | None,
    progress: Callable[[dict[str, Any]], None] | None,
    recording: Recording,
) -> list[EpisodeRecord]:
    """Add each job's rolled-out episode to ``writer``; return the hidden-label records."""
    records: list[EpisodeRecord] = []
    for job, res in zip(jobs, results, strict=True):
        ro = res.rollout
        states, actions, frames = recording.record(ro.states, ro.actions, ro.frames)
        if frames is None:
            frames = np.zeros((0, 1, 1, 3), np.uint8)
        ep = writer.add_episode(
            {STATE_KEY: states, ACTION_KEY: actions},
            task=(
                task_text(job.task)
                if annotate is None
                else annotate(task_text(job.task), len(records))
            ),
            videos={CAMERA_KEY: frames},
        )
        rec = _record(job, res, ep, first_of_task[job.task])
        records.append(rec)
        logger.debug(
            "episode %d: %s %s, %d steps, success=%s",
            ep,
            job.task,
            rec.quality,
            rec.length,
            rec.success,
        )
        if progress is not None:
            progress(
                {
                    "episode_index": rec.episode_index,
                    "task": rec.task,
                    "quality": rec.quality,
                    "length": rec.length,
                    "success": rec.success,
                }
            )
    return records


@dataclass(frozen=True)
class _Job:
    """Everything one episode depends on (picklable, for worker processes)."""

    task: str
    i: int
    labels: tuple[str, ...]
    seed: int
    mix: QualityMix
    image_size: int
    camera: str
    max_steps: int
    solvable_layouts: bool


@dataclass
class _Result:
    rollout: Rollout
    label: str
    layout: int
    source: int  # index within the task of the copied episode, or -1
    corruption: str


def _layout_for(env: Any, expert: Any, job: _Job, i: int) -> tuple[int, EpisodePlan | None]:
    if job.solvable_layouts:
        return _solvable_layout(env, expert, job.seed, job.task, i, job.max_steps, job.mix)
    return _layout_seed(job.seed, job.task, i), None


def _run_episode(env: Any, expert: Any, job: _Job) -> _Result:
    """Episode ``job.i`` of ``job.task``: a pure function of the job."""
    label, mix = job.labels[job.i], job.mix
    rng = np.random.default_rng(_episode_seq(job.seed, job.task, job.i))
    source = -1
    if label == "near-duplicate":
        earlier = [j for j in range(job.i) if job.labels[j] != "near-duplicate"]
        clean = [j for j in earlier if job.labels[j] == "clean"]
        source = int(rng.choice(clean or earlier))
        layout, _ = _layout_for(env, expert, job, source)
        plan = None
    else:
        layout, plan = _layout_for(env, expert, job, job.i)
    if plan is None and mix.needs_plan(label):
        plan = _plan(
            rollout(
                env,
                expert,
                max_steps=job.max_steps,
                layout_seed=layout,
                release_steps=mix.release_steps,
            )
        )
    corruption = mix.make_corruption(label, rng, plan)
    ro = rollout(
        env,
        expert,
        max_steps=job.max_steps,
        corruption=corruption,
        rng=rng,
        render=True,
        layout_seed=layout,
        release_steps=mix.release_steps,
    )
    params = corruption.params() if corruption is not None else {}
    return _Result(ro, label, int(layout), source, json.dumps(params, sort_keys=True))


def _open_env(job: _Job) -> Any:
    return make_env(
        job.task,
        seed=job.seed,
        render=True,
        image_size=job.image_size,
        camera=job.camera,
        max_path_length=max(job.max_steps, 500),
    )


# One env per task and settings in each worker process, reused across its jobs.
_WORKER_ENVS: dict[tuple[str, int, str, int], tuple[Any, Any]] = {}


def _worker_run(job: _Job) -> _Result:
    key = (job.task, job.image_size, job.camera, job.max_steps)
    if key not in _WORKER_ENVS:
        _WORKER_ENVS[key] = (_open_env(job), expert_policy(job.task))
    env, expert = _WORKER_ENVS[key]
    return _run_episode(env, expert, job)


def _serial_results(jobs: list[_Job]) -> Generator[_Result, None, None]:
    env: Any = None
    current = None
    try:
        for job in jobs:
            if job.task != current:
                if env is not None:
                    env.close()
                env, expert, current = _open_env(job), expert_policy(job.task), job.task
            yield _run_episode(env, expert, job)
    finally:
        if env is not None:
            env.close()


def _parallel_results(jobs: list[_Job], workers: int) -> Generator[_Result, None, None]:
    # spawn, not fork: a forked child must not inherit an OpenGL context or threads
    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
    try:
        yield from pool.map(_worker_run, jobs)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _record(job: _Job, res: _Result, ep: int, first_of_task: int) -> EpisodeRecord:
    ro = res.rollout
    return EpisodeRecord(
        episode_index=int(ep),
        task=job.task,
        task_text=task_text(job.task),
        quality=res.label,
        success=bool(ro.success),
        success_step=-1 if ro.success_step is None else int(ro.success_step),
        length=ro.length,
        ended_by=ro.ended_by,
        layout_seed=res.layout,
        source_episode=-1 if res.source < 0 else first_of_task + res.source,
        corruption=res.corruption,
        episode_seed=json.dumps([int(job.seed), _task_key(job.task), job.i]),
    )


def _labels_bytes(records: list[EpisodeRecord], *, mix: QualityMix, seed: int) -> bytes:
    cols = {k: [getattr(r, k) for r in records] for k in EpisodeRecord.__dataclass_fields__}
    types = {
        "episode_index": pa.int64(),
        "success": pa.bool_(),
        "success_step": pa.int64(),
        "length": pa.int64(),
        "layout_seed": pa.int64(),
        "source_episode": pa.int64(),
    }
    table = pa.table({k: pa.array(v, type=types.get(k, pa.string())) for k, v in cols.items()})
    meta = {"mix": asdict(mix), "seed": seed, "generator": "sieve.sim.generate"}
    table = table.replace_schema_metadata({b"sieve": json.dumps(meta, default=list).encode()})
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    return bytes(sink.getvalue().to_pybytes())


def labels_path(root: str | Path) -> Path:
    """Path of the hidden-label sidecar of a generated dataset."""
    return Path(root) / LABELS_PATH


def load_labels(root: str | Path) -> pa.Table:
    """The hidden labels of a dataset made by :func:`generate_metaworld_dataset`.

    For evaluation only: selection methods must never read this file.
    """
    path = labels_path(root)
    if not path.is_file():
        raise DatasetFormatError(
            f"{path} not found: {root} was not made by `sieve generate metaworld`"
            " (only generated datasets carry hidden quality labels)"
        )
    return pq.read_table(path)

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
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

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
    overwrite: bool = False,
    progress: Callable[[dict[str, Any]], None] | None = None,
) -> Path:
    """Roll out the experts with ``mix`` and write a LeRobot v3.0 dataset at ``out_root``.

    ``episodes_per_task`` is one count for every task or ``{task: count}`` (imbalance).
    With ``solvable_layouts`` (default) every episode gets a layout the clean expert solves
    within ``max_steps`` (up to 8 candidates, tried without rendering), so a failure is
    caused by the episode's corruption, never by an unlucky layout.
    ``progress``, if given, is called after every episode with a dict (``episode_index``,
    ``task``, ``quality``, ``length``, ``success``). Returns ``out_root``; the hidden
    labels are at :func:`labels_path` (``out_root / "meta/sieve_labels.parquet"``).
    """
    from sieve.lerobot.writer import LeRobotV3Writer

    mix = mix if mix is not None else QualityMix()
    tasks = list(tasks)
    if not tasks:
        raise ConfigError("tasks must name at least one Meta-World task")
    if len(set(tasks)) != len(tasks):
        raise ConfigError(f"tasks must not repeat, got {tasks}")
    if max_steps < 1:
        raise ConfigError(f"max_steps must be >= 1, got {max_steps}")
    if not (0 <= crf <= 51):
        raise ConfigError(f"crf must be in [0, 51], got {crf}")
    counts = _resolve_counts(tasks, episodes_per_task)
    out_root = Path(out_root)

    features = {
        STATE_KEY: {"dtype": "float32", "shape": [OBS_DIM], "names": list(STATE_NAMES)},
        ACTION_KEY: {"dtype": "float32", "shape": [4], "names": list(ACTION_NAMES)},
        CAMERA_KEY: {
            "dtype": "video",
            "shape": [image_size, image_size, 3],
            "names": ["height", "width", "channels"],
        },
    }
    records: list[EpisodeRecord] = []
    with LeRobotV3Writer(
        out_root, fps=FPS, features=features, robot_type=ROBOT_TYPE, crf=crf, overwrite=overwrite
    ) as writer:
        for task in tasks:
            _generate_task(
                writer,
                records,
                task,
                counts[task],
                mix=mix,
                seed=seed,
                image_size=image_size,
                camera=camera,
                max_steps=max_steps,
                solvable_layouts=solvable_layouts,
                progress=progress,
            )
        writer.add_meta_file(LABELS_PATH, _labels_bytes(records, mix=mix, seed=seed))
    n_ok = sum(r.success for r in records)
    logger.info(
        "generated %d Meta-World episodes (%d successful) at %s", len(records), n_ok, out_root
    )
    return out_root


def _generate_task(
    writer: Any,
    records: list[EpisodeRecord],
    task: str,
    n: int,
    *,
    mix: QualityMix,
    seed: int,
    image_size: int,
    camera: str,
    max_steps: int,
    solvable_layouts: bool,
    progress: Callable[[dict[str, Any]], None] | None,
) -> None:
    label_rng = np.random.default_rng(
        np.random.SeedSequence([int(seed), _task_key(task), _LABEL_STREAM])
    )
    labels = assign_labels(mix, n, label_rng)
    expert = expert_policy(task)
    first_of_task = len(records)
    with make_env(
        task,
        seed=seed,
        render=True,
        image_size=image_size,
        camera=camera,
        max_path_length=max(max_steps, 500),
    ) as env:
        if round(1.0 / float(env.raw.dt)) != FPS:
            logger.warning("%s runs at %.3g Hz, recorded as %d fps", task, 1 / env.raw.dt, FPS)
        layouts: list[int] = []
        for i, label in enumerate(labels):
            seq = _episode_seq(seed, task, i)
            rng = np.random.default_rng(seq)
            source = -1
            if label == "near-duplicate":
                earlier = [j for j in range(i) if labels[j] != "near-duplicate"]
                clean = [j for j in earlier if labels[j] == "clean"]
                j = int(rng.choice(clean or earlier))
                layout, plan = layouts[j], None
                source = first_of_task + j
            elif solvable_layouts:
                layout, plan = _solvable_layout(env, expert, seed, task, i, max_steps, mix)
            else:
                layout, plan = _layout_seed(seed, task, i), None
            layouts.append(layout)
            if plan is None and mix.needs_plan(label):
                plan = _plan(
                    rollout(
                        env,
                        expert,
                        max_steps=max_steps,
                        layout_seed=layout,
                        release_steps=mix.release_steps,
                    )
                )
            corruption = mix.make_corruption(label, rng, plan)
            ro = rollout(
                env,
                expert,
                max_steps=max_steps,
                corruption=corruption,
                rng=rng,
                render=True,
                layout_seed=layout,
                release_steps=mix.release_steps,
            )
            frames = ro.frames if ro.frames is not None else np.zeros((0,))
            ep = writer.add_episode(
                {STATE_KEY: ro.states, ACTION_KEY: ro.actions},
                task=task_text(task),
                videos={CAMERA_KEY: frames},
            )
            records.append(
                EpisodeRecord(
                    episode_index=int(ep),
                    task=task,
                    task_text=task_text(task),
                    quality=label,
                    success=bool(ro.success),
                    success_step=-1 if ro.success_step is None else int(ro.success_step),
                    length=ro.length,
                    ended_by=ro.ended_by,
                    layout_seed=int(layout),
                    source_episode=source,
                    corruption=json.dumps(
                        corruption.params() if corruption is not None else {}, sort_keys=True
                    ),
                    episode_seed=json.dumps([int(seed), _task_key(task), i]),
                )
            )
            logger.debug(
                "episode %d: %s %s, %d steps, success=%s", ep, task, label, ro.length, ro.success
            )
            if progress is not None:
                progress(
                    {
                        "episode_index": int(ep),
                        "task": task,
                        "quality": label,
                        "length": ro.length,
                        "success": bool(ro.success),
                    }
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

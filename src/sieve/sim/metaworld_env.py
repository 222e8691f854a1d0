"""Meta-World environments, scripted experts and roll-outs.

A thin layer over Meta-World 3 (``pip install 'sieve-vla[sim]'``) with the choices that
make it usable as a demonstration source, each learned the hard way:

* **Goal-observable envs with a fresh layout per reset.** Meta-World's goal-observable
  classes freeze the random object/goal layout after construction; :func:`make_env`
  unfreezes it and draws every layout from the env's own seeded generator, so
  ``reset(seed=s)`` gives the same layout for the same ``s`` and never touches the global
  ``np.random`` state.
* **Clipped actions.** The scripted experts emit unclipped xyz deltas (up to ~10); the
  simulator clips them to [-1, 1]. :func:`rollout` records the clipped action the
  simulator executed, which is what a policy should learn.
* **Fast offscreen rendering.** Frames come from a private :class:`mujoco.Renderer`
  with shadows, reflections and multisampling off (about 100-160 frames/s at 64-128 px on
  CPU, against 3-9 with the defaults). The corner cameras render upside down, so their
  images are rotated by 180 degrees.
* **Headless OpenGL.** ``MUJOCO_GL`` defaults to ``egl`` when unset (Debian packages
  ``libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1``); ``osmesa`` also works with
  ``libosmesa6``. Close an env that renders (``env.close()`` or ``with``) so the GL
  context is freed before the interpreter shuts down.

The observation is Meta-World's 39-d vector: hand xyz (0:3), gripper opening (3),
object poses (4:18), the previous frame's copy of those 18 values (18:36) and the goal
position (36:39). The action is 4-d: xyz end-effector deltas and gripper effort
(``action[3]``; +1 closes, -1 opens).
"""

from __future__ import annotations

import logging
import os
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from sieve._deps import require
from sieve.errors import ConfigError

__all__ = [
    "ACTION_NAMES",
    "CAMERAS",
    "DEFAULT_CAMERA",
    "OBS_DIM",
    "STATE_NAMES",
    "TASKS",
    "ActionCorruption",
    "MetaWorldEnv",
    "Policy",
    "Rollout",
    "available_tasks",
    "expert_policy",
    "make_env",
    "release_action",
    "rollout",
    "task_text",
]

logger = logging.getLogger(__name__)

OBS_DIM = 39
ACTION_DIM = 4

#: Multi-step grasp -> move -> release tasks whose experts succeed reliably (measured
#: 5/5 over random layouts), used by default by the generator.
TASKS: tuple[str, ...] = (
    "pick-place-v3",
    "assembly-v3",
    "bin-picking-v3",
    "peg-insert-side-v3",
    "stick-pull-v3",
)

#: Camera names of the Meta-World scene.
CAMERAS: tuple[str, ...] = (
    "corner",
    "corner2",
    "corner3",
    "corner4",
    "topview",
    "behindGripper",
    "gripperPOV",
)
DEFAULT_CAMERA = "corner"
_UPSIDE_DOWN = frozenset({"corner", "corner2", "corner3", "corner4"})

#: Names of the 39 state dimensions (Meta-World's observation layout).
STATE_NAMES: list[str] = (
    ["hand_x", "hand_y", "hand_z", "gripper_opening"]
    + [f"obj1_{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
    + [f"obj2_{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
    + [f"prev_{n}" for n in ["hand_x", "hand_y", "hand_z", "gripper_opening"]]
    + [f"prev_obj1_{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
    + [f"prev_obj2_{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
    + ["goal_x", "goal_y", "goal_z"]
)
#: Names of the 4 action dimensions; ``gripper`` is the effort (+1 closes).
ACTION_NAMES: list[str] = ["x", "y", "z", "gripper"]

# One-sentence instructions, LeRobot-style task text.
_TASK_TEXT = {
    "pick-place-v3": "pick up the puck and place it at the goal",
    "assembly-v3": "pick up the ring and put it on the peg",
    "bin-picking-v3": "pick up the cube and place it in the other bin",
    "peg-insert-side-v3": "pick up the peg and insert it into the hole sideways",
    "stick-pull-v3": "grasp the stick and pull the box with it",
    "pick-place-wall-v3": "pick up the puck and place it at the goal behind the wall",
    "pick-out-of-hole-v3": "pick the peg out of the hole",
    "shelf-place-v3": "pick up the puck and place it on the shelf",
    "disassemble-v3": "pick the ring off the peg",
    "hammer-v3": "grasp the hammer and hammer the nail in",
    "basketball-v3": "pick up the ball and dunk it in the basket",
    "coffee-pull-v3": "pull the mug away from the coffee machine",
}


def task_text(task: str) -> str:
    """The instruction stored as the episode's task text (falls back to the task name)."""
    return _TASK_TEXT.get(task, task.removesuffix("-v3").replace("-", " "))


def _ensure_gl() -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")


def available_tasks() -> list[str]:
    """Every Meta-World v3 task that has both a goal-observable env and a scripted expert."""
    _ensure_gl()
    env_dict = require("metaworld.env_dict", extra="sim", purpose="Meta-World environments")
    policies = require("metaworld.policies", extra="sim", purpose="Meta-World scripted experts")
    keys = env_dict.ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE
    names = [k.removesuffix("-goal-observable") for k in keys]
    return sorted(n for n in names if n in policies.ENV_POLICY_MAP)


def _check_task(task: str) -> None:
    known = available_tasks()
    if task not in known:
        raise ConfigError(f"unknown Meta-World task {task!r}; choose one of: {', '.join(known)}")


class Policy(Protocol):
    """Anything that maps a 39-d observation to a 4-d action."""

    def __call__(self, obs: np.ndarray, /) -> np.ndarray: ...


class ActionCorruption(Protocol):
    """Changes the actions of a roll-out (see :mod:`sieve.sim.quality`).

    ``reset`` is called once before the first step. ``__call__`` receives the step index,
    the observation and the (clipped) action the policy proposes, and returns the action
    to execute, or ``None`` to end the episode before this step.
    """

    def reset(self, rng: np.random.Generator) -> None: ...

    def __call__(self, t: int, obs: np.ndarray, action: np.ndarray) -> np.ndarray | None: ...


class MetaWorldEnv:
    """One Meta-World task with a gymnasium-style API and a per-reset random layout.

    ``reset(seed=s)`` lays the scene out from layout seed ``s``; ``reset()`` without a seed
    takes the next layout seed from a stream started at the ``seed`` given to
    :func:`make_env`. ``step`` clips the action to [-1, 1] and returns
    ``(obs, reward, terminated, truncated, info)`` with ``info["success"]`` (0.0 or 1.0).
    """

    def __init__(
        self,
        task: str,
        *,
        seed: int,
        render: bool = False,
        image_size: int = 64,
        camera: str = DEFAULT_CAMERA,
        max_path_length: int = 500,
    ) -> None:
        if image_size < 16 or image_size > 480:
            raise ConfigError(f"image_size must be in [16, 480] pixels, got {image_size}")
        if camera not in CAMERAS:
            raise ConfigError(f"camera must be one of {', '.join(CAMERAS)}, got {camera!r}")
        if max_path_length < 1:
            raise ConfigError(f"max_path_length must be >= 1, got {max_path_length}")
        _check_task(task)
        self._mujoco = require("mujoco", extra="sim", purpose="Meta-World rendering")
        env_dict = require("metaworld.env_dict", extra="sim", purpose="Meta-World environments")
        cls = env_dict.ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{task}-goal-observable"]
        # The constructor seeds (and restores) the global np.random for its first layout.
        self.raw: Any = cls(seed=int(seed) % (2**31))
        self.raw._freeze_rand_vec = False
        self.raw.seeded_rand_vec = True
        self.raw.max_path_length = int(max_path_length)
        self.task = task
        self.image_size = int(image_size)
        self.camera = camera
        self.max_path_length = int(max_path_length)
        self.layout_seed: int | None = None
        self._layouts = np.random.default_rng(np.random.SeedSequence([int(seed) % (2**63), 0x6C61]))
        self._renderer: Any = None
        if render:
            model = self.raw.model
            model.vis.quality.offsamples = 0  # no multisampling
            self._renderer = self._mujoco.Renderer(model, self.image_size, self.image_size)

    # gymnasium-style API -------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Lay out a new scene; returns ``(obs, {"layout_seed": s})``."""
        del options
        layout = int(self._layouts.integers(2**31)) if seed is None else int(seed) % (2**31)
        # Fresh simulator state so the layout alone decides the episode (no history).
        self._mujoco.mj_resetData(self.raw.model, self.raw.data)
        self.raw.seed(layout)
        obs, _ = self.raw.reset()
        self.layout_seed = layout
        return np.asarray(obs, np.float64), {"layout_seed": layout}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.clip(np.asarray(action, np.float64).reshape(ACTION_DIM), -1.0, 1.0)
        obs, reward, terminated, truncated, info = self.raw.step(a)
        return np.asarray(obs, np.float64), float(reward), bool(terminated), bool(truncated), info

    def render(self) -> np.ndarray:
        """The current camera image, uint8 ``(image_size, image_size, 3)``."""
        if self._renderer is None:
            raise ConfigError("this env was made without rendering: make_env(..., render=True)")
        mj = self._mujoco
        r = self._renderer
        r.update_scene(self.raw.data, camera=self.camera)
        r.scene.flags[mj.mjtRndFlag.mjRND_SHADOW] = 0
        r.scene.flags[mj.mjtRndFlag.mjRND_REFLECTION] = 0
        img = r.render()
        if self.camera in _UPSIDE_DOWN:
            img = img[::-1, ::-1]
        return np.ascontiguousarray(img, dtype=np.uint8)

    def close(self) -> None:
        """Free the renderer's GL context (safe to call twice)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.raw.close()

    def __enter__(self) -> MetaWorldEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def make_env(
    task: str,
    *,
    seed: int,
    render: bool = False,
    image_size: int = 64,
    camera: str = DEFAULT_CAMERA,
    max_path_length: int = 500,
) -> MetaWorldEnv:
    """A goal-observable Meta-World env whose every ``reset()`` draws a fresh layout.

    >>> env = make_env("pick-place-v3", seed=0)          # doctest: +SKIP
    >>> obs, info = env.reset()                           # layout from seed 0's stream
    >>> obs, r, term, trunc, info = env.step(expert_policy("pick-place-v3")(obs))
    """
    _ensure_gl()
    return MetaWorldEnv(
        task,
        seed=seed,
        render=render,
        image_size=image_size,
        camera=camera,
        max_path_length=max_path_length,
    )


class _Expert:
    """Meta-World's scripted policy as a callable ``obs -> action`` (unclipped)."""

    def __init__(self, task: str, policy: Any) -> None:
        self.task = task
        self._policy = policy

    def __call__(self, obs: np.ndarray, /) -> np.ndarray:
        # The experts warn on every step whose gain exceeds the action range; the env
        # clips by design, so the warning carries no information here.
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r"Constant\(s\) may be too high")
            action = self._policy.get_action(np.asarray(obs, np.float64))
        return np.asarray(action, np.float64)

    def __repr__(self) -> str:
        return f"expert_policy({self.task!r})"


def expert_policy(task: str) -> Policy:
    """The scripted expert of ``task`` from :mod:`metaworld.policies` (stateless)."""
    _ensure_gl()
    _check_task(task)
    policies = require("metaworld.policies", extra="sim", purpose="Meta-World scripted experts")
    return _Expert(task, policies.ENV_POLICY_MAP[task]())


def release_action(k: int) -> np.ndarray:
    """Step ``k`` of the scripted release: open the gripper in place, then lift away."""
    return np.array([0.0, 0.0, 0.0 if k < 4 else 1.0, -1.0])


@dataclass
class Rollout:
    """One recorded episode; ``states[t]`` (and ``frames[t]``) are seen before ``actions[t]``."""

    states: np.ndarray
    """(T, 39) float32 observations."""
    actions: np.ndarray
    """(T, 4) float32 executed (clipped) actions."""
    frames: np.ndarray | None
    """(T, H, W, 3) uint8 camera images, or None without rendering."""
    success: bool
    """Whether the task's success condition held at any step."""
    success_step: int | None = None
    """First step after which the task was solved."""
    rewards: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    """(T,) Meta-World rewards."""
    ended_by: str = "max_steps"
    """Why it ended: "success", "release", "corruption" or "max_steps"."""

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])


def rollout(
    env: MetaWorldEnv,
    policy: Policy | Callable[[np.ndarray], np.ndarray],
    *,
    max_steps: int,
    corruption: ActionCorruption | None = None,
    rng: np.random.Generator | None = None,
    render: bool = False,
    layout_seed: int | None = None,
    stop_on_success: bool = True,
    release_steps: int = 0,
) -> Rollout:
    """Run ``policy`` in ``env`` from a fresh reset and record the episode.

    The policy's action is clipped to [-1, 1], then ``corruption`` (if any) may change it
    or end the episode; the executed action is recorded. After the first success the
    episode ends (``stop_on_success``) once ``release_steps`` scripted release steps
    (open the gripper, lift; see :func:`release_action`) have run; with
    ``stop_on_success=False`` the policy keeps acting until ``max_steps``. For evaluating
    a learned policy use the defaults (ends at the first success).
    """
    if max_steps < 1:
        raise ConfigError(f"max_steps must be >= 1, got {max_steps}")
    if max_steps > env.max_path_length:
        raise ConfigError(
            f"max_steps={max_steps} exceeds the env's max_path_length={env.max_path_length}; "
            "pass a larger max_path_length to make_env"
        )
    if release_steps < 0:
        raise ConfigError(f"release_steps must be >= 0, got {release_steps}")
    if render and env._renderer is None:
        raise ConfigError("render=True needs an env made with make_env(..., render=True)")
    rng = rng if rng is not None else np.random.default_rng(0)
    obs, _ = env.reset(seed=layout_seed)
    if corruption is not None:
        corruption.reset(rng)
    states, actions, frames, rewards = [], [], [], []
    success_step: int | None = None
    ended_by = "max_steps"
    release_k = 0
    for t in range(max_steps):
        if success_step is not None and stop_on_success:
            if release_k >= release_steps:
                ended_by = "success" if release_steps == 0 else "release"
                break
            proposed = release_action(release_k)
            release_k += 1
        else:
            proposed = np.clip(np.asarray(policy(obs), np.float64), -1.0, 1.0)
        action = proposed if corruption is None else corruption(t, obs, proposed)
        if action is None:
            ended_by = "corruption"
            break
        action = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
        states.append(obs.astype(np.float32))
        if render:
            frames.append(env.render())
        actions.append(action.astype(np.float32))
        obs, reward, _, truncated, info = env.step(action)
        rewards.append(reward)
        if success_step is None and float(info.get("success", 0.0)) > 0.5:
            success_step = t
        if truncated:
            break
    if not actions:
        raise ConfigError("the roll-out recorded no step (the corruption ended it at step 0)")
    return Rollout(
        states=np.stack(states),
        actions=np.stack(actions),
        frames=np.stack(frames) if render else None,
        success=success_step is not None,
        success_step=success_step,
        rewards=np.asarray(rewards, np.float32),
        ended_by=ended_by,
    )

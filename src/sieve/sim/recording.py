"""How a simulated source records its episodes: its own conventions, as real datasets have.

Datasets of a mixture are recorded by different robots and pipelines: one stores the
gripper command with the other sign (+1 opens), one in other units (a scale on the state
or the action), one at a lower frame rate. :class:`Recording` writes Meta-World episodes
that way (:meth:`Recording.record`) and maps them back to Meta-World's own convention
(:meth:`Recording.canonical`), which is what a policy trained on the union must see: the
benchmark's training reads every source through its ``canonical`` map, while the selection
reads each source as it is stored, with that source's own options (``gripper_invert``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sieve.errors import ConfigError

__all__ = ["GRIPPER_ACTION", "SIM_FPS", "Recording"]

#: Meta-World steps at 80 Hz; one recorded frame per step at ``frame_step`` 1.
SIM_FPS = 80
#: The gripper effort in the action (+1 closes, in Meta-World's convention).
GRIPPER_ACTION = 3


@dataclass(frozen=True)
class Recording:
    """A source's recording conventions (the defaults: Meta-World's own)."""

    gripper_invert: bool = False
    """Store the gripper effort negated (+1 opens)."""
    state_scale: float = 1.0
    """Every state value is stored multiplied by this (other units)."""
    action_scale: float = 1.0
    """Every action value is stored multiplied by this."""
    fps: int = SIM_FPS
    """Recorded frame rate: every ``80 / fps``-th step is kept (80 must be a multiple)."""

    def __post_init__(self) -> None:
        if self.state_scale <= 0 or self.action_scale <= 0:
            raise ConfigError(
                f"state_scale and action_scale must be > 0, got {self.state_scale},"
                f" {self.action_scale}"
            )
        if self.fps < 1 or SIM_FPS % int(self.fps):
            raise ConfigError(
                f"fps must divide the simulator's {SIM_FPS} Hz (80, 40, 20, 16, 10, ...),"
                f" got {self.fps}"
            )

    @property
    def frame_step(self) -> int:
        return SIM_FPS // int(self.fps)

    @property
    def is_native(self) -> bool:
        return self == Recording()

    def record(
        self, states: np.ndarray, actions: np.ndarray, frames: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """The arrays of one episode as this source stores them."""
        k = self.frame_step
        s = np.asarray(states[::k], np.float32) * np.float32(self.state_scale)
        a = np.array(actions[::k], np.float32)
        if self.gripper_invert:
            a[:, GRIPPER_ACTION] = -a[:, GRIPPER_ACTION]
        a *= np.float32(self.action_scale)
        return s, a, None if frames is None else frames[::k]

    def canonical(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Stored arrays mapped back to Meta-World's convention (what the policy acts in)."""
        s = np.asarray(states, np.float32) / np.float32(self.state_scale)
        a = np.asarray(actions, np.float32) / np.float32(self.action_scale)
        if self.gripper_invert:
            a = a.copy()
            a[:, GRIPPER_ACTION] = -a[:, GRIPPER_ACTION]
        return s.astype(np.float32), a.astype(np.float32)

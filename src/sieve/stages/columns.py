"""Which numeric columns hold a dataset's state and its actions.

LeRobot names them ``observation.state`` and ``action``; datasets converted for other
stacks use other names (openpi/pi0 conversions: ``state`` and ``actions``). The proprio
encoder, the sieve-plus quality stage and the baselines all choose their columns here, so
they agree on what a dataset's state and actions are.
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["ACTION_ALIASES", "STATE_ALIASES", "state_action_columns"]

#: The names a state column goes by (LeRobot's first; openpi/pi0 conversions use
#: ``state``), looked for in this order when no state column is named.
STATE_ALIASES = (
    "observation.state",
    "state",
    "observation.states",
    "observation.joint_positions",
    "observation.joint_position",
    "observation.qpos",
    "observation.proprio",
    "observation.robot_state",
    "joint_positions",
    "qpos",
    "proprio",
)
#: The names an action column goes by (``actions`` in openpi/pi0 conversions).
ACTION_ALIASES = ("action", "actions", "action.joint_positions", "actions.joint_positions")


def state_action_columns(
    numeric: Sequence[str], state: str | None = None, action: str | None = None
) -> tuple[str | None, str | None]:
    """The state and the action column among ``numeric``: the one named (``--state`` /
    ``--action``) when it is there, else the first alias the dataset has; None where
    there is none. What the quality stage and the baselines read, as the encoder does."""
    have = set(numeric)

    def pick(given: str | None, aliases: tuple[str, ...]) -> str | None:
        if given is not None:
            return given if given in have else None
        return next((a for a in aliases if a in have), None)

    return pick(state, STATE_ALIASES), pick(action, ACTION_ALIASES)

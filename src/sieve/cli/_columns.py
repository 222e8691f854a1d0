"""``--state COLUMN`` and ``--action COLUMN``: which columns the proprio encoder describes.

Without them the encoder takes the first usual name the dataset has (``observation.state``
or ``state``, ..., and ``action`` or ``actions``, ...; see
:data:`sieve.encoders.proprio.STATE_ALIASES`). Given, they become the encoder's ``state``
and ``action`` options, so ``selection.json`` records them with the other encoder options.
"""

from __future__ import annotations

import argparse
from typing import Any

from sieve.errors import ConfigError

__all__ = ["add_column_args", "column_options"]


def add_column_args(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """Declare ``--state`` and ``--action``."""
    parser.add_argument(
        "--state",
        default=None,
        metavar="COLUMN",
        help="the state column the proprio encoder describes (default: the first of"
        " observation.state, state, observation.joint_positions, observation.qpos, ... the"
        " dataset has)",
    )
    parser.add_argument(
        "--action",
        default=None,
        metavar="COLUMN",
        help="the action column the proprio encoder describes (default: action or actions)",
    )


def column_options(args: argparse.Namespace) -> dict[str, Any]:
    """The encoder options ``--state`` / ``--action`` give (none when they are not given);
    an error for an encoder that does not read them."""
    given = {
        key: value for key in ("state", "action") if (value := getattr(args, key, None)) is not None
    }
    if given and getattr(args, "encoder", "proprio") != "proprio":
        flags = " and ".join(f"--{key}" for key in given)
        raise ConfigError(f"--encoder {args.encoder} does not take {flags} (proprio does)")
    return given

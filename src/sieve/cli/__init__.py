"""The ``sieve`` command line.

Each subcommand lives in its own module under :mod:`sieve.cli` and exposes
``register(subparsers)``, which adds its parser and sets ``func`` (a callable taking the
parsed namespace and returning an exit code). Progress bars and colour belong here, not
in the library.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from sieve._version import __version__
from sieve.errors import SieveError

__all__ = ["build_parser", "main"]

# Subcommand modules, in the order `sieve --help` lists them.
SUBCOMMANDS = (
    "inspect",
    "segment",
    "embed",
    "select",
    "export",
    "report",
    "generate",
    "bench",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sieve",
        description="SIEVE: select the most useful episodes of a LeRobot robot-demonstration"
        " dataset.",
    )
    parser.add_argument("--version", action="version", version=f"sieve {__version__}")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        module = importlib.import_module(f"sieve.cli.{name}_cmd")
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    # Our own log lines at INFO by default (-v: DEBUG); other libraries only warn
    # unless -vv is given.
    logging.basicConfig(
        level=logging.DEBUG if args.verbose >= 2 else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    logging.getLogger("sieve").setLevel(logging.DEBUG if args.verbose else logging.INFO)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from tqdm.contrib.logging import logging_redirect_tqdm

    try:
        # Log lines go through tqdm so they do not break a progress bar in the middle.
        with logging_redirect_tqdm():
            return int(args.func(args) or 0)
    except SieveError as exc:
        print(f"sieve {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130

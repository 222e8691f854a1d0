"""The ``sieve`` command line.

Each subcommand lives in its own module under :mod:`sieve.cli` and exposes
``register(subparsers)``, which adds its parser and sets ``func`` (a callable taking the
parsed namespace and returning an exit code). Progress bars and colour belong here, not
in the library.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import logging
import os
import sys
import traceback
from collections.abc import Sequence

from sieve._version import __version__
from sieve.errors import SieveError

__all__ = ["EXIT_ERROR", "EXIT_INTERNAL", "build_parser", "main"]

#: Exit status of a clean refusal (bad input, bad option, an environment problem).
EXIT_ERROR = 1
#: Exit status of an error SIEVE did not anticipate (a bug): the fuzz tests forbid it.
EXIT_INTERNAL = 3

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
    parser.add_argument(
        "--debug",
        action="store_true",
        help="print the full traceback of an error (also: environment variable SIEVE_DEBUG=1)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        module = importlib.import_module(f"sieve.cli.{name}_cmd")
        module.register(sub)
    # `--debug` also works after the subcommand (`sieve select ... --debug`).
    for subparser in _all_subparsers(sub):
        subparser.add_argument(
            "--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS
        )
    return parser


def _all_subparsers(action: argparse._SubParsersAction) -> list[argparse.ArgumentParser]:  # type: ignore[type-arg]
    found = []
    for parser in dict.fromkeys(action.choices.values()):
        found.append(parser)
        for inner in parser._actions:
            if isinstance(inner, argparse._SubParsersAction):
                found += _all_subparsers(inner)
    return found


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

    debug = bool(args.debug) or os.environ.get("SIEVE_DEBUG", "") not in ("", "0")
    try:
        # Log lines go through tqdm so they do not break a progress bar in the middle.
        with logging_redirect_tqdm():
            return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if debug:
            traceback.print_exc()
        print(_one_line(args.command, exc, debug=debug), file=sys.stderr)
        return EXIT_INTERNAL if _is_internal(exc) else EXIT_ERROR


def _is_internal(exc: BaseException) -> bool:
    """An exception SIEVE did not raise on purpose and the environment does not explain."""
    return not isinstance(exc, (SieveError, OSError, MemoryError))


def _one_line(command: str, exc: BaseException, *, debug: bool) -> str:
    """The error as one line: what went wrong, where, and what to do."""
    if isinstance(exc, SieveError):
        text = str(exc)
    elif isinstance(exc, OSError):
        # PermissionError, a read-only file system, a full disk, ...
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        reason = exc.strerror or str(exc)
        text = f"cannot access {where}{reason}"
        if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
            text += "; choose an --out on a writable file system (or fix the permissions)"
        elif exc.errno == errno.ENOSPC:
            text += "; free some disk space or choose another --out"
    elif isinstance(exc, MemoryError):
        text = "out of memory; try a smaller --budget count, fewer episodes, or a bigger machine"
    else:
        text = (
            f"unexpected {type(exc).__name__}: {exc} -- this is a bug in SIEVE or bad input it"
            " does not recognise yet; rerun with --debug for the traceback and report it"
        )
    text = " ".join(text.split())  # one line, whatever the message held
    if not debug and not isinstance(exc, SieveError) and "--debug" not in text:
        text += " (--debug shows the traceback)"
    return f"sieve {command}: error: {text}"

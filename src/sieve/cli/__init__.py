"""The ``sieve`` command line.

Each subcommand lives in its own module under :mod:`sieve.cli` and exposes
``register(subparsers)``, which adds its parser and sets ``func`` (a callable taking the
parsed namespace and returning an exit code). Progress bars and colour belong here, not
in the library.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import importlib
import os
import signal
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from sieve._text import printable
from sieve._version import __version__
from sieve.cli._term import bar_class, configure_logging, safe_output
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


class Terminated(BaseException):
    """Raised in the main thread when SIGTERM arrives: unwinds like Ctrl-C, so every
    temporary is removed on the way out."""


class _Parser(argparse.ArgumentParser):
    """argparse, with a usage error as one line that names the fix (and exit status 1)."""

    def error(self, message: str) -> NoReturn:
        command = self.prog if self.prog.startswith("sieve") else f"sieve {self.prog}"
        sys.stderr.write(f"{command}: error: {message} (see `{command} --help`)\n")
        sys.exit(EXIT_ERROR)


#: subcommand name -> its parser (filled by build_parser), for usage errors
_SUBPARSERS: dict[str, argparse.ArgumentParser] = {}


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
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
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in SUBCOMMANDS:
        module = importlib.import_module(f"sieve.cli.{name}_cmd")
        module.register(sub)
    _SUBPARSERS.update(sub.choices)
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


def _on_sigterm(signum: int, frame: object) -> None:
    raise Terminated()


def _install_signals() -> object:
    """SIGTERM raises :class:`Terminated`, Ctrl-C raises KeyboardInterrupt (replacing the
    entry point's start-up handlers; only possible in the main thread)."""
    try:
        if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
            signal.signal(signal.SIGINT, signal.default_int_handler)
        return signal.signal(signal.SIGTERM, _on_sigterm)
    except (ValueError, OSError):  # not the main thread
        return None


def main(argv: Sequence[str] | None = None) -> int:
    """Run one ``sieve`` command; what it writes to stdout and stderr has the terminal
    control characters of its data escaped (:mod:`sieve.cli._term`)."""
    with safe_output():
        return _main_safe(argv)


def _main_safe(argv: Sequence[str] | None) -> int:
    previous = _install_signals()
    command = _command_of(argv)
    try:
        return _main(argv)
    except SystemExit as exc:  # argparse: --help, --version, a usage error (one line)
        return exc.code if isinstance(exc.code, int) else EXIT_ERROR
    except BrokenPipeError:
        # `sieve inspect DS | head`: the reader went away; nothing left to say
        if argv is None:
            _quiet_stdout()
        return 0
    except BaseException as exc:
        signum = _interruption(exc)
        if signum is None:
            raise
        if argv is None:
            _quiet_stdout()
        print(f"sieve {command}: interrupted", file=sys.stderr)
        return 128 + signum
    finally:
        guard = sys.modules.get("sieve.io.output_guard")
        if guard is not None:  # a failed or interrupted command gives up its --out lock
            guard.release_run_locks()
        if argv is None:
            _quiet_exit_on_signals()  # the process ends now: a late signal ends it quietly
        elif previous is not None:
            with contextlib.suppress(ValueError, OSError, TypeError):
                signal.signal(signal.SIGTERM, previous)  # type: ignore[arg-type]


def _quiet_exit_on_signals() -> None:
    """After the command (the ``sieve`` program): Ctrl-C or SIGTERM while the interpreter
    shuts down exits with 130 / 143 and no traceback; every output is already in place."""

    def leave(signum: int, frame: object) -> None:
        os._exit(128 + signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(ValueError, OSError):
            signal.signal(sig, leave)


def _interruption(exc: BaseException | None) -> int | None:
    """The signal behind ``exc`` (also when an import turned it into another error)."""
    seen = 0
    while exc is not None and seen < 20:
        if isinstance(exc, KeyboardInterrupt):
            return int(signal.SIGINT)
        if isinstance(exc, Terminated):
            return int(signal.SIGTERM)
        exc = exc.__cause__ or exc.__context__
        seen += 1
    return None


def _command_of(argv: Sequence[str] | None) -> str:
    words = list(sys.argv[1:] if argv is None else argv)
    for word in words:
        if word in SUBCOMMANDS:
            return word
    return "sieve" if not words else next((w for w in words if not w.startswith("-")), "sieve")


def _quiet_stdout() -> None:
    """Point stdout at /dev/null so that flushing it at exit cannot fail again (the
    ``sieve`` program only: a caller of ``main(argv)`` keeps its stdout)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def _main(argv: Sequence[str] | None) -> int:
    debug = "--debug" in (sys.argv[1:] if argv is None else argv) or os.environ.get(
        "SIEVE_DEBUG", ""
    ) not in ("", "0")
    command = _command_of(argv)
    try:
        parser = build_parser()
        args, extra = parser.parse_known_args(argv)
        if extra:  # name the subcommand whose options these are not
            chosen = _SUBPARSERS.get(getattr(args, "command", None) or "", parser)
            chosen.error(f"unrecognized arguments: {' '.join(extra)}")
        command = args.command or command
        debug = debug or bool(args.debug)
        configure_logging(args.verbose)
        if not getattr(args, "func", None):
            parser.print_help()
            return 2
        from tqdm.contrib.logging import logging_redirect_tqdm

        from sieve.cli._common import check_numeric_options

        check_numeric_options(args)
        # Log lines go through tqdm so they do not break a progress bar in the middle.
        with logging_redirect_tqdm(tqdm_class=bar_class()):
            code = int(args.func(args) or 0)
        sys.stdout.flush()
        return code
    except (KeyboardInterrupt, Terminated, BrokenPipeError, SystemExit):
        raise
    except Exception as exc:
        if _interruption(exc) is not None:
            raise
        if debug:
            traceback.print_exc()
        parsed = locals().get("args")
        outs = [getattr(parsed, "out", None), getattr(parsed, "run_dir", None)]
        print(_one_line(command, exc, debug=debug, out=outs), file=sys.stderr)
        return EXIT_INTERNAL if _is_internal(exc) else EXIT_ERROR


def _is_internal(exc: BaseException) -> bool:
    """An exception SIEVE did not raise on purpose and the environment does not explain."""
    return not isinstance(exc, (SieveError, OSError, MemoryError))


def _is_disk_full(exc: OSError) -> bool:
    text = str(exc).lower()
    return (
        exc.errno in (errno.ENOSPC, errno.EDQUOT)
        or "no space left" in text
        or ("error writing bytes" in text)
    )


def _inside(path: Path, places: Sequence[object]) -> bool:
    for place in places:
        if place is None:
            continue
        top = Path(str(place)).absolute()
        if path == top or top in path.parents:
            return True
    return False


def _os_error_text(exc: OSError, out: object) -> str:
    """An OSError that names a file: was SIEVE reading it (an input) or writing it (an
    output)? A read-only file system, or a path under the command's output folder that is
    missing or not writable, is a write; any other existing file is an input."""
    reason = exc.strerror or str(exc)
    if not getattr(exc, "filename", None):
        return f"cannot access: {reason}"
    path = Path(os.fsdecode(exc.filename)).absolute()
    outputs = out if isinstance(out, list | tuple) else [out]
    exists = os.path.lexists(path)
    writing = exc.errno == errno.EROFS or (
        _inside(path, outputs) and (not exists or not os.access(path, os.W_OK))
    )
    if writing:
        text = f"cannot write {exc.filename}: {reason}"
        if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
            text += "; choose an --out on a writable file system (or fix the permissions)"
        return text
    if exc.errno == errno.ENOENT:
        return f"cannot open {exc.filename}: {reason}; check the path (was it moved or deleted?)"
    if not exists:
        return f"cannot create {exc.filename}: {reason}; check that its folder is writable"
    if exc.errno in (errno.EACCES, errno.EPERM):
        fix = "make it readable (chmod u+r, or fix its owner) or pass a readable copy"
    elif exc.errno == errno.EISDIR:
        fix = "a file is expected there, not a folder"
    else:
        fix = "check that the input is whole and reachable"
    return f"cannot read {exc.filename}: {reason}; SIEVE reads it as an input: {fix}"


def _one_line(command: str, exc: BaseException, *, debug: bool, out: object = None) -> str:
    """The error as one line: what went wrong, where, and what to do."""
    if isinstance(exc, SieveError):
        text = str(exc)
    elif isinstance(exc, OSError) and _is_disk_full(exc):
        outs = out if isinstance(out, list | tuple) else [out]
        where = exc.filename or next((o for o in outs if o is not None), None)
        text = (
            f"the disk is full (or over quota) while writing {where or 'the output'}; nothing"
            " half-written was kept. Free some space or choose an --out on another disk"
        )
    elif isinstance(exc, OSError):
        text = _os_error_text(exc, out)
    elif isinstance(exc, MemoryError):
        text = "out of memory; try a smaller --budget count, fewer episodes, or a bigger machine"
    else:
        text = (
            f"unexpected {type(exc).__name__}: {exc} -- this is a bug in SIEVE or bad input it"
            " does not recognise yet; rerun with --debug for the traceback and report it"
        )
    text = printable(" ".join(text.split()), newlines=False)  # one line, no control codes
    if not debug and not isinstance(exc, SieveError) and "--debug" not in text:
        text += " (--debug shows the traceback)"
    return f"sieve {command}: error: {text}"

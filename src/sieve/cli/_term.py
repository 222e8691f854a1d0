"""What the ``sieve`` commands write to the terminal passes through :func:`sieve._text.printable`.

:func:`safe_output` replaces ``sys.stdout`` and ``sys.stderr`` with :class:`SafeStream`
wrappers for the length of a command, so every print, log line, warning and error message
(data quoted in any of them included) reaches the terminal with its control characters
escaped; newlines and tabs pass. Only the progress bars write to the real stream, since
they need a carriage return to redraw: :func:`progress_bar` makes one whose text (the
description and postfix, which may quote data) is escaped before it is drawn.
"""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import Iterator
from typing import Any, TextIO

from sieve._text import printable

__all__ = ["SafeFormatter", "SafeStream", "progress_bar", "raw_stderr", "safe_output"]


class SafeStream:
    """A text stream that escapes terminal control characters in what is written to it.

    Everything but ``write`` and ``writelines`` is the wrapped stream's own (``fileno``,
    ``flush``, ``isatty``, ``encoding``, ...). It compares equal to the stream it wraps,
    so tqdm, asked to write a log line to it, finds and clears the bars drawn on that
    stream first.
    """

    def __init__(self, stream: TextIO) -> None:
        self.wrapped = stream

    def write(self, text: str) -> int:
        self.wrapped.write(printable(text))
        return len(text)

    def writelines(self, lines: Any) -> None:
        for line in lines:
            self.write(line)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.wrapped, name)

    def __eq__(self, other: object) -> bool:
        return other is self or other is self.wrapped

    def __hash__(self) -> int:
        return id(self)


def raw_stderr() -> TextIO:
    """The stream under ``sys.stderr``'s :class:`SafeStream` (``sys.stderr`` without one)."""
    stream = sys.stderr
    return stream.wrapped if isinstance(stream, SafeStream) else stream


@contextlib.contextmanager
def safe_output() -> Iterator[None]:
    """``sys.stdout`` and ``sys.stderr`` escape control characters inside the block."""
    before = sys.stdout, sys.stderr
    if not isinstance(sys.stdout, SafeStream) and sys.stdout is not None:
        sys.stdout = SafeStream(sys.stdout)
    if not isinstance(sys.stderr, SafeStream) and sys.stderr is not None:
        sys.stderr = SafeStream(sys.stderr)
    try:
        yield
    finally:
        sys.stdout, sys.stderr = before


class SafeFormatter(logging.Formatter):
    """A log line with control characters escaped (the message on one line; a traceback
    keeps its lines)."""

    def formatMessage(self, record: logging.LogRecord) -> str:
        record.message = printable(record.message, newlines=False)
        return super().formatMessage(record)


def _bar_class() -> Any:
    from tqdm import tqdm

    class SafeBar(tqdm):  # type: ignore[misc]
        """tqdm, whose line (description, postfix) is escaped before it is drawn."""

        @staticmethod
        def format_meter(*args: Any, **kwargs: Any) -> str:
            return printable(tqdm.format_meter(*args, **kwargs), newlines=False)

    return SafeBar


_BAR: Any = None


def bar_class() -> Any:
    """The tqdm subclass of :func:`progress_bar` (one class, so its bars share a lock)."""
    global _BAR
    if _BAR is None:
        _BAR = _bar_class()
    return _BAR


def progress_bar(*args: Any, **kwargs: Any) -> Any:
    """A tqdm progress bar on the real stderr (unless ``file`` is given), its text escaped."""
    file = kwargs.get("file")
    if file is None or isinstance(file, SafeStream):
        kwargs["file"] = file.wrapped if isinstance(file, SafeStream) else raw_stderr()
    return bar_class()(*args, **kwargs)


def configure_logging(verbose: int) -> None:
    """The command line's logging: SIEVE's own lines at INFO (``-v``: DEBUG), other
    libraries' warnings only (``-vv``: their debug lines too), through
    :class:`SafeFormatter` on stderr. A mixture's worker processes set theirs the same way."""
    console = logging.StreamHandler()  # sys.stderr: escapes control characters
    console.setFormatter(SafeFormatter("%(levelname)s %(name)s: %(message)s"))
    logging.basicConfig(
        level=logging.DEBUG if verbose >= 2 else logging.WARNING, handlers=[console]
    )
    logging.getLogger("sieve").setLevel(logging.DEBUG if verbose else logging.INFO)

"""The ``sieve`` program's entry point: signals are handled from the first moment.

Python's default Ctrl-C handler raises KeyboardInterrupt wherever the interpreter is, so a
Ctrl-C while the command line module is still being imported would print a traceback.
Until :func:`sieve.cli.main` takes over (and turns signals into a clean unwind of the
command), a signal ends the program at once with one line; nothing has been written yet.
"""

from __future__ import annotations

import os
import signal
import sys

from sieve._text import printable


def _early(signum: int, frame: object) -> None:
    words = [w for w in sys.argv[1:] if not w.startswith("-")]
    command = f"sieve {printable(words[0], newlines=False)}" if words else "sieve"
    os.write(2, f"{command}: interrupted\n".encode())
    os._exit(128 + signum)


def main() -> int:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _early)
    from sieve.cli import main as cli_main

    return cli_main()


if __name__ == "__main__":
    raise SystemExit(main())

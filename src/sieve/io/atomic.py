"""Temporary names and atomic writes: the one place that knows how SIEVE writes a file.

A file under its final name is always complete: it is written to a temporary beside it,
``.NAME.tmp-PID-RANDOM``, and renamed into place. If the write fails or the process is
interrupted (an exception, Ctrl-C, SIGTERM), the temporary is removed. Only ``kill -9``
can leave one behind; :func:`sieve.io.output_guard.remove_stale_temps` removes those on the next
run, and recognises them only in this full form.

Names longer than :data:`_MAX_STEM` characters are shortened (with a hash of the full
name) so that the temporary stays within the file system's 255-byte name limit.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import secrets
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

__all__ = [
    "TEMP_NAME",
    "TEMP_SENTINEL",
    "atomic_path",
    "make_temp_dir",
    "normal_mode",
    "parse_temp_name",
    "process_alive",
    "release_temp_dir",
    "remove_tree",
    "temp_name",
    "temp_stem",
    "write_bytes_atomic",
    "write_text_atomic",
]

#: ``.STEM.KIND-PID-RANDOM``; RANDOM is 8 characters from ``[A-Za-z0-9_]``.
TEMP_NAME = re.compile(
    r"^\.(?P<stem>.+)\.(?P<kind>tmp|old)-(?P<pid>\d{1,10})-(?P<rand>[A-Za-z0-9_]{8})$"
)

#: File inside every temporary *directory* SIEVE makes (removed just before the directory
#: becomes an output): the sweep removes a temporary directory only if it holds this file
#: or a SIEVE marker, so a user's folder that happens to match the name pattern survives.
TEMP_SENTINEL = ".sieve-temp"

# 255 bytes is the usual limit of one name; ".", ".tmp-", a 10-digit pid, "-", 8 random.
_MAX_STEM = 200


def temp_stem(name: str) -> str:
    """The part of a temporary's name that stands for the output ``name``."""
    if len(name.encode("utf-8")) <= _MAX_STEM:
        return name
    digest = hashlib.sha256(name.encode("utf-8")).hexdigest()[:12]
    head = name.encode("utf-8")[: _MAX_STEM - 13].decode("utf-8", errors="ignore")
    return f"{head}~{digest}"


def _random() -> str:
    alphabet = "abcdefghijklmnopqrstuvwxyz0123456789"
    return "".join(secrets.choice(alphabet) for _ in range(8))


def temp_name(name: str, kind: str = "tmp") -> str:
    """A fresh temporary name for an output called ``name`` (``kind``: tmp or old)."""
    return f".{temp_stem(name)}.{kind}-{os.getpid()}-{_random()}"


def parse_temp_name(name: str) -> tuple[str, str, int] | None:
    """``(stem, kind, pid)`` of a SIEVE temporary's name, or None for any other name."""
    m = TEMP_NAME.match(name)
    if m is None:
        return None
    return m["stem"], m["kind"], int(m["pid"])


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` still runs (this process counts as running)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except (OSError, OverflowError):
        return False
    return True


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def normal_mode(directory: bool = False) -> int:
    """The mode a new file (0666) or directory (0777) gets under the current umask."""
    return (0o777 if directory else 0o666) & ~_umask()


@contextlib.contextmanager
def atomic_path(final: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``final``; on success it becomes ``final``.

    The caller writes the whole file to the yielded path. When the block ends normally the
    file gets the usual permissions and is renamed to ``final`` (replacing it); when it
    raises anything, Ctrl-C and SIGTERM included, the temporary is removed.
    """
    final = Path(final)
    tmp = final.with_name(temp_name(final.name))
    try:
        yield tmp
        if tmp.exists():
            os.chmod(tmp, normal_mode())
        os.replace(tmp, final)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_path`)."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def make_temp_dir(parent: str | os.PathLike[str], name: str, kind: str = "tmp") -> Path:
    """A new temporary directory in ``parent`` for an output called ``name``.

    It gets the usual permissions (0777 minus the umask, not mkdtemp's 0700), since it may
    become the output itself, and holds :data:`TEMP_SENTINEL` until
    :func:`release_temp_dir` is called.
    """
    path = Path(tempfile.mkdtemp(prefix=temp_name(name, kind)[:-8], dir=parent))
    try:
        if not TEMP_NAME.match(path.name):  # mkdtemp's suffix is 8 characters of [a-z0-9_]
            renamed = path.with_name(temp_name(name, kind))
            os.rename(path, renamed)
            path = renamed
        os.chmod(path, normal_mode(directory=True))
        (path / TEMP_SENTINEL).write_bytes(b"")
    except BaseException:  # a full disk, a signal: no empty temporary is left behind
        remove_tree(path)
        raise
    return path


def release_temp_dir(path: str | os.PathLike[str]) -> None:
    """Remove the sentinel of a temporary directory that is about to become an output."""
    with contextlib.suppress(FileNotFoundError):
        (Path(path) / TEMP_SENTINEL).unlink()


#: What tells the sweep that a temporary folder is SIEVE's: removed last, so that a removal
#: cut short (SIGTERM, a second Ctrl-C) leaves a folder the next run still recognises.
_EVIDENCE = (TEMP_SENTINEL, ".sieve-output.json")


def remove_tree(path: str | os.PathLike[str]) -> None:
    """Remove a file or a directory tree SIEVE made (never follows a symlink).

    A folder's sentinel and marker go last: until the folder is empty it still shows it
    was SIEVE's (:func:`sieve.io.output_guard.remove_stale_temps` finishes the job).
    """
    path = Path(path)
    if not (path.is_dir() and not path.is_symlink()):
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        return
    try:
        children = sorted(os.scandir(path), key=lambda e: e.name in _EVIDENCE)
    except OSError:
        children = []
    for entry in children:
        with contextlib.suppress(OSError):
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path, ignore_errors=True)
            else:
                os.unlink(entry.path)
    with contextlib.suppress(OSError):
        os.rmdir(path)

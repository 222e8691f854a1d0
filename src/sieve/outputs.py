"""Where a command may write, and what it may remove.

Every command that writes (``segment``, ``embed``, ``select``, ``export``, ``report``,
``generate``, ``bench``) checks its output path here *before any work*, so that no
command can damage its own input:

- an output equal to, inside, or containing an input dataset is refused;
- an output that is an existing file (where a directory is written), or an existing
  directory (where a file is written), is refused;
- an output directory that is a LeRobot dataset SIEVE did not write is refused;
- a command never writes over one of its own input files;
- ``--overwrite`` (``export``, ``generate``) only ever replaces a directory that SIEVE
  itself wrote, recognised by the marker file :data:`MARKER` at its root (or an empty
  directory).

Temporary files and directories carry the writing process's id in their name
(:func:`temp_prefix`). A killed run leaves them behind; the next run of the same output
removes those whose process is gone (:func:`remove_stale_temps`), and never touches a
name that does not follow the pattern.
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from sieve._version import __version__
from sieve.errors import ConfigError

__all__ = [
    "MARKER",
    "check_dataset_output",
    "check_file_output",
    "check_run_output",
    "is_sieve_output",
    "make_temp_dir",
    "marker_content",
    "prepare_run_dir",
    "remove_stale_temps",
    "temp_prefix",
    "write_marker",
]

logger = logging.getLogger(__name__)

#: File at the root of every directory SIEVE writes: its presence is what lets
#: ``--overwrite`` replace the directory.
MARKER = ".sieve-output.json"

# Names of SIEVE's temporaries: ".<name>.tmp-<pid>-<random>" / ".<name>.old-<pid>-<random>"
# (directories and files), plus the forms older versions wrote without a pid.
_TEMP = re.compile(r"^\.(?P<name>.+)\.(?P<kind>tmp|old)-(?P<pid>\d+)(-[A-Za-z0-9_]*)?$")
_LEGACY = (
    re.compile(r"^\.sieve-tmp-[A-Za-z0-9_]{8}$"),  # results.write_selection
    re.compile(r"^\.(?P<name>.+)\.(?P<kind>tmp|old)-[A-Za-z0-9_]{8}$"),  # dataset writer
    re.compile(r"^\.(?P<name>.+\.parquet)\.[A-Za-z0-9_]{8}\.tmp$"),  # segments (mkstemp)
)


def temp_prefix(name: str, kind: str = "tmp") -> str:
    """Prefix for a temporary beside (or inside) an output called ``name``."""
    return f".{name}.{kind}-{os.getpid()}-"


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def make_temp_dir(parent: str | os.PathLike[str], name: str, kind: str = "tmp") -> Path:
    """A new temporary directory in ``parent`` for an output called ``name``.

    Unlike :func:`tempfile.mkdtemp` (mode 0700) it gets the usual permissions
    (0777 minus the umask), since it may become the output itself.
    """
    import tempfile

    path = Path(tempfile.mkdtemp(prefix=temp_prefix(name, kind), dir=parent))
    os.chmod(path, 0o777 & ~_umask())
    return path


def _real(path: str | os.PathLike[str]) -> Path:
    return Path(os.path.realpath(Path(path).expanduser()))


def _within(child: Path, parent: Path) -> bool:
    return child == parent or parent in child.parents


def _check_against_inputs(
    out: Path, flag: str, inputs: Iterable[str | os.PathLike[str] | None]
) -> None:
    for given in inputs:
        if given is None:
            continue
        src = _real(given)
        if out == src:
            raise ConfigError(
                f"{flag} {out} is the input dataset itself; SIEVE never writes into its input."
                " Choose a new directory outside it"
            )
        if _within(out, src):
            raise ConfigError(
                f"{flag} {out} is inside the input dataset {src}; SIEVE never writes into its"
                " input. Choose a directory outside it"
            )
        if _within(src, out):
            raise ConfigError(
                f"{flag} {out} contains the input dataset {src}; writing there could damage it."
                " Choose a directory that does not hold the input"
            )


def _is_foreign_dataset(path: Path) -> bool:
    return (path / "meta" / "info.json").is_file() and not is_sieve_output(path)


def is_sieve_output(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a directory SIEVE wrote (it holds :data:`MARKER`)."""
    return (Path(path) / MARKER).is_file()


def marker_content(command: str) -> str:
    return json.dumps({"written_by": "sieve", "command": command, "version": __version__}) + "\n"


def write_marker(directory: str | os.PathLike[str], command: str) -> None:
    """Mark ``directory`` as written by SIEVE (no-op when it already is)."""
    path = Path(directory) / MARKER
    if not path.exists():
        path.write_text(marker_content(command), encoding="utf-8")


def check_run_output(
    out: str | os.PathLike[str],
    *,
    inputs: Iterable[str | os.PathLike[str] | None] = (),
    input_files: Iterable[str | os.PathLike[str] | None] = (),
    writes: Sequence[str] = (),
    flag: str = "--out",
) -> Path:
    """Check a run directory that a command writes a few named files into.

    ``inputs`` are the dataset directories the command reads, ``input_files`` the other
    files it reads, ``writes`` the names (relative to ``out``) it writes. Raises
    :class:`ConfigError` before any work when the output would touch an input.
    """
    real = _real(out)
    if real.exists() and not real.is_dir():
        raise ConfigError(
            f"{flag} {out} is an existing file; {flag} names a directory. Choose another path"
        )
    _check_against_inputs(real, flag, inputs)
    if real.is_dir() and _is_foreign_dataset(real):
        raise ConfigError(
            f"{flag} {out} is a LeRobot dataset; SIEVE writes its results into a directory of"
            " their own. Choose another path"
        )
    for given in input_files:
        if given is None:
            continue
        src = _real(given)
        for name in writes:
            if _real(real / name) == src:
                raise ConfigError(
                    f"{flag} {out} would overwrite the input file {given}; choose another {flag}"
                )
    return Path(out)


def prepare_run_dir(out: str | os.PathLike[str], command: str) -> Path:
    """Create the run directory (normal permissions), mark it, drop stale temporaries."""
    path = Path(out)
    path.mkdir(parents=True, exist_ok=True)
    write_marker(path, command)
    remove_stale_temps(path)
    return path


def check_file_output(
    out: str | os.PathLike[str],
    *,
    inputs: Iterable[str | os.PathLike[str] | None] = (),
    input_files: Iterable[str | os.PathLike[str] | None] = (),
    flag: str = "--out",
) -> Path:
    """Check an output that is a single file (``sieve report --out report.html``)."""
    real = _real(out)
    if real.is_dir():
        raise ConfigError(f"{flag} {out} is a directory; {flag} names a file here")
    _check_against_inputs(real, flag, inputs)
    for given in input_files:
        if given is not None and _real(given) == real:
            raise ConfigError(f"{flag} {out} is one of the command's inputs; choose another path")
    return Path(out)


def check_dataset_output(
    out: str | os.PathLike[str],
    *,
    inputs: Iterable[str | os.PathLike[str] | None] = (),
    input_files: Iterable[str | os.PathLike[str] | None] = (),
    overwrite: bool = False,
    flag: str = "--out",
) -> Path:
    """Check the root of a dataset that a command writes as a whole (``export``, ``generate``).

    The directory is replaced as a whole, so it must not contain any input file either.
    With ``overwrite``, an existing directory is accepted only if SIEVE wrote it (or it is
    empty); anything else is refused, whatever the flag says. Once the checks pass, the
    temporary siblings that killed runs of the same command left (``.NAME.tmp-PID``,
    their process gone) are removed, and a dataset that an interrupted ``--overwrite`` moved
    aside is put back, as :func:`prepare_run_dir` does in a run directory:
    the write that follows starts clean.
    """
    real = _real(out)
    if real.exists() and not real.is_dir():
        raise ConfigError(f"{flag} {out} is an existing file; {flag} names a new dataset directory")
    _check_against_inputs(real, flag, inputs)
    for given in input_files:
        if given is not None and _within(_real(given), real):
            raise ConfigError(
                f"{flag} {out} contains the input file {given}, which replacing {out} would"
                " delete; choose another directory"
            )
    if real.is_dir():
        if not overwrite:
            raise ConfigError(
                f"{flag} {out} already exists; choose another path or pass --overwrite"
                " (which replaces only a directory SIEVE wrote)"
            )
        if any(real.iterdir()) and not is_sieve_output(real):
            raise ConfigError(
                f"{flag} {out} exists and was not written by SIEVE (it has no {MARKER});"
                " --overwrite only replaces SIEVE's own output. Remove it yourself or choose"
                " another path"
            )
    remove_stale_temps(real.parent, names=[real.name])
    return Path(out)


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def remove_stale_temps(
    directory: str | os.PathLike[str], *, names: Sequence[str] | None = None
) -> list[Path]:
    """Remove SIEVE temporaries in ``directory`` left by runs that were killed.

    ``names`` restricts to temporaries of those outputs (``.NAME.tmp-*``); by default all
    of SIEVE's temporaries in ``directory`` are considered. A temporary whose process is
    still running is kept. A left-over ``.NAME.old-*`` (the previous dataset, moved aside
    while ``--overwrite`` put the new one in place) is moved back if ``NAME`` is missing.
    Returns what was removed.
    """
    directory = Path(directory)
    if not directory.is_dir():
        return []
    removed: list[Path] = []
    for entry in sorted(directory.iterdir()):
        info = _parse_temp(entry.name)
        if info is None:
            continue
        name, kind, pid = info
        if names is not None and name not in names:
            continue
        if pid is not None and _pid_alive(pid):
            continue
        target = directory / name if name else None
        if kind == "old" and target is not None and not target.exists():
            previous = entry / "old"
            if previous.is_dir():
                os.replace(previous, target)
                logger.warning("restored %s from %s (an interrupted --overwrite)", target, entry)
        _remove(entry)
        removed.append(entry)
        logger.info("removed %s, left by an interrupted run", entry)
    return removed


def _parse_temp(name: str) -> tuple[str, str, int | None] | None:
    m = _TEMP.match(name)
    if m:
        return m["name"], m["kind"], int(m["pid"])
    for pattern in _LEGACY:
        m = pattern.match(name)
        if m:
            groups: dict[str, Any] = m.groupdict()
            return groups.get("name") or "", groups.get("kind") or "tmp", None
    return None

"""Where a command may write, and what it may remove: one rule, enforced here.

**A command deletes or replaces only what SIEVE created, and knows which that is.**

- Every folder SIEVE writes holds a marker, :data:`MARKER`, that lists what SIEVE wrote
  in it. The marker goes only into a folder SIEVE created, or one that was empty: a
  folder that already holds other files is refused as an output.
- ``--overwrite`` (``export``, ``generate``) replaces a dataset folder only if its marker
  says SIEVE wrote it and every file in it is one the marker lists.
- A run folder (``segment``, ``embed``, ``select``, ``bench``) holds one run of one
  command: a rerun of the same command replaces the files of the previous run (keeping only
  the caches a rerun resumes from, such as ``embeddings/``); another command's folder is
  refused. Files the marker does not list (a user's notes) are never touched.
- A single-file output (``report --out F``, ``export --format rlds-ids --out F``) that
  exists is replaced only with ``--overwrite``, and only if it is SIEVE's.
- An output on, inside or around any storage an input occupies (see
  :mod:`sieve.io.storage`: symlink targets, bind mounts, the Hugging Face cache) is refused,
  and so is an output inside another dataset.
- Stale temporaries of killed runs are removed only in the full ``.NAME.tmp-PID-RANDOM``
  form, only for NAMEs the folder's marker lists (or the output's own name beside it), only
  when their process is gone, and a temporary folder only if it holds SIEVE's sentinel.

Every check runs *before any work*, and raises :class:`~sieve.errors.ConfigError` with the
path and the fix.
"""

from __future__ import annotations

import atexit
import contextlib
import fcntl
import json
import logging
import os
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from sieve._version import __version__
from sieve.errors import ConfigError
from sieve.io.atomic import (
    TEMP_SENTINEL,
    make_temp_dir,
    parse_temp_name,
    process_alive,
    remove_tree,
    temp_name,
    temp_stem,
    write_text_atomic,
)
from sieve.io.storage import hub_cache_dirs, input_locations, overlaps, real_path

__all__ = [
    "LOCK",
    "MARKER",
    "Marker",
    "RunDir",
    "check_dataset_output",
    "check_file_output",
    "check_replaceable_dataset",
    "check_run_output",
    "claim",
    "finish_run_dir",
    "invalidate",
    "is_sieve_output",
    "lock_run_dir",
    "make_temp_dir",
    "marker_content",
    "prepare_run_dir",
    "read_marker",
    "release_run_locks",
    "remove_stale_temps",
    "temp_name",
    "unlock_run_dir",
    "write_marker",
]

logger = logging.getLogger(__name__)

#: File at the root of every folder SIEVE writes: what wrote it and what it holds.
MARKER = ".sieve-output.json"

#: Lock file inside a run folder while a command writes it: the holder's PID and command.
LOCK = ".sieve-lock"

#: Marker format; markers of older versions (no list of entries) are not trusted.
_MARKER_FORMAT = 2

#: Run-folder entries a rerun resumes from, kept when the new run did not touch them.
RESUMABLE = frozenset({"embeddings", "pool", "selections", "policies", "evals"})


@dataclass
class Marker:
    """What :data:`MARKER` says: the command, the kind of folder and the entries it wrote.

    ``entries`` are names relative to the folder: top-level names for a run folder, every
    file's relative path for a dataset folder.
    """

    kind: str  # "run" or "dataset"
    command: str
    entries: list[str] = field(default_factory=list)
    version: str = __version__

    def to_json(self) -> str:
        doc = {
            "written_by": "sieve",
            "format": _MARKER_FORMAT,
            "kind": self.kind,
            "command": self.command,
            "version": self.version,
            "entries": sorted(set(self.entries)),
        }
        return json.dumps(doc, indent=1) + "\n"


def read_marker(directory: str | os.PathLike[str]) -> Marker | None:
    """The marker of ``directory``, or None when it has none (or one SIEVE cannot trust)."""
    path = Path(directory) / MARKER
    try:
        if path.is_symlink() or not path.is_file() or path.stat().st_size > 64 << 20:
            return None
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return None
    if not isinstance(doc, dict) or doc.get("written_by") != "sieve":
        return None
    entries = doc.get("entries")
    if doc.get("format") != _MARKER_FORMAT or not isinstance(entries, list):
        return None
    if doc.get("kind") not in ("run", "dataset") or not isinstance(doc.get("command"), str):
        return None
    if not all(isinstance(e, str) and e and not e.startswith("/") and ".." not in e.split("/")
               for e in entries):  # fmt: skip
        return None
    return Marker(doc["kind"], doc["command"], list(entries), str(doc.get("version", "")))


def write_marker(directory: str | os.PathLike[str], marker: Marker) -> None:
    """Write ``marker`` into ``directory`` (atomically)."""
    write_text_atomic(Path(directory) / MARKER, marker.to_json())


def marker_content(command: str, entries: Iterable[str], kind: str = "dataset") -> str:
    """The marker text of a folder that ``command`` wrote and that holds ``entries``."""
    return Marker(kind, command, list(entries)).to_json()


def is_sieve_output(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a folder SIEVE wrote (it holds a valid :data:`MARKER`)."""
    return read_marker(path) is not None


# -- the lock of a run folder -----------------------------------------------------------------

#: Lock files this process holds: real path -> open descriptor (flock'ed).
_HELD: dict[Path, int] = {}


def _is_lock_file(path: Path) -> bool:
    """Whether ``path`` is a lock file SIEVE wrote (empty while its holder starts)."""
    try:
        if path.is_symlink() or not path.is_file() or path.stat().st_size > 4096:
            return False
        head = path.read_bytes()
    except OSError:
        return False
    return head == b"" or head.startswith(b'{"locked_by": "sieve"')


def _lock_holder(path: Path) -> tuple[str, str]:
    """(PID, command) of the process that holds ``path``, as its lock file says."""
    for _ in range(50):  # the holder writes its PID right after it took the lock
        with contextlib.suppress(OSError, ValueError):
            doc = json.loads(path.read_text(encoding="utf-8"))
            if process_alive(int(doc["pid"])):
                return str(int(doc["pid"])), str(doc.get("command", "?"))
        time.sleep(0.01)
    return "?", "?"


def lock_run_dir(directory: str | os.PathLike[str], command: str, flag: str = "--out") -> None:
    """Take the lock of the run folder ``directory`` for this process, or refuse.

    The lock is :data:`LOCK` inside the folder, held with ``flock``: the kernel drops it
    when its process ends however it ends, so the lock of a killed run is simply taken
    over. A second process is refused with the PID and command of the holder. Taking a
    lock this process holds already (an earlier command in the same process) is a no-op.
    """
    path = real_path(directory) / LOCK
    if path in _HELD:
        return
    if path.exists() and not _is_lock_file(path):
        raise ConfigError(
            f"{flag} {directory}: {LOCK} there was not written by SIEVE; move it away or"
            " choose another path"
        )
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            pid, holder = _lock_holder(path)
            raise ConfigError(
                f"{flag} {directory} is in use by PID {pid} (sieve {holder}); wait for it or"
                f" choose another {flag}"
            ) from None
        try:  # its holder may have removed the file between our open and our flock
            same = os.stat(path, follow_symlinks=False).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    doc = {"locked_by": "sieve", "pid": os.getpid(), "command": command}
    os.ftruncate(fd, 0)
    os.write(fd, json.dumps(doc).encode("utf-8") + b"\n")
    _HELD[path] = fd


def unlock_run_dir(directory: str | os.PathLike[str]) -> None:
    """Give up the lock of ``directory`` (removing the lock file) if this process holds it."""
    path = real_path(directory) / LOCK
    fd = _HELD.pop(path, None)
    if fd is None:
        return
    with contextlib.suppress(OSError):
        path.unlink()  # while still holding it: a waiting process then retries on a new file
    with contextlib.suppress(OSError):
        os.close(fd)


@atexit.register
def release_run_locks() -> None:
    """Give up every lock this process holds (a failed command; the interpreter's exit)."""
    for path in list(_HELD):
        unlock_run_dir(path.parent)


# -- checks shared by every kind of output ------------------------------------------------


def _dataset_root_kind(path: Path) -> str | None:
    """``"LeRobot"`` / ``"RLDS"`` when ``path`` is the root of such a dataset."""
    try:
        if (path / "meta" / "info.json").is_file():
            return "LeRobot"
        if (path / "dataset_info.json").is_file() or (path / "features.json").is_file():
            return "RLDS"
    except OSError:
        return None
    return None


def _written(path: str | os.PathLike[str]) -> Path:
    """The absolute path as written: ``..`` folded, symlinks *not* resolved."""
    return Path(os.path.abspath(Path(path).expanduser()))


def _check_not_in_foreign_dataset(
    real: Path, flag: str, given: str | os.PathLike[str], written: Path | None = None
) -> None:
    """Refuse an output inside (or being) a dataset: LeRobot, RLDS, or the hub cache.

    ``real`` is checked folder by folder, and so is ``written``, the same place as the
    path was written (symlinks not resolved): a symlink may lead out of a dataset
    (``OTHER/videos`` linked to another disk) as well as into one.
    """
    chain = [real, *real.parents]
    if written is not None and written != real:
        chain += [written, *written.parents]
    for ancestor in dict.fromkeys(chain):
        if not ancestor.exists():
            continue
        kind = _dataset_root_kind(ancestor)
        if kind is not None:
            where = "is" if ancestor in (real, written) else "is inside"
            raise ConfigError(
                f"{flag} {given} {where} the {kind} dataset {ancestor}; SIEVE writes its results"
                " into a folder of their own, never into a dataset. Choose a path outside it"
            )
        if ancestor.name.startswith("datasets--") and (ancestor / "snapshots").is_dir():
            raise ConfigError(
                f"{flag} {given} is inside the Hugging Face cache folder {ancestor}; choose a"
                " path outside the cache"
            )
    for cache, source in hub_cache_dirs():
        if any(p == cache or cache in p.parents for p in {real, written or real}):
            raise ConfigError(
                f"{flag} {given} is inside the Hugging Face hub cache {cache} ({source}), which"
                " only the hub's own tools write; choose a path outside the cache"
            )


def _check_against_inputs(
    out: str | os.PathLike[str],
    flag: str,
    inputs: Iterable[str | os.PathLike[str] | None],
    input_files: Iterable[str | os.PathLike[str] | None] = (),
    *,
    files_may_be_inside: bool = True,
) -> None:
    """Refuse an output that is, is inside, or contains the storage of an input."""
    for given in inputs:
        if given is None:
            continue
        hit = overlaps(out, input_locations(given))
        if hit is None:
            continue
        how, loc = hit
        shown = f"{loc.path}" if str(loc.path) == str(given) else f"{loc.path} (part of {given})"
        if how == "is":
            msg = f"{flag} {out} is the input dataset itself ({shown})"
        elif how == "inside":
            msg = f"{flag} {out} is inside the input dataset {shown}"
        else:
            msg = f"{flag} {out} contains the input dataset {shown}"
        raise ConfigError(msg + "; SIEVE never writes into its input. Choose a path outside it")
    for given in input_files:
        if given is None:
            continue
        hit = overlaps(out, input_locations(given, walk=False))
        if hit is None:
            continue
        how, _ = hit
        if how == "is":
            raise ConfigError(
                f"{flag} {out} would overwrite the input file {given}; choose another {flag}"
            )
        if how == "contains" and not files_may_be_inside:
            raise ConfigError(
                f"{flag} {out} contains the input file {given}, which replacing {out} would"
                " delete; choose another directory"
            )


def _check_path_usable(real: Path, given: str | os.PathLike[str], flag: str) -> None:
    path = Path(given).expanduser()
    if path.is_symlink() and not path.exists():
        raise ConfigError(
            f"{flag} {given} is a symlink to {os.readlink(path)}, which does not exist (or a"
            " symlink loop); remove the link or choose another path"
        )
    try:
        real.exists()
    except OSError as exc:
        raise ConfigError(f"{flag} {given}: {exc.strerror}; choose another path") from None


# -- run folders ------------------------------------------------------------------------------


def _top_entries(directory: Path) -> list[str]:
    """The names in ``directory``, less a lock file of SIEVE's (a run in progress)."""
    try:
        names = sorted(p.name for p in directory.iterdir())
    except OSError:
        return []
    if LOCK in names and _is_lock_file(directory / LOCK):
        names.remove(LOCK)
    return names


def check_run_output(
    out: str | os.PathLike[str],
    *,
    command: str = "select",
    inputs: Iterable[str | os.PathLike[str] | None] = (),
    input_files: Iterable[str | os.PathLike[str] | None] = (),
    writes: Sequence[str] = (),
    flag: str = "--out",
) -> Path:
    """Check a run folder that ``command`` writes the named files ``writes`` into.

    ``inputs`` are the dataset folders the command reads, ``input_files`` the other files.
    The folder must be new, empty, or a run folder of the same command; a file it would
    write must not be a user's file. Raises :class:`ConfigError` before any work.
    """
    real = real_path(out)
    _check_path_usable(real, out, flag)
    if real.exists() and not real.is_dir():
        raise ConfigError(
            f"{flag} {out} is an existing file; {flag} names a directory. Choose another path"
        )
    _check_against_inputs(real, flag, inputs, input_files)
    _check_not_in_foreign_dataset(real, flag, out, _written(out))
    for given in input_files:
        if given is None:
            continue
        src = real_path(given)
        for name in writes:
            if real_path(real / name) == src:
                raise ConfigError(
                    f"{flag} {out} would overwrite the input file {given}; choose another {flag}"
                )
    if not real.is_dir():
        return Path(out)
    marker = read_marker(real)
    present = [n for n in _top_entries(real) if n != MARKER]
    if marker is None:
        if present:
            raise ConfigError(
                f"{flag} {out} already holds files SIEVE did not write ({', '.join(present[:3])}"
                f"{', ...' if len(present) > 3 else ''}); SIEVE writes into a new or empty"
                " folder only. Choose another path"
            )
        return Path(out)
    if marker.kind != "run" or marker.command != command:
        what = f"`sieve {marker.command}`"
        raise ConfigError(
            f"{flag} {out} holds the output of {what}; `sieve {command}` writes its own folder."
            " Choose another path (or delete that folder first)"
        )
    ours = set(marker.entries)
    for name in writes:
        if name in present and name not in ours:
            raise ConfigError(
                f"{flag} {out}: {name} there was not written by SIEVE; move it away or choose"
                " another path"
            )
    return Path(out)


@dataclass
class RunDir:
    """A run folder being written: what the previous run left, for :func:`finish_run_dir`."""

    path: Path
    command: str
    previous: dict[str, tuple[int, int]]  # entry -> (inode, mtime_ns) at the start


def _stamp(path: Path) -> tuple[int, int] | None:
    try:
        st = path.lstat()
    except OSError:
        return None
    return (st.st_ino, st.st_mtime_ns)


def prepare_run_dir(
    out: str | os.PathLike[str], command: str, writes: Sequence[str] = ()
) -> RunDir:
    """Create (or reopen) the run folder, take its lock (:func:`lock_run_dir`), list
    ``writes`` in its marker and drop stale temporaries.

    The marker lists the names before anything is written, so that a run killed midway
    leaves only files SIEVE knows as its own. :func:`finish_run_dir` gives the lock up.
    """
    path = Path(out)
    path.mkdir(parents=True, exist_ok=True)
    lock_run_dir(path, command)
    marker = read_marker(path)
    if marker is None:
        present = [n for n in _top_entries(path) if n != MARKER]
        if present:  # the folder filled between the check and now
            raise ConfigError(f"{out} already holds files SIEVE did not write; choose another path")
        marker = Marker("run", command, [])
    previous = {}
    for name in marker.entries:
        stamp = _stamp(path / name)
        if stamp is not None:
            previous[name] = stamp
    marker.entries = sorted(set(marker.entries) | set(writes))
    write_marker(path, marker)
    remove_stale_temps(path)
    return RunDir(path, command, previous)


def claim(directory: str | os.PathLike[str], names: Iterable[str], command: str = "select") -> None:
    """List ``names`` in ``directory``'s marker before they are written there.

    A folder without a marker is claimed only when it is new or empty; a name that exists
    but is not SIEVE's is refused (a user's file is never replaced).
    """
    path = Path(directory)
    path.mkdir(parents=True, exist_ok=True)
    marker = read_marker(path)
    present = set(_top_entries(path)) - {MARKER}
    if marker is None:
        if present and not all(parse_temp_name(n) for n in present):
            shown = ", ".join(sorted(present)[:3])
            raise ConfigError(
                f"{path} already holds files SIEVE did not write ({shown}); SIEVE writes into"
                " a new or empty folder only. Choose another path"
            )
        marker = Marker("run", command, [])
    new = [n for n in names if n not in marker.entries]
    if not new:
        return
    for name in new:
        if name in present:
            raise ConfigError(
                f"{path / name} was not written by SIEVE; move it away or choose another folder"
            )
    marker.entries = sorted(set(marker.entries) | set(new))
    write_marker(path, marker)


def finish_run_dir(run: RunDir, keep: Iterable[str] = RESUMABLE) -> list[str]:
    """After a successful run: remove what the previous run wrote and this one did not
    rewrite (a stale report, another method's tables), except the resumable caches, and
    record what the folder now holds. Returns the names removed."""
    marker = read_marker(run.path) or Marker("run", run.command, [])
    keep = set(keep)
    removed = []
    for name, stamp in run.previous.items():
        if name in keep or name == MARKER:
            continue
        target = run.path / name
        if _stamp(target) == stamp:  # untouched by this run: the previous run's file
            remove_tree(target)
            removed.append(name)
            logger.info("removed %s, left by the previous run in this folder", target)
    present = set(_top_entries(run.path))
    marker.entries = sorted(n for n in marker.entries if n in present and n not in removed)
    write_marker(run.path, marker)
    unlock_run_dir(run.path)
    return removed


def invalidate(directory: str | os.PathLike[str], names: Iterable[str]) -> list[str]:
    """Remove, in the order given, those of ``names`` that ``directory``'s marker lists
    (files SIEVE wrote there; anything else is left alone). Returns the names removed.

    A rerun calls this before it moves the first new file in: the previous run's
    ``selection.json`` goes first, so that no instant shows it beside a new file.
    """
    path = Path(directory)
    marker = read_marker(path)
    if marker is None:
        return []
    listed = set(marker.entries)
    removed = []
    for name in dict.fromkeys(names):
        target = path / name
        if name in listed and name != MARKER and (target.exists() or target.is_symlink()):
            remove_tree(target)
            removed.append(name)
    return removed


# -- single-file outputs ----------------------------------------------------------------------


def _has_signature(path: Path, signature: bytes | None) -> bool:
    if signature is None:
        return False
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError:
        return False
    return signature in head


def check_file_output(
    out: str | os.PathLike[str],
    *,
    inputs: Iterable[str | os.PathLike[str] | None] = (),
    input_files: Iterable[str | os.PathLike[str] | None] = (),
    overwrite: bool = False,
    signature: bytes | None = None,
    flag: str = "--out",
) -> Path:
    """Check an output that is a single file (``sieve report --out report.html``).

    An existing file is replaced only with ``overwrite`` and only if it is SIEVE's: listed
    in its folder's marker, or holding ``signature`` (what SIEVE writes into every such
    file) in its first 4 KB. Returns the path to write, every symlink resolved (a link
    given as ``out`` is followed: its target is checked and replaced, the link stays).
    """
    real = real_path(out)
    _check_path_usable(real, out, flag)
    if real.is_dir():
        raise ConfigError(f"{flag} {out} is a directory; {flag} names a file here")
    _check_against_inputs(real, flag, inputs, input_files)
    _check_not_in_foreign_dataset(real.parent, flag, out, _written(out).parent)
    if real.exists() and not _listed_in_run(real):
        if not _has_signature(real, signature):
            raise ConfigError(
                f"{flag} {out} exists and was not written by SIEVE; SIEVE never replaces a"
                " user's file. Choose another path"
            )
        if not overwrite:
            raise ConfigError(
                f"{flag} {out} already exists; pass --overwrite to replace it (or choose"
                " another path)"
            )
    return real


def _listed_in_run(path: Path) -> bool:
    marker = read_marker(path.parent)
    return marker is not None and marker.kind == "run" and path.name in marker.entries


# -- dataset outputs --------------------------------------------------------------------------


def _foreign_files(root: Path, marker: Marker) -> list[str]:
    listed = set(marker.entries)
    foreign = []
    for folder, dirs, files in os.walk(root):
        rel_folder = Path(folder).relative_to(root)
        for name in files + [d for d in dirs if (Path(folder) / d).is_symlink()]:
            rel = (rel_folder / name).as_posix()
            if rel == MARKER:
                continue
            if rel not in listed:
                foreign.append(rel)
        if len(foreign) > 3:
            break
    return foreign


def check_replaceable_dataset(root: str | os.PathLike[str], flag: str = "--out") -> None:
    """Refuse to replace ``root`` unless it is empty or a dataset SIEVE wrote, unchanged."""
    path = Path(root)
    if not path.is_dir() or not any(path.iterdir()):
        return
    marker = read_marker(path)
    if marker is None:
        raise ConfigError(
            f"{flag} {root} exists and was not written by SIEVE (it has no valid {MARKER});"
            " --overwrite only replaces SIEVE's own output. Remove it yourself or choose"
            " another path"
        )
    if marker.kind != "dataset":
        raise ConfigError(
            f"{flag} {root} holds a `sieve {marker.command}` run, not a dataset SIEVE wrote;"
            " --overwrite only replaces a dataset from `sieve export` / `sieve generate`."
            " Choose another path"
        )
    foreign = _foreign_files(path, marker)
    if foreign:
        raise ConfigError(
            f"{flag} {root} holds files SIEVE did not write ({', '.join(foreign[:3])}); "
            "--overwrite would delete them. Move them away or choose another path"
        )


def check_dataset_output(
    out: str | os.PathLike[str],
    *,
    inputs: Iterable[str | os.PathLike[str] | None] = (),
    input_files: Iterable[str | os.PathLike[str] | None] = (),
    overwrite: bool = False,
    flag: str = "--out",
) -> Path:
    """Check the root of a dataset that a command writes as a whole (``export``, ``generate``).

    The folder is replaced as a whole, so it must not contain any input file either. An
    existing folder needs ``overwrite`` and must be a SIEVE dataset holding only the files
    its marker lists (:func:`check_replaceable_dataset`). What killed runs of the same
    output left beside it is cleared first (:func:`remove_stale_temps`).

    Returns the path to write: ``out`` with every symlink resolved. A symlink given as
    ``out`` is followed, never replaced: its target is checked and written, the link stays.
    """
    real = real_path(out)
    _check_path_usable(real, out, flag)
    if real.exists() and not real.is_dir():
        raise ConfigError(f"{flag} {out} is an existing file; {flag} names a new dataset directory")
    _check_against_inputs(real, flag, inputs, input_files, files_may_be_inside=False)
    _check_not_in_foreign_dataset(real.parent, flag, out, _written(out).parent)
    # first, so that an export an interrupted --overwrite moved aside is back before the
    # checks below look at what is there
    remove_stale_temps(real.parent, names=[real.name], dirs_only=True)
    if real.is_dir() and read_marker(real) is None:
        _check_not_in_foreign_dataset(real, flag, out)  # another dataset: name it as one
    if real.is_dir():
        if not overwrite:
            raise ConfigError(
                f"{flag} {out} already exists; choose another path or pass --overwrite"
                " (which replaces only a dataset SIEVE wrote)"
            )
        check_replaceable_dataset(real, flag)
    return real


# -- stale temporaries ------------------------------------------------------------------------


def _is_sieve_temp_dir(path: Path) -> bool:
    return (
        (path / TEMP_SENTINEL).is_file()
        or read_marker(path) is not None
        or (path / "old" / MARKER).is_file()
    )


def remove_stale_temps(
    directory: str | os.PathLike[str],
    *,
    names: Sequence[str] | None = None,
    dirs_only: bool = False,
) -> list[Path]:
    """Remove SIEVE temporaries in ``directory`` that killed runs left.

    Only names of the full form ``.NAME.tmp-PID-RANDOM`` / ``.NAME.old-PID-RANDOM`` whose
    process is gone are considered, and only for the output names ``names`` (by default:
    the entries of ``directory``'s marker, and nothing in a folder without one). A
    temporary folder must hold SIEVE's sentinel or marker. A left-over ``.NAME.old-*``
    (the previous dataset, moved aside while ``--overwrite`` put the new one in place) is
    moved back if ``NAME`` is missing. Returns what was removed.
    """
    directory = Path(directory)
    if not directory.is_dir():
        return []
    if names is None:
        marker = read_marker(directory)
        if marker is None:
            return []
        names = [*marker.entries, MARKER, "sieve"]  # "sieve": write_selection's staging folder
    stems = {temp_stem(n): n for n in names}
    removed: list[Path] = []
    for entry in sorted(directory.iterdir()):
        info = parse_temp_name(entry.name)
        if info is None or info[0] not in stems:
            continue
        stem, kind, pid = info
        if process_alive(pid) or entry.is_symlink():
            continue
        is_dir = entry.is_dir()
        if is_dir and not _is_sieve_temp_dir(entry):
            # a run killed between creating its temporary folder and writing the sentinel
            # leaves it empty: removing an empty folder loses nothing
            with contextlib.suppress(OSError):
                entry.rmdir()
                removed.append(entry)
                logger.info("removed %s, left by an interrupted run", entry)
            continue
        if not is_dir and dirs_only:
            continue
        target = directory / stems[stem]
        if kind == "old" and is_dir and not target.exists():
            previous = entry / "old"
            if previous.is_dir():
                os.replace(previous, target)
                logger.warning("restored %s from %s (an interrupted --overwrite)", target, entry)
        remove_tree(entry)
        removed.append(entry)
        logger.info("removed %s, left by an interrupted run", entry)
    return removed

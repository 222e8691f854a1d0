"""Where an input really lives: the storage a command must not write into.

A dataset path is only a name for its storage. The same files can be reached through a
symlinked folder (``data/`` linked to another disk), a bind mount, or the Hugging Face
cache, whose ``snapshots/<sha>/`` files are links into ``blobs/``. :func:`input_locations`
collects, for one input, every real location it occupies:

- the real path of its root, and of every symlink target found inside it;
- for a dataset in the Hugging Face cache, the whole ``datasets--owner--name`` folder
  (``blobs/``, ``refs/`` and ``snapshots/``).

:func:`overlaps` then compares an output with those locations both by real path and by
device and inode number, so that a bind mount (one folder, two paths) is recognised too.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Location", "input_locations", "overlaps", "real_path"]

# A walk of an input stops looking for symlinks after this many entries: a v2.1 dataset
# of 100K episodes with two cameras has about 300K files (well under a second).
_MAX_WALK = 2_000_000


@dataclass(frozen=True)
class Location:
    """One real place an input occupies: a directory (with all below it) or a file."""

    path: Path
    is_dir: bool
    identity: tuple[int, int] | None  # (st_dev, st_ino)
    label: str  # what the user gave, for messages


def real_path(path: str | os.PathLike[str]) -> Path:
    """The absolute path with every symlink resolved (also for a path that does not exist)."""
    return Path(os.path.realpath(Path(path).expanduser()))


def _identity(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except (OSError, ValueError):
        return None
    return (st.st_dev, st.st_ino)


def _symlink_targets(root: Path) -> Iterator[Path]:
    """Real targets of the symlinks under ``root`` (not following linked folders twice)."""
    seen = 0
    stack = [root]
    while stack:
        folder = stack.pop()
        try:
            entries = list(os.scandir(folder))
        except OSError:
            continue
        for entry in entries:
            seen += 1
            if seen > _MAX_WALK:
                return
            try:
                if entry.is_symlink():
                    yield real_path(entry.path)
                elif entry.is_dir(follow_symlinks=False):
                    stack.append(Path(entry.path))
            except OSError:
                continue


def _hub_repo_folder(path: Path) -> Path | None:
    """``<cache>/datasets--owner--name`` when ``path`` is inside such a folder."""
    for candidate in (path, *path.parents):
        if candidate.name.startswith("datasets--") and (
            (candidate / "snapshots").is_dir() or (candidate / "blobs").is_dir()
        ):
            return candidate
    return None


def input_locations(given: str | os.PathLike[str], *, walk: bool = True) -> list[Location]:
    """Every real location the input ``given`` (a dataset folder or a file) occupies."""
    label = str(given)
    path = Path(given).expanduser()
    places: list[Path] = [real_path(path)]
    for base in (Path(os.path.abspath(path)), real_path(path)):
        repo = _hub_repo_folder(base)
        if repo is not None:
            places.append(real_path(repo))
    if walk and places[0].is_dir():
        places.extend(_symlink_targets(places[0]))
    out: list[Location] = []
    folders: list[Path] = []
    # shortest first, so that a place inside a folder already listed is dropped
    for place in sorted(set(places), key=lambda p: len(p.parts)):
        if any(place == f or f in place.parents for f in folders):
            continue
        is_dir = place.is_dir()
        if is_dir:
            folders.append(place)
        out.append(Location(place, is_dir, _identity(place), label))
    return out


def _chain(path: Path) -> list[tuple[Path, tuple[int, int] | None]]:
    """``path`` and each of its ancestors that exist, with their identities."""
    return [(p, _identity(p)) for p in (path, *path.parents) if p.exists()]


def overlaps(
    out: str | os.PathLike[str], locations: Iterable[Location]
) -> tuple[str, Location] | None:
    """How the output ``out`` meets an input location: ``("is", loc)``, ``("inside", loc)``,
    ``("contains", loc)``, or None when it is apart from all of them."""
    real = real_path(out)
    out_chain = _chain(real)
    out_ids = {ident for _, ident in out_chain if ident is not None}
    own_id = _identity(real)
    for loc in locations:
        if real == loc.path or (own_id is not None and own_id == loc.identity):
            return "is", loc
        if loc.is_dir and (loc.path in real.parents or (loc.identity in out_ids)):
            return "inside", loc
        if real in loc.path.parents:
            return "contains", loc
        if (
            own_id is not None
            and real.is_dir()
            and any(ident == own_id for _, ident in _chain(loc.path)[1:])
        ):
            return "contains", loc
    return None

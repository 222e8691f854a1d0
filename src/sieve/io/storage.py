"""Where an input really lives: the storage a command must not write into.

A dataset path is only a name for its storage. The same files can be reached through a
symlinked folder (``data/`` linked to another disk), a bind mount, or the Hugging Face
cache, whose ``snapshots/<sha>/`` files are links into ``blobs/``. :func:`input_locations`
collects, for one input, every real location it occupies:

- the real path of its root, and of every symlink target found inside it;
- for a dataset in the Hugging Face cache, the whole ``datasets--owner--name`` folder
  (``blobs/``, ``refs/`` and ``snapshots/``);
- for a LeRobot dataset whose ``meta/info.json`` path templates (``data_path``,
  ``video_path``) reach outside its folder, every file those templates match, resolved.

:func:`hub_cache_dirs` names the Hugging Face hub cache folders themselves, which no
output may be inside.

:func:`overlaps` then compares an output with those locations both by real path and by
device and inode number, so that a bind mount (one folder, two paths) is recognised too.
"""

from __future__ import annotations

import glob
import json
import os
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Location", "hub_cache_dirs", "input_locations", "overlaps", "real_path"]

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


def hub_cache_dirs() -> list[tuple[Path, str]]:
    """The Hugging Face hub cache folders (real paths), each with where it comes from:
    ``HF_HUB_CACHE`` (or the older ``HUGGINGFACE_HUB_CACHE``), ``HF_HOME/hub``, and the
    default ``~/.cache/huggingface/hub`` (under ``XDG_CACHE_HOME`` when that is set)."""
    env = os.environ
    named: list[tuple[str, str]] = []
    for var in ("HF_HUB_CACHE", "HUGGINGFACE_HUB_CACHE"):
        if env.get(var):
            named.append((env[var], var))
    if env.get("HF_HOME"):
        named.append((os.path.join(env["HF_HOME"], "hub"), "HF_HOME/hub"))
    if env.get("XDG_CACHE_HOME"):
        named.append((os.path.join(env["XDG_CACHE_HOME"], "huggingface", "hub"), "XDG_CACHE_HOME"))
    named.append(("~/.cache/huggingface/hub", "the default cache"))
    out: dict[Path, str] = {}
    for text, source in named:
        out.setdefault(real_path(text), source)
    return list(out.items())


_FIELD = re.compile(r"\{[^{}]*\}")


def _template_files(root: Path) -> Iterator[Path]:
    """Real paths of the files a LeRobot dataset's path templates match outside ``root``
    (the reader refuses such a dataset; until then its files are its storage too)."""
    try:
        doc = json.loads((root / "meta" / "info.json").read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return
    if not isinstance(doc, dict):
        return
    seen = 0
    for key in ("data_path", "video_path"):
        template = doc.get(key)
        if not isinstance(template, str) or not template or "\0" in template:
            continue
        pattern = os.path.normpath(os.path.join(root, _FIELD.sub("*", template)))
        static = Path(pattern.split("*", 1)[0])
        if real_path(static) == root or root in real_path(static).parents:
            continue  # inside the dataset: its root covers it
        for match in glob.iglob(glob.escape(pattern).replace("[*]", "*")):
            seen += 1
            if seen > _MAX_WALK:
                return
            yield real_path(match)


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
        places.extend(_template_files(places[0]))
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

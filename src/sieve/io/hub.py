"""DATASET given as a Hugging Face repo id (``owner/name`` or ``owner/name@revision``).

A repo id resolves to the snapshot directory of that dataset repo in the local Hugging Face
hub cache, the one lerobot and ``huggingface-cli download`` fill
(``$HF_HUB_CACHE``, else ``$HF_HOME/hub``, else ``~/.cache/huggingface/hub``)::

    <cache>/datasets--<owner>--<name>/refs/<revision>          (holds the commit sha)
    <cache>/datasets--<owner>--<name>/snapshots/<sha>/...      (the files)

Nothing touches the network unless ``allow_download=True`` (``--allow-download``): then a
repo that is not cached is downloaded with :func:`huggingface_hub.snapshot_download`, with
its progress bars. A local path that exists always wins over a repo id of the same spelling.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from sieve._deps import require
from sieve.errors import ConfigError, DatasetFormatError

__all__ = ["DatasetSource", "hub_cache_dir", "looks_like_repo_id", "parse_repo_id", "resolve"]

# owner and name as the hub allows them; the revision is a branch, tag or commit sha
_NAME = r"[A-Za-z0-9][A-Za-z0-9._-]*"
_REPO_ID = re.compile(rf"^(?P<repo>{_NAME}/{_NAME})(?:@(?P<revision>[A-Za-z0-9._/-]+))?$")


@dataclass(frozen=True)
class DatasetSource:
    """Where a DATASET argument points: the local directory, and the repo id if it was one."""

    path: Path
    repo_id: str | None = None
    revision: str | None = None

    @property
    def label(self) -> str:
        """``owner/name@revision`` for a repo id, else the path."""
        if self.repo_id is None:
            return str(self.path)
        return self.repo_id + (f"@{self.revision}" if self.revision else "")


def looks_like_repo_id(text: str) -> bool:
    """True when ``text`` is spelled like ``owner/name`` or ``owner/name@revision``."""
    if text.startswith((".", "/", "~")) or text.endswith("/") or "\\" in text:
        return False
    return _REPO_ID.match(text) is not None and not text.split("/", 1)[1].startswith(".")


def parse_repo_id(text: str) -> tuple[str, str | None]:
    """``"owner/name@rev"`` -> ``("owner/name", "rev")``; the revision is None if not given."""
    m = _REPO_ID.match(text)
    if m is None or not looks_like_repo_id(text):
        raise ConfigError(
            f"{text!r} is not a Hugging Face repo id (owner/name or owner/name@revision)"
        )
    revision = m.group("revision")
    if revision is not None and any(p in ("", ".", "..") for p in revision.split("/")):
        # the revision names a file under the cache's refs/: it may not climb out of it
        raise ConfigError(
            f"{text!r}: the revision {revision!r} is not a branch, tag or commit (it holds an"
            " empty, '.' or '..' part); write owner/name@main, a tag or a commit sha"
        )
    return m.group("repo"), revision


def hub_cache_dir() -> Path:
    """The hub cache, read from the environment now (``HF_HUB_CACHE``, ``HF_HOME``)."""
    if os.environ.get("HF_HUB_CACHE"):
        return Path(os.environ["HF_HUB_CACHE"]).expanduser()
    if os.environ.get("HF_HOME"):
        return Path(os.environ["HF_HOME"]).expanduser() / "hub"
    xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join("~", ".cache")
    return Path(xdg).expanduser() / "huggingface" / "hub"


def resolve(arg: str | os.PathLike[str], *, allow_download: bool = False) -> DatasetSource:
    """The local directory a DATASET argument names.

    An existing path is returned as it is. Otherwise an ``owner/name[@revision]`` argument
    is looked up in the hub cache (never the network unless ``allow_download``); any other
    argument is returned as a path (the reader then says it does not exist).
    """
    text = os.fspath(arg)
    path = Path(text).expanduser()
    if path.exists() or not looks_like_repo_id(text):
        return DatasetSource(path)
    repo_id, revision = parse_repo_id(text)
    offline = os.environ.get("HF_HUB_OFFLINE", "").strip().lower() in ("1", "true", "yes", "on")
    if allow_download and offline:
        raise ConfigError(
            f"--allow-download was given for {text!r}, but HF_HUB_OFFLINE is set, which forbids"
            " every download; unset HF_HUB_OFFLINE (or download the repo where the network is"
            " allowed and copy the cache)"
        )
    _check_cache_entry(hub_cache_dir(), repo_id, revision, text)
    hub = require("huggingface_hub", extra="core", purpose="DATASET given as a repo id")
    errors = require("huggingface_hub.errors", extra="core", purpose="DATASET as a repo id")
    cache = hub_cache_dir()
    try:
        local = hub.snapshot_download(
            repo_id,
            repo_type="dataset",
            revision=revision,
            cache_dir=cache,
            local_files_only=not allow_download,
        )
    except errors.LocalEntryNotFoundError as exc:
        rev = f" at revision {revision!r}" if revision else ""
        raise DatasetFormatError(
            f"{text!r} is neither a local directory nor a dataset repo in the local Hugging"
            f" Face cache ({cache}){rev}. Download it with --allow-download (or"
            f" `huggingface-cli download --repo-type dataset {repo_id}`), or pass the"
            " directory that holds it"
        ) from exc
    except (errors.RepositoryNotFoundError, errors.RevisionNotFoundError) as exc:
        raise DatasetFormatError(
            f"{text!r}: no such dataset repo or revision on the Hugging Face hub ({exc})"
        ) from exc
    except OSError as exc:  # network failures while downloading
        raise DatasetFormatError(f"{text!r}: download failed ({exc})") from exc
    _check_snapshot_links(Path(str(local)), text)
    return DatasetSource(Path(str(local)), repo_id=repo_id, revision=revision)


_REDOWNLOAD = (
    "download it again: `huggingface-cli download --repo-type dataset {repo}` (or pass"
    " --allow-download)"
)


def _check_cache_entry(cache: Path, repo_id: str, revision: str | None, text: str) -> None:
    """A damaged cache entry (an empty ref) named plainly, with the fix."""
    base = cache / ("datasets--" + repo_id.replace("/", "--"))
    ref = base / "refs" / (revision or "main")
    if ref.is_file():
        try:
            sha = ref.read_text(encoding="utf-8").strip()
        except (OSError, UnicodeDecodeError):
            sha = ""
        if not sha:
            raise DatasetFormatError(
                f"{text!r}: the hub cache entry {ref} is empty (an interrupted download?);"
                " " + _REDOWNLOAD.format(repo=repo_id)
            )
        if not (base / "snapshots" / sha).is_dir():
            raise DatasetFormatError(
                f"{text!r}: {ref} names snapshot {sha}, which is not in the cache {base};"
                " " + _REDOWNLOAD.format(repo=repo_id)
            )


def _check_snapshot_links(snapshot: Path, text: str) -> None:
    """Every file of a cached snapshot must reach its blob."""
    repo = text.split("@", 1)[0]
    for path in snapshot.rglob("*"):
        if path.is_symlink() and not path.exists():
            raise DatasetFormatError(
                f"{text!r}: {path} in the hub cache links to a missing blob"
                f" ({os.readlink(path)}); " + _REDOWNLOAD.format(repo=repo)
            )

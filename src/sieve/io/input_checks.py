"""Checks that a command's inputs belong together, and episode restrictions.

- :func:`parse_episode_spec` reads ``--episodes`` / ``--exclude-episodes`` values
  (``3,5,10-20`` or ``@file`` with one index per line);
- :func:`restrict_reader` applies them to a dataset (a view; the source is not touched);
- :func:`check_features_match_dataset` refuses a ``--features`` table that was not
  computed on the ``DATASET`` given beside it: a different recorded fingerprint, episodes
  the dataset does not have, or dataset episodes the features lack without a record of
  why (``skipped.json`` of ``sieve embed --skip-bad``).
"""

from __future__ import annotations

import json
import logging
import os
import re
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sieve.errors import ConfigError, FeaturesError
from sieve.features.table import FEATURES_METADATA_KEY

if TYPE_CHECKING:
    from sieve.features.stream import StreamedFeatures
    from sieve.features.table import SegmentFeatures
    from sieve.io.protocol import DatasetReader

__all__ = [
    "FEATURES_METADATA_KEY",
    "check_features_match_dataset",
    "features_provenance",
    "parse_episode_ranges",
    "parse_episode_spec",
    "restrict_reader",
    "scan_bad_episodes",
]

logger = logging.getLogger(__name__)


_RANGE = re.compile(r"^(\d+)(?:-(\d+))?$")


#: The largest episode index accepted (an int64 with room to spare).
MAX_EPISODE_INDEX = 2**62


def parse_episode_ranges(text: str, *, flag: str = "--episodes") -> list[tuple[int, int]]:
    """Inclusive ``(low, high)`` ranges from ``"3,5,10-20"`` or ``"@path"`` (one per line).

    Ranges stay ranges: ``0-5000000`` costs two integers, not five million.
    """
    source = text
    if text.startswith("@"):
        path = Path(text[1:])
        if path.is_dir():
            raise ConfigError(
                f"{flag} {text}: {path} is a directory; @FILE names a text file with one"
                " episode index (or range) per line"
            )
        if not path.is_file():
            raise ConfigError(f"{flag} {text}: file {path} does not exist")
        try:
            source = path.read_text(encoding="utf-8-sig")
        except UnicodeDecodeError:
            raise ConfigError(f"{flag} {text}: {path} is not a text file") from None
        except OSError as exc:
            raise ConfigError(f"{flag} {text}: cannot read {path} ({exc.strerror})") from None
    out: list[tuple[int, int]] = []
    for line in source.splitlines() or [""]:
        line = line.split("#", 1)[0]
        for token in line.replace(",", " ").split():
            m = _RANGE.match(token)
            if not m:
                raise ConfigError(
                    f"{flag}: {token!r} is not an episode index or range (e.g. 3,5,10-20)"
                )
            if any(len(g) > 19 for g in m.groups() if g):
                raise ConfigError(f"{flag}: {token!r} is larger than any episode index")
            lo = int(m[1])
            hi = int(m[2]) if m[2] is not None else lo
            if hi > MAX_EPISODE_INDEX:
                raise ConfigError(f"{flag}: {token!r} is larger than any episode index")
            if hi < lo:
                raise ConfigError(f"{flag}: range {token!r} ends before it starts")
            out.append((lo, hi))
    if not out:
        raise ConfigError(f"{flag} {text!r} names no episode")
    return out


def parse_episode_spec(text: str, *, flag: str = "--episodes") -> list[int]:
    """Episode indices from ``"3,5,10-20"`` (ranges inclusive) or ``"@path"`` (one per line).

    Expands the ranges: use :func:`parse_episode_ranges` where they may be huge.
    """
    out: list[int] = []
    for lo, hi in parse_episode_ranges(text, flag=flag):
        if hi - lo > 100_000_000:
            raise ConfigError(f"{flag}: range {lo}-{hi} is too long to list")
        out.extend(range(lo, hi + 1))
    return out


def _merged(ranges: list[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray]:
    """Sorted, non-overlapping ``(lows, highs)`` covering the same indices as ``ranges``."""
    lows: list[int] = []
    highs: list[int] = []
    for lo, hi in sorted(ranges):
        if highs and lo <= highs[-1] + 1:
            highs[-1] = max(highs[-1], hi)
        else:
            lows.append(lo)
            highs.append(hi)
    return np.asarray(lows, dtype=np.int64), np.asarray(highs, dtype=np.int64)


def _in_ranges(values: np.ndarray, ranges: list[tuple[int, int]]) -> np.ndarray:
    """Which of ``values`` fall in any of the inclusive ``ranges``."""
    lows, highs = _merged(ranges)
    slot = np.searchsorted(lows, values, side="right") - 1
    ok = slot >= 0
    inside = np.zeros(values.shape, dtype=bool)
    inside[ok] = values[ok] <= highs[slot[ok]]
    return inside


def _missing_from(have: np.ndarray, ranges: list[tuple[int, int]], limit: int = 10) -> list[int]:
    """Up to ``limit`` indices the ranges name that ``have`` (sorted, unique) lacks."""
    missing: list[int] = []
    for lo, hi in zip(*(a.tolist() for a in _merged(ranges)), strict=True):
        start = int(np.searchsorted(have, lo, side="left"))
        stop = int(np.searchsorted(have, hi, side="right"))
        if stop - start == hi - lo + 1:
            continue  # every index of the range is there
        present = set(have[start:stop].tolist())
        for value in range(lo, hi + 1):
            if value not in present:
                missing.append(value)
                if len(missing) >= limit:
                    return missing
    return missing


def kept_episodes(
    available: Iterable[int],
    *,
    episodes: str | None = None,
    exclude: str | None = None,
    source: str = "the dataset",
) -> list[int]:
    """The episodes of ``available`` that ``--episodes`` keeps and ``--exclude-episodes``
    does not drop, sorted. ``--episodes`` naming an episode ``source`` lacks is an error
    (a typo would otherwise shrink the run silently); excluding one is only logged."""
    have = np.unique(np.fromiter((int(e) for e in available), dtype=np.int64))
    keep = np.ones(have.shape, dtype=bool)
    if episodes is not None:
        wanted = parse_episode_ranges(episodes)
        unknown = _missing_from(have, wanted)
        if unknown:
            raise ConfigError(
                f"--episodes names episode(s) {unknown[:10]} that {source} does not have"
                f" ({len(have)} episodes)"
            )
        keep &= _in_ranges(have, wanted)
    if exclude is not None:
        dropped = parse_episode_ranges(exclude, flag="--exclude-episodes")
        unknown = _missing_from(have, dropped, limit=10)
        if unknown:
            logger.warning("--exclude-episodes: %s are not in %s", unknown[:10], source)
        keep &= ~_in_ranges(have, dropped)
    if not keep.any():
        raise ConfigError(
            f"--episodes / --exclude-episodes leave no episode of {source} to work on"
        )
    kept: list[int] = have[keep].tolist()
    return kept


def restrict_reader(
    reader: DatasetReader,
    *,
    episodes: str | None = None,
    exclude: str | None = None,
) -> DatasetReader:
    """The dataset with only ``--episodes`` and without ``--exclude-episodes`` (a view)."""
    if episodes is None and exclude is None:
        return reader
    keep = kept_episodes(
        reader.episode_indices.tolist(), episodes=episodes, exclude=exclude, source=str(reader.root)
    )
    view = reader.restrict(keep)
    logger.info("working on %d of %d episodes", view.num_episodes, reader.num_episodes)
    return view


def scan_bad_episodes(reader: DatasetReader, *, progress: Any = None) -> dict[int, str]:
    """Episodes that cannot be used, and why: empty, unreadable, or NaN/inf in a column.

    One pass over the numeric columns (``--skip-bad`` of ``segment`` and ``select``);
    the caller restricts the run to the other episodes.
    """
    from sieve.errors import DatasetError

    bad: dict[int, str] = {}
    bar = (
        progress(desc="check episodes", total=reader.num_episodes, unit="ep")
        if progress is not None
        else None
    )
    try:
        for ep in reader.episode_indices.tolist():
            if bar is not None:
                bar.update(1)
            if reader.episode_length(ep) == 0:
                bad[ep] = "empty (0 frames)"
                continue
            try:
                data = reader.read_episode(ep)
            except DatasetError as exc:
                bad[ep] = " ".join(str(exc).split())
                continue
            for column, values in data.items():
                arr = np.asarray(values)
                if arr.dtype.kind == "f" and not np.isfinite(arr).all():
                    frame = int(np.flatnonzero(~np.isfinite(arr.reshape(len(arr), -1)).all(1))[0])
                    bad[ep] = f"column {column!r} holds NaN/inf (first at frame {frame})"
                    break
    finally:
        if bar is not None:
            bar.close()
    for ep, reason in bad.items():
        logger.warning("skipping episode %d: %s", ep, reason)
    return bad


def features_provenance(path: str | os.PathLike[str]) -> dict[str, Any]:
    """What is recorded about how a features parquet was made.

    Looks at the parquet's schema metadata (``sieve embed`` writes the dataset
    fingerprint there) and, beside the file, ``embed.json`` and ``skipped.json``. Returns
    ``{"fingerprint": str | None, "skipped": set[int]}``.
    """
    import pyarrow.parquet as pq

    path = Path(path)
    fingerprint: str | None = None
    try:
        meta = pq.read_schema(path).metadata or {}
    except Exception:  # an unreadable file is reported by the reader itself
        meta = {}
    if FEATURES_METADATA_KEY in meta:
        try:
            fingerprint = json.loads(meta[FEATURES_METADATA_KEY]).get("dataset_fingerprint")
        except (ValueError, AttributeError):
            fingerprint = None
    summary = path.parent / "embed.json"
    if fingerprint is None and summary.is_file():
        try:
            fingerprint = json.loads(summary.read_text()).get("dataset_fingerprint")
        except (ValueError, AttributeError, UnicodeDecodeError):
            fingerprint = None
    skipped: set[int] = set()
    skipped_file = path.parent / "skipped.json"
    if skipped_file.is_file():
        try:
            rows = json.loads(skipped_file.read_text()).get("skipped", [])
            skipped = {int(r["episode_index"]) for r in rows}
        except (ValueError, AttributeError, TypeError, KeyError, UnicodeDecodeError):
            skipped = set()
    return {"fingerprint": fingerprint, "skipped": skipped}


def check_features_match_dataset(
    features: SegmentFeatures | StreamedFeatures,
    reader: DatasetReader,
    *,
    source: str | os.PathLike[str] | None = None,
    force: bool = False,
) -> SegmentFeatures | StreamedFeatures:
    """Refuse features that were not computed on ``reader``'s dataset.

    Returns the features restricted to ``reader``'s episodes (which differ from all of
    the features only when the dataset view is restricted with ``--episodes``).
    """
    where = f"features {source}" if source is not None else "the features"
    info = features_provenance(source) if source is not None else {"fingerprint": None}
    recorded, actual = info.get("fingerprint"), reader.fingerprint()
    if recorded and recorded != actual:
        message = (
            f"{where} were computed on another dataset (fingerprint {recorded}, {reader.root}"
            f" has {actual})"
        )
        if not force:
            raise FeaturesError(
                f"{message}; pass the dataset they were made on, or --force to use them anyway"
            )
        logger.warning("%s; using them anyway (--force)", message)
    feature_eps = np.unique(features.episode_index)
    dataset_eps = np.asarray(reader.episode_indices, dtype=np.int64)
    if reader.restricted_from is None:
        unknown = np.setdiff1d(feature_eps, dataset_eps)
        if unknown.size:
            raise FeaturesError(
                f"{where} hold episode(s) {unknown[:10].tolist()} that {reader.root} does not"
                f" have ({reader.num_episodes} episodes); they were computed on another dataset"
            )
    missing = np.setdiff1d(dataset_eps, feature_eps)
    if missing.size:
        skipped = info.get("skipped") or set()
        unexplained = [int(e) for e in missing if int(e) not in skipped]
        if unexplained:
            raise FeaturesError(
                f"{where} lack {len(unexplained)} episode(s) of {reader.root}"
                f" ({_short(unexplained)}); embed them again, or restrict the run with"
                f" --exclude-episodes {','.join(str(e) for e in unexplained[:5])}"
                + ("..." if len(unexplained) > 5 else "")
            )
        logger.warning(
            "%d episode(s) are not in %s (skipped by sieve embed as unreadable): %s",
            missing.size,
            where,
            _short(missing.tolist()),
        )
    if np.setdiff1d(feature_eps, dataset_eps).size:
        return features.subset(dataset_eps)
    return features


def _short(values: Iterable[int]) -> str:
    items = [int(v) for v in values]
    text = ", ".join(str(v) for v in items[:10])
    return text + (f", ... ({len(items)} in all)" if len(items) > 10 else "")

"""Several datasets in one selection: what a mixture is, and how its budget is split.

A mixture is a list of datasets (LeRobot directories, Hugging Face repo ids, RLDS builder
directories), each selected with its own conventions (gripper signal and polarity, fps,
episode restrictions). This module holds the parts that need no dataset:

- :func:`load_mixture`: a ``mix.toml`` file -> :class:`Mixture`;
- :func:`split_budget`: the mixture's budget -> one episode count per dataset
  (``--dataset-split proportional``: each dataset its share by episode count, with an
  optional floor and cap on its share of the budget, rounded by the largest remainder);
  :func:`budget_shares` gives the exact shares behind it;
- :func:`guaranteed_counts`: what ``--dataset-split exposure`` guarantees each dataset
  before the rest of the budget moves by the exposure objective
  (:mod:`sieve.pipeline.mixture_exposure`);
- :func:`folder_names`: a safe, unique folder name per dataset (its run folder under
  ``--out``).

``proportional`` reproduces a separate ``sieve select`` of each dataset exactly;
``exposure`` does too, each dataset with the count the exposure objective gives it.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

from sieve.errors import ConfigError
from sieve.io.names import bad_component

__all__ = [
    "DATASET_OPTIONS",
    "DATASET_SPLITS",
    "PRIMITIVE_SPACES",
    "RESERVED_NAMES",
    "Mixture",
    "MixtureDataset",
    "budget_shares",
    "dataset_label",
    "folder_names",
    "guaranteed_counts",
    "load_mixture",
    "safe_folder_name",
    "split_budget",
]

#: The ways a mixture's budget is split over its datasets (the first is the default).
DATASET_SPLITS = ("proportional", "exposure")

#: Whether the datasets of an ``exposure`` split share one primitive vocabulary.
PRIMITIVE_SPACES = ("auto", "per-dataset", "shared")

#: The default share of its proportional count each dataset is guaranteed (``exposure``).
DEFAULT_DATASET_FLOOR = 0.5

#: mix.toml per-dataset key -> the ``sieve select`` option (argparse dest) it sets.
DATASET_OPTIONS: dict[str, str] = {
    "gripper": "gripper",
    "gripper_threshold": "gripper_threshold",
    "gripper_invert": "gripper_invert",
    "min_hold": "min_hold",
    "fps": "fps",
    "split": "split",
    "episodes": "episodes",
    "exclude": "exclude_episodes",
    "exclude_episodes": "exclude_episodes",
    "skip_bad": "skip_bad",
    "state": "state",
    "action": "action",
}

#: The keys of a dataset entry that are about the mixture, not the selection.
_MIXTURE_KEYS = ("source", "name", "floor", "cap", "keep_all")

#: Top-level keys of mix.toml.
_TOP_KEYS = ("budget", "dataset_split", "dataset_floor", "primitives", "datasets")

#: Names a dataset's folder may not take: the files beside it, and folder names that would
#: make the run folder look like a dataset.
RESERVED_NAMES = frozenset({"mixture.json", "meta", "data", "videos", "embeddings"})

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")
_VERSION_DIR = re.compile(r"^\d+(\.\d+)*$")
_MAX_NAME = 100


@dataclass(frozen=True)
class MixtureDataset:
    """One dataset of a mixture: where it is and how it is read and selected.

    ``options`` are ``sieve select`` options (argparse dests) that replace the command
    line's for this dataset; ``floor`` and ``cap`` bound its share of the mixture's budget
    (fractions in [0, 1]); ``keep_all`` keeps every episode (counted in the budget).
    """

    source: str
    name: str | None = None
    options: Mapping[str, Any] = field(default_factory=dict)
    floor: float | None = None
    cap: float | None = None
    keep_all: bool = False


@dataclass(frozen=True)
class Mixture:
    """The datasets of a mixture, and the budget, split, dataset floor and primitive space
    a ``mix.toml`` gives (or None)."""

    datasets: tuple[MixtureDataset, ...]
    budget: str | None = None
    dataset_split: str | None = None
    dataset_floor: float | None = None
    primitives: str | None = None


def load_mixture(path: str | Path) -> Mixture:
    """Read a ``mix.toml``: top-level ``budget`` and ``dataset_split`` (optional), and one
    ``[[datasets]]`` table per dataset with ``source`` and the keys of
    :data:`DATASET_OPTIONS`, ``name``, ``floor``, ``cap``, ``keep_all``.

    A relative ``source`` (or ``@file`` episode list) is taken relative to the file's
    folder when it exists there, else as written (a repo id, or a path from the current
    folder).
    """
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"--mixture {path}: cannot read it ({exc})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"--mixture {path} is not valid TOML ({exc})") from exc
    unknown = sorted(set(doc) - set(_TOP_KEYS))
    if unknown:
        raise ConfigError(
            f"--mixture {path}: unknown key {unknown[0]!r}; the file takes "
            f"{', '.join(_TOP_KEYS)} (each dataset as a [[datasets]] table)"
        )
    entries = doc.get("datasets")
    if not isinstance(entries, list) or not entries:
        raise ConfigError(
            f"--mixture {path} lists no datasets; add one [[datasets]] table per dataset, each"
            ' with source = "PATH or owner/name"'
        )
    datasets = tuple(_dataset_entry(e, i, path) for i, e in enumerate(entries))
    budget = doc.get("budget")
    if budget is not None and (isinstance(budget, bool) or not isinstance(budget, int | float)):
        raise ConfigError(f"--mixture {path}: budget must be a number, got {budget!r}")
    split = _choice(doc, "dataset_split", DATASET_SPLITS, path)
    spaces = _choice(doc, "primitives", PRIMITIVE_SPACES, path)
    floor = _share(doc.get("dataset_floor"), "dataset_floor", f"--mixture {path}")
    return Mixture(datasets, None if budget is None else str(budget), split, floor, spaces)


def _choice(doc: Mapping[str, Any], key: str, choices: Sequence[str], path: Path) -> str | None:
    value = doc.get(key)
    if value is not None and value not in choices:
        raise ConfigError(f"--mixture {path}: {key} {value!r} is not one of {', '.join(choices)}")
    return value


def _dataset_entry(entry: object, index: int, path: Path) -> MixtureDataset:
    where = f"--mixture {path}, dataset {index + 1}"
    if not isinstance(entry, dict):
        raise ConfigError(f"{where}: each dataset is a [[datasets]] table")
    unknown = sorted(set(entry) - set(DATASET_OPTIONS) - set(_MIXTURE_KEYS))
    if unknown:
        known = ", ".join([*_MIXTURE_KEYS, *DATASET_OPTIONS])
        raise ConfigError(f"{where}: unknown key {unknown[0]!r}; a dataset takes {known}")
    source = entry.get("source")
    if not isinstance(source, str) or not source:
        raise ConfigError(f'{where}: source = "PATH or owner/name" is missing')
    name = entry.get("name")
    if name is not None and (not isinstance(name, str) or safe_folder_name(name) != name):
        raise ConfigError(
            f"{where}: name {name!r} cannot be a folder name; use letters, digits, '.', '_'"
            " and '-' (not starting with '.'), at most 100 characters"
        )
    if name is not None and name.casefold() in RESERVED_NAMES:
        raise ConfigError(f"{where}: name {name!r} is reserved for the run folder's own files")
    options: dict[str, Any] = {}
    for key, dest in DATASET_OPTIONS.items():
        if key in entry:
            options[dest] = _option_value(key, entry[key], where, path.parent)
    bounds = {key: _share(entry.get(key), key, where) for key in ("floor", "cap")}
    if (
        bounds["floor"] is not None
        and bounds["cap"] is not None
        and bounds["floor"] > bounds["cap"]
    ):
        raise ConfigError(f"{where}: floor {bounds['floor']} is above cap {bounds['cap']}")
    keep_all = entry.get("keep_all", False)
    if not isinstance(keep_all, bool):
        raise ConfigError(f"{where}: keep_all must be true or false, got {keep_all!r}")
    return MixtureDataset(
        source=_local(source, path.parent),
        name=name,
        options=options,
        floor=bounds["floor"],
        cap=bounds["cap"],
        keep_all=keep_all,
    )


_OPTION_TYPES: dict[str, tuple[type, ...]] = {
    "gripper_threshold": (int, float),
    "fps": (int, float),
    "min_hold": (int,),
    "gripper_invert": (bool,),
    "skip_bad": (bool,),
}


def _option_value(key: str, value: Any, where: str, base: Path) -> Any:
    """A dataset option as the ``sieve select`` flag would give it."""
    if key in ("episodes", "exclude", "exclude_episodes"):
        if isinstance(value, list) and all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        ):
            if not value:
                raise ConfigError(f"{where}: {key} is an empty list")
            return ",".join(str(v) for v in value)
        if not isinstance(value, str):
            raise ConfigError(f'{where}: {key} is a list of indices or a string ("0-99,250")')
        if value.startswith("@"):
            return "@" + _local(value[1:], base)
        return value
    types = _OPTION_TYPES.get(key, (str,))
    if (isinstance(value, bool) and bool not in types) or not isinstance(value, types):
        wanted = " or ".join(t.__name__ for t in types)
        raise ConfigError(f"{where}: {key} must be a {wanted}, got {value!r}")
    return float(value) if float in types else value  # type: ignore[arg-type]


def _share(value: Any, key: str, where: str) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value <= 1:
        what = "its proportional count" if key == "dataset_floor" else "the mixture's budget"
        raise ConfigError(f"{where}: {key} is a share of {what} in [0, 1], got {value!r}")
    return float(value)


def _local(source: str, base: Path) -> str:
    candidate = Path(source).expanduser()
    if not candidate.is_absolute() and (base / candidate).exists():
        return str(base / candidate)
    return source


# -- the budget split ------------------------------------------------------------------------


def budget_shares(
    sizes: Sequence[int],
    total: int,
    *,
    floors: Sequence[float | None] | None = None,
    caps: Sequence[float | None] | None = None,
    keep_all: Sequence[bool] | None = None,
) -> list[Fraction]:
    """The exact (rational) share of ``total`` episodes of each dataset (``proportional``).

    A ``keep_all`` dataset takes all its episodes; the rest of the budget goes to the other
    datasets in proportion to their episode counts, each share held within ``floor`` and
    ``cap`` (fractions of ``total``) and within the dataset's size: a dataset held at a
    bound keeps it, the others share what is left, again in proportion, until no share
    crosses a bound. The shares sum to ``total``.
    """
    n = len(sizes)
    floors = list(floors) if floors is not None else [None] * n
    caps = list(caps) if caps is not None else [None] * n
    whole = list(keep_all) if keep_all is not None else [False] * n
    if not n or sum(sizes) <= 0:
        raise ConfigError("the mixture has no episodes: nothing to select from")
    kept_whole = sum(s for s, w in zip(sizes, whole, strict=True) if w)
    rest = total - kept_whole
    if rest < 0:
        raise ConfigError(
            f"the datasets marked keep_all hold {kept_whole} episodes, more than the budget of"
            f" {total}; raise --budget or drop keep_all"
        )
    free = [i for i in range(n) if not whole[i]]
    low = {i: min(Fraction(sizes[i]), _bound(floors[i], total, 0)) for i in free}
    high = {i: min(Fraction(sizes[i]), _bound(caps[i], total, sizes[i])) for i in free}
    shares = _bounded_shares(sizes, free, Fraction(rest), low, high)
    return [Fraction(sizes[i]) if whole[i] else shares[i] for i in range(n)]


def split_budget(
    sizes: Sequence[int],
    total: int,
    *,
    floors: Sequence[float | None] | None = None,
    caps: Sequence[float | None] | None = None,
    keep_all: Sequence[bool] | None = None,
) -> list[int]:
    """Episodes per dataset for a mixture budget of ``total`` episodes (``proportional``).

    The exact shares of :func:`budget_shares` rounded by the largest remainder: every
    dataset gets the whole part of its share, and the episodes left go one each to the
    largest fractional parts, the earlier dataset first on a tie. Without bounds the result
    is each dataset's proportional share, and the counts sum to ``total``.
    """
    shares = budget_shares(sizes, total, floors=floors, caps=caps, keep_all=keep_all)
    counts = [math.floor(share) for share in shares]
    left = total - sum(counts)
    order = sorted(range(len(shares)), key=lambda i: (-(shares[i] - counts[i]), i))
    for i in order[:left]:
        counts[i] += 1
    return counts


def guaranteed_counts(
    shares: Sequence[Fraction],
    counts: Sequence[int],
    total: int,
    *,
    dataset_floor: float,
    floors: Sequence[float | None],
    keep_all: Sequence[bool],
) -> list[int]:
    """Episodes each dataset keeps whatever the exposure objective says (``exposure``).

    The rule of the task floors (``--task-floor``): ``dataset_floor`` x the dataset's exact
    proportional share (``shares``, from :func:`budget_shares`), rounded up, and at least
    its own ``floor`` x ``total`` (rounded up), never more than its proportional count
    (``counts``). A ``keep_all`` dataset keeps its count (every episode). With
    ``dataset_floor`` 1 every dataset is guaranteed its proportional count.
    """
    if not 0.0 <= dataset_floor <= 1.0:
        raise ConfigError(f"--dataset-floor must be in [0, 1], got {dataset_floor!r}")
    factor = Fraction(str(dataset_floor))
    out = []
    for share, count, own, whole in zip(shares, counts, floors, keep_all, strict=True):
        if whole:
            out.append(int(count))
            continue
        wanted = max(math.ceil(factor * share), math.ceil(_bound(own, total, 0)))
        out.append(min(int(count), wanted))
    return out


def _bound(share: float | None, total: int, default: int) -> Fraction:
    return Fraction(default) if share is None else Fraction(str(share)) * total


def _bounded_shares(
    sizes: Sequence[int],
    free: list[int],
    rest: Fraction,
    low: dict[int, Fraction],
    high: dict[int, Fraction],
) -> dict[int, Fraction]:
    """Shares of ``rest`` in proportion to ``sizes`` over ``free``, each within its bounds."""
    if sum(low.values(), Fraction(0)) > rest:
        raise ConfigError(
            f"the datasets' floors ask for more than the budget left to them ({rest} episodes);"
            " lower the floors or raise --budget"
        )
    if sum(high.values(), Fraction(0)) < rest:
        raise ConfigError(
            f"the datasets' caps (and sizes) hold fewer episodes than the budget left to them"
            f" ({rest}); raise the caps or lower --budget"
        )
    fixed: dict[int, Fraction] = {}
    while True:
        open_ = [i for i in free if i not in fixed]
        left = rest - sum(fixed.values(), Fraction(0))
        weight = sum(sizes[i] for i in open_)
        if not open_ or weight == 0:
            if left != 0 and open_ == []:
                raise ConfigError("the floors and caps leave no way to spend the budget exactly")
            return {**fixed, **{i: Fraction(0) for i in open_}}
        share = {i: left * sizes[i] / weight for i in open_}
        below = [i for i in open_ if share[i] < low[i]]
        above = [i for i in open_ if share[i] > high[i]]
        if not below and not above:
            return {**fixed, **share}
        for i in below or above:
            fixed[i] = low[i] if below else high[i]


# -- folder names ----------------------------------------------------------------------------


def dataset_label(source: str) -> str:
    """A readable name for a dataset given as ``source``: a folder's name (an RLDS
    ``<name>/<version>`` folder: ``name-version``), or a repo id's name."""
    text = source.rstrip("/\\")
    if not Path(text).expanduser().exists() and re.fullmatch(r"[^/\\]+/[^/\\]+", text):
        return text.split("@", 1)[0].split("/", 1)[1]  # owner/name[@revision]
    path = Path(text).expanduser()
    name = path.name
    if _VERSION_DIR.match(name) and path.parent.name:
        return f"{path.parent.name}-{name}"
    return name


def safe_folder_name(text: str) -> str:
    """``text`` as one plain folder name: runs of characters other than letters, digits,
    ``.``, ``_`` and ``-`` become ``_``, leading dots, dashes and underscores go, at most
    100 characters, and ``dataset`` when nothing is left."""
    name = _UNSAFE.sub("_", text).lstrip("._-")[:_MAX_NAME].rstrip(".")
    if not name or bad_component(name) is not None:
        return "dataset"
    return name


def folder_names(datasets: Sequence[MixtureDataset]) -> list[str]:
    """One folder name per dataset: its ``name``, else :func:`safe_folder_name` of its
    label; a name taken before (compared without case, with :data:`RESERVED_NAMES`) gets
    ``-2``, ``-3``, ... The names given explicitly are placed first."""
    taken = set(RESERVED_NAMES)
    out: list[str | None] = [None] * len(datasets)
    for i, ds in enumerate(datasets):
        if ds.name is not None:
            if ds.name.casefold() in taken:
                raise ConfigError(f"two datasets of the mixture are both named {ds.name!r}")
            taken.add(ds.name.casefold())
            out[i] = ds.name
    for i, ds in enumerate(datasets):
        if out[i] is not None:
            continue
        base = safe_folder_name(dataset_label(ds.source))
        if base.casefold() in RESERVED_NAMES:
            base = f"{base}-dataset"
        name, k = base, 1
        while name.casefold() in taken:
            k += 1
            name = f"{base}-{k}"
        taken.add(name.casefold())
        out[i] = name
    return [name for name in out if name is not None]

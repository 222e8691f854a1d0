"""Declared parameters: what each field of a stage config accepts, said once, beside the field.

A stage config (:mod:`sieve.stages.configs`) declares every field with :func:`param`: its
kind (a whole number, a number, a switch, a name, ...), the interval or the choices it
must lie in, whether None is allowed, its key in ``options=`` / ``--method-opt`` / preset
files, its ``sieve select`` flag and the flag's help line. The idea is scikit-learn's
``_parameter_constraints`` (a small declaration per parameter, checked by one function),
kept in the field's metadata so that a field and its rule cannot be separated.

Everything that needs a rule reads it from the declaration: the config's own check
(:func:`check_declared`, called from ``__post_init__``, whose errors name the field and its
flag), the command line's flags (type, choices, range, help), the ranges ``sieve select``
checks before anything runs, and the keys a preset may set. Adding an option is one field
declared here plus the code of the stage that reads it.

This module imports nothing of SIEVE but :mod:`sieve.errors`: the command line reads it
while it builds its parser.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterator, Mapping
from dataclasses import MISSING, Field, dataclass, field, fields, is_dataclass
from typing import Any, Literal, TypeVar

from sieve.errors import ConfigError

__all__ = [
    "Declared",
    "Interval",
    "Param",
    "build",
    "check_declared",
    "declare",
    "declared",
    "flag_of",
    "flagged",
    "param",
]

#: How a declared value is read: ``int`` (a whole number, not a bool), ``float`` (a finite
#: number), ``bool`` (True or False), ``str`` (a name or a text), ``mapping`` (a dict of
#: JSON-able options), ``ints`` (a non-empty list of whole numbers).
Kind = Literal["int", "float", "bool", "str", "mapping", "ints"]
#: ``value``: the flag takes a value; ``on`` / ``off``: a switch that sets True / False.
Action = Literal["value", "on", "off"]
Closed = Literal["both", "left", "right", "neither"]

_PARAM = "sieve.param"  # the metadata key of a field's declaration


def _number(x: float) -> str:
    """``x`` as a person writes it: whole numbers in full, others short."""
    if isinstance(x, numbers.Integral):
        return str(int(x))
    if float(x).is_integer() and abs(x) < 1e9:
        return str(int(x))
    return f"{x:g}"


@dataclass(frozen=True)
class Interval:
    """The numbers from ``low`` to ``high``; ``closed`` says which ends belong to it."""

    low: float
    high: float
    closed: Closed = "both"

    def __contains__(self, value: object) -> bool:
        number: Any = value
        low_ok = number >= self.low if self.closed in ("both", "left") else number > self.low
        high_ok = number <= self.high if self.closed in ("both", "right") else number < self.high
        return bool(low_ok and high_ok)

    def describe(self) -> str:
        """``>= 0 and < 1``."""
        low = ">=" if self.closed in ("both", "left") else ">"
        high = "<=" if self.closed in ("both", "right") else "<"
        return f"{low} {_number(self.low)} and {high} {_number(self.high)}"


@dataclass(frozen=True)
class Param:
    """The declaration of one stage-config field (see the module docstring)."""

    kind: Kind
    help: str = ""
    """The flag's help line (``sieve select --help``); the default is added to it."""
    interval: Interval | None = None
    """For a number (or each entry of ``ints``): where it must lie."""
    choices: tuple[str, ...] | None = None
    """For a name: the names it may be."""
    none: bool = False
    """None is allowed (it means what the field's docstring says)."""
    key: str | None = None
    """Its name in ``options=``, ``--method-opt``, preset files and ``selection.json``'s
    ``config`` (default: the field's name)."""
    flag: str | None = None
    """The ``sieve select`` flag that sets it, named by its errors."""
    action: Action = "value"
    metavar: str | None = None
    group: str = ""
    """The ``sieve select --help`` group of its flag."""
    cli: bool = True
    """False: the flag is parsed by hand (``--k-range`` sets two fields)."""
    variant: bool = False
    """A variant (``--method``, a preset file) may fix it: the paper's ablations and SIEVE+'s
    options. The field's default is the paper's value."""

    def describe(self) -> str:
        """What the value must be, for an error message."""
        what = {
            "int": "a whole number",
            "float": "a number",
            "bool": "True or False",
            "str": "a text",
            "mapping": "a dict of options",
            "ints": "a non-empty list of whole numbers",
        }[self.kind]
        if self.choices is not None:
            what = "one of " + ", ".join(repr(c) for c in self.choices)
        if self.interval is not None:
            what += (" each " if self.kind == "ints" else " ") + self.interval.describe()
        return what + (" or None" if self.none else "")

    def check(self, label: str, value: Any, where: str = "") -> None:
        """ConfigError naming ``label`` unless ``value`` is what this declaration allows.

        A number of the right kind outside its interval is refused in the words of the
        command line's range check (``k must be >= 1 and <= 100000, got 0``, where the
        command line says ``--k must be ...``); anything else with the whole rule.
        ``where``: appended in brackets (the field, where its option key differs).
        """
        if value is None and self.none:
            return
        tail = f" ({where})" if where else ""
        if not _of_kind(self.kind, value) or (
            self.choices is not None and value not in self.choices
        ):
            raise ConfigError(f"{label} must be {self.describe()}, got {value!r}{tail}")
        if not self._in_bounds(value):
            assert self.interval is not None
            shown = repr(value) if self.kind == "ints" else _number(value)
            what = f"{label} entries" if self.kind == "ints" else label
            raise ConfigError(f"{what} must be {self.interval.describe()}, got {shown}{tail}")

    def _in_bounds(self, value: Any) -> bool:
        if self.choices is not None and value not in self.choices:
            return False
        if self.interval is None:
            return True
        items = list(value) if self.kind == "ints" else [value]
        return all(item in self.interval for item in items)


def _of_kind(kind: Kind, value: Any) -> bool:
    if kind == "bool":
        return isinstance(value, bool)
    if kind == "str":
        return isinstance(value, str) and value != ""
    if kind == "mapping":
        return isinstance(value, Mapping)
    if isinstance(value, bool):
        return False
    if kind == "int":
        return isinstance(value, numbers.Integral)
    if kind == "float":
        return isinstance(value, numbers.Real) and math.isfinite(float(value))
    return (
        isinstance(value, list | tuple)
        and len(value) > 0
        and all(isinstance(v, numbers.Integral) and not isinstance(v, bool) for v in value)
    )


def param(default: Any, **declaration: Any) -> Any:
    """A dataclass field with its :class:`Param` declaration (the keywords of ``Param``)."""
    return field(default=default, metadata=declare(**declaration))


def declare(**declaration: Any) -> dict[str, Param]:
    """A field's metadata holding its :class:`Param` declaration, for a field written with
    ``dataclasses.field`` (one with a ``default_factory``)."""
    return {_PARAM: Param(**declaration)}


@dataclass(frozen=True)
class Declared:
    """A declared field of a config class: its name, key, default and declaration."""

    name: str
    key: str
    default: Any
    param: Param
    owner: str = ""
    """The config class that declares it (``WithinConfig``)."""

    @property
    def where(self) -> str:
        """The field, where its option key differs (``WithinConfig.order`` for ``within``)."""
        return f"{self.owner}.{self.name}" if self.key != self.name else ""

    @property
    def flagged(self) -> str:
        """The key and the flag that sets it (``dedup (--dedup)``), for the cross-field
        rules, which only the config can check."""
        return f"{self.key} ({self.param.flag})" if self.param.flag else self.key

    def check(self, value: Any) -> None:
        """ConfigError unless ``value`` is what the declaration allows; it names the key
        (what ``options=`` and preset files write) and, where that differs, the field."""
        self.param.check(self.key, value, self.where)


T = TypeVar("T")


def _default(f: Field[Any]) -> Any:
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:
        return f.default_factory()
    return MISSING


def declared(cls: type[Any] | Any) -> Iterator[Declared]:
    """The declared fields of a config class (or instance), in their order."""
    if not is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    for f in fields(cls):
        p = f.metadata.get(_PARAM)
        if p is not None:
            owner = cls.__name__ if isinstance(cls, type) else type(cls).__name__
            yield Declared(f.name, p.key or f.name, _default(f), p, owner)


def check_declared(config: Any) -> None:
    """Check every declared field of ``config`` against its declaration."""
    for d in declared(config):
        d.check(getattr(config, d.name))


def _find(cls: type[Any] | Any, name: str) -> Declared:
    for d in declared(cls):
        if d.name == name:
            return d
    raise KeyError(f"{name} is not a declared field of {cls!r}")


def flagged(cls: type[Any] | Any, name: str) -> str:
    """The key and flag of field ``name`` of a config class (``quality_budget
    (--quality-budget)``), for the messages of its cross-field rules."""
    return _find(cls, name).flagged


def flag_of(cls: type[Any] | Any, name: str) -> str:
    """The ``sieve select`` flag of field ``name`` (its key where it has none)."""
    d = _find(cls, name)
    return d.param.flag or d.key


def build(cls: type[T], options: Mapping[str, Any]) -> T:
    """``cls`` from options by key (the keys of :func:`declared`); unknown keys: ConfigError."""
    by_key = {d.key: d.name for d in declared(cls)}
    unknown = sorted(set(options) - set(by_key))
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} option(s) {unknown}; known: {sorted(by_key)}")
    return cls(**{by_key[key]: value for key, value in options.items()})

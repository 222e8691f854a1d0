"""Command-line flags read from the stage configs' declarations (:mod:`sieve.stages.params`).

Every option of a SIEVE selection that has a flag is declared once, with its field, in
:mod:`sieve.stages.configs` (and ``SelectConfig.seed``): its type, choices, range, metavar
and help line. This module turns a declaration into an ``argparse`` argument whose
destination is the option's key, so ``vars(args)`` holds the same names that
``SelectConfig.from_options`` takes, and gives the ranges and flag names that
:func:`sieve.cli._common.check_numeric_options` checks before anything runs.
"""

from __future__ import annotations

import argparse
from typing import Any

from sieve.pipeline.variants import DEFAULT_METHOD, VARIANTS
from sieve.stages.configs import STAGE_CONFIGS
from sieve.stages.params import Declared, Interval, declared

__all__ = [
    "DECLARED_FLAGS",
    "DECLARED_RANGES",
    "add_declared",
    "help_line",
    "selection_flags",
]

_TYPES: dict[str, type] = {"int": int, "float": float, "str": str}


def _shown(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def help_line(d: Declared) -> str:
    """The declaration's help, with the field's default where the flag takes a value, and
    the value the default method fixes where it differs (``--method sieve`` takes the
    field's default, the paper's value)."""
    fixed = VARIANTS[DEFAULT_METHOD].options.get(d.key)
    if d.param.action != "value":
        return d.param.help + (f" (on in {DEFAULT_METHOD})" if fixed is True else "")
    if d.default is None:
        return d.param.help
    if fixed is not None and fixed != d.default:
        return f"{d.param.help} (sieve {_shown(d.default)}, {DEFAULT_METHOD} {_shown(fixed)})"
    return f"{d.param.help} (default {_shown(d.default)})"


def add_declared(parser: argparse.ArgumentParser | argparse._ArgumentGroup, d: Declared) -> None:
    """The flag of one declared field; its destination is the option's key.

    A variant option (one a ``--method`` or preset may fix) defaults to None, so that a
    flag that was given can be told from one that was not; the others default to the
    field's default.
    """
    p = d.param
    if p.flag is None:
        raise ValueError(f"{d.key} has no flag")
    if p.action != "value":
        value = p.action == "on"
        default = None if p.variant else d.default
        parser.add_argument(p.flag, dest=d.key, action="store_const", const=value,
                            default=default, help=help_line(d))  # fmt: skip
        return
    parser.add_argument(
        p.flag,
        dest=d.key,
        type=_TYPES[p.kind],
        choices=list(p.choices) if p.choices is not None else None,
        default=None if p.variant else d.default,
        metavar=p.metavar,
        help=help_line(d),
    )


def selection_flags() -> list[Declared]:
    """Every declared option of a SIEVE selection whose flag is made from its declaration
    (stage by stage, then the seed); ``--k-range`` and ``--encoder`` are written by hand."""
    from sieve.pipeline.config import SelectConfig

    found = [d for cls in STAGE_CONFIGS.values() for d in declared(cls)]
    found += list(declared(SelectConfig))
    return [d for d in found if d.param.flag is not None and d.param.cli]


def _ranges() -> dict[str, Interval]:
    return {d.key: d.param.interval for d in selection_flags() if d.param.interval is not None}


#: Option key (the flag's destination) -> the declared range of its value.
DECLARED_RANGES: dict[str, Interval] = _ranges()
#: Option key -> its flag (for the error messages of the range checks).
DECLARED_FLAGS: dict[str, str] = {d.key: str(d.param.flag) for d in selection_flags()}

"""Range checks shared by the command line and the Python API.

The ranges of a selection's settings are declared once, with their fields, in the stage
configs (:mod:`sieve.stages.configs`); ``sieve select`` reads its flags' ranges from there
(:func:`sieve.cli._common.check_numeric_options`). This module keeps the checks that take a
range as a value: :func:`check_range` (the other commands' numeric flags) and
:func:`check_seed` (the rule of every seed, ``SelectConfig.seed``'s). Light on purpose: the
command line imports it while it builds its parser.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

from sieve.errors import ConfigError
from sieve.stages.configs import SEED_INTERVAL
from sieve.stages.params import Interval

__all__ = ["SEED_RANGE", "as_interval", "check_range", "check_seed"]


#: The range of every seed SIEVE takes (``SelectConfig.seed``'s declaration), as
#: (low, low inclusive, high).
SEED_RANGE: tuple[float, bool, float] = (SEED_INTERVAL.low, True, SEED_INTERVAL.high)


def _number(x: float) -> str:
    """``x`` as a person writes it: whole numbers in full, others short."""
    if isinstance(x, numbers.Integral):
        return str(int(x))
    if float(x).is_integer() and abs(x) < 1e15:
        return str(int(x))
    return f"{x:g}"


def as_interval(limits: Interval | tuple[float, bool, float]) -> Interval:
    """``(low, low inclusive, high)`` (high inclusive) as an :class:`Interval`."""
    if isinstance(limits, Interval):
        return limits
    low, inclusive, high = limits
    return Interval(low, high, "both" if inclusive else "right")


def check_range(name: str, value: Any, limits: Interval | tuple[float, bool, float]) -> None:
    """ConfigError naming ``name`` (an argument or a ``--flag``) unless ``value`` is a
    finite number within ``limits`` (an :class:`Interval` or (low, low inclusive, high))."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ConfigError(f"{name} must be a number, got {value!r}")
    if not isinstance(value, numbers.Integral) and not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number, got {value}")
    interval = as_interval(limits)
    number: Any = value  # an int or a float of some kind, shown as it is
    if number not in interval:
        raise ConfigError(f"{name} must be {interval.describe()}, got {_number(number)}")


def check_seed(seed: Any, name: str = "seed") -> int:
    """``seed`` as an int, or ConfigError: a whole number (not a float or bool) in
    :data:`SEED_RANGE`, the rule of ``--seed``."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise ConfigError(f"{name} must be a whole number {SEED_INTERVAL.describe()}, got {seed!r}")
    check_range(name, seed, SEED_INTERVAL)
    return int(seed)

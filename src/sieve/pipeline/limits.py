"""The ranges of a selection's numeric settings, shared by the CLI and the Python API.

``sieve select`` checks its flags against :data:`CONFIG_RANGES` before anything runs and
:class:`~sieve.pipeline.config.SelectConfig` checks its fields against the same table, so
``--k 0`` and ``sieve.select(..., options={"k": 0})`` are refused by one rule, in the same
words (the flag's name on the command line, the argument's in Python). Light on purpose:
the command line imports it while it builds its parser.
"""

from __future__ import annotations

import math
import numbers
from typing import Any

from sieve.errors import ConfigError

__all__ = ["CONFIG_RANGES", "SEED_RANGE", "check_range", "check_seed"]


#: The range of every seed SIEVE takes: what numpy's legacy seeding and the CLI accept.
SEED_RANGE: tuple[float, bool, float] = (0, True, 2**32 - 1)

#: Allowed ranges of the numeric settings of a selection, by field name (SelectConfig's,
#: or PrimitiveConfig's for the K search): (low, low inclusive, high). ``sieve select``
#: checks its flags against the same table (``sieve.cli._common.NUMERIC_RANGES``), so the
#: command line and the Python API refuse the same values with the same words.
CONFIG_RANGES: dict[str, tuple[float, bool, float]] = {
    "k": (1, True, 100_000),
    "k_candidates": (1, True, 10_000),
    "k_sample": (0.0, False, 1.0),
    "k_sample_min": (0, True, 100_000_000),
    "n_components": (1, True, 100_000),
    "pca_fit_rows": (1, True, 10**12),
    "column_memory_gb": (0.0, True, 1e6),
    "seed": SEED_RANGE,
}


def _number(x: float) -> str:
    """``x`` as a person writes it: whole numbers in full, others short."""
    if isinstance(x, numbers.Integral):
        return str(int(x))
    if float(x).is_integer() and abs(x) < 1e15:
        return str(int(x))
    return f"{x:g}"


def check_range(name: str, value: Any, limits: tuple[float, bool, float]) -> None:
    """ConfigError naming ``name`` (an argument or a ``--flag``) unless ``value`` is a
    finite number within ``limits`` = (low, low inclusive, high)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ConfigError(f"{name} must be a number, got {value!r}")
    if not isinstance(value, numbers.Integral) and not math.isfinite(value):
        raise ConfigError(f"{name} must be a finite number, got {value}")
    low, inclusive, high = limits
    number: Any = value  # an int or a float of some kind, compared as it is
    too_low = number < low if inclusive else number <= low
    if too_low or number > high:
        bound = f"{'>=' if inclusive else '>'} {_number(low)} and <= {_number(high)}"
        raise ConfigError(f"{name} must be {bound}, got {_number(number)}")


def check_seed(seed: Any, name: str = "seed") -> int:
    """``seed`` as an int, or ConfigError: a whole number (not a float or bool) in
    :data:`SEED_RANGE`, the rule of ``--seed``."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        low, _, high = SEED_RANGE
        raise ConfigError(
            f"{name} must be a whole number >= {_number(low)} and <= {_number(high)}, got {seed!r}"
        )
    check_range(name, seed, SEED_RANGE)
    return int(seed)

"""The ``sieve select`` flags are made from the stage configs' declarations: each flag
exists, takes the declared choices, and accepts exactly the values its field accepts, so
the command line and the Python API cannot drift apart (0.3 took ``--dedup 5`` on the
command line and refused it in ``SelectConfig``)."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from sieve.cli import _SUBPARSERS, build_parser
from sieve.cli._common import NUMERIC_RANGES, check_numeric_options
from sieve.cli._declared import selection_flags
from sieve.cli.select_cmd import _select_config
from sieve.errors import ConfigError
from sieve.pipeline.config import SelectConfig, option_keys
from sieve.stages.configs import STAGE_CONFIGS, PrimitiveConfig
from sieve.stages.params import Declared, declared

_RANGED = [d for d in selection_flags() if d.param.interval is not None]


def _select_parser() -> argparse.ArgumentParser:
    build_parser()
    return _SUBPARSERS["select"]


def _parse(*flags: str) -> argparse.Namespace:
    args = _select_parser().parse_args(["--budget", "0.5", "--out", "run", *flags])
    args.dataset = None  # the embedded dataset, as `sieve select` with no DATASET
    return args


def _probes(d: Declared) -> list[float]:
    """Each end of the declared interval and the nearest value outside it."""
    interval = d.param.interval
    assert interval is not None
    if d.param.kind == "int":
        low, high = int(interval.low), int(interval.high)
        return [low - 1, low, low + 1, high - 1, high, high + 1]
    low, high = float(interval.low), float(interval.high)
    return [
        float(np.nextafter(low, -math.inf)),
        low,
        float(np.nextafter(low, math.inf)),
        float(np.nextafter(high, -math.inf)),
        high,
        float(np.nextafter(high, math.inf)),
    ]


def _cli_refusal(d: Declared, value: float) -> str | None:
    """What ``sieve select FLAG=value`` says before anything runs (None: accepted)."""
    try:
        check_numeric_options(_parse(f"{d.param.flag}={value!r}"))
    except ConfigError as exc:
        return str(exc)
    return None


def _field_refusal(d: Declared, value: float) -> str | None:
    """What the field's own check says, in the command line's words: its flag for its key,
    without the field name the API adds where the key differs (None: accepted)."""
    try:
        d.check(value)
    except ConfigError as exc:
        words = str(exc).removesuffix(f" ({d.where})" if d.where else "")
        return words.replace(d.key, str(d.param.flag), 1)
    return None


def test_every_declared_option_is_a_select_flag_with_its_choices() -> None:
    actions = {a.dest: a for a in _select_parser()._actions}
    flags = selection_flags()
    assert len(flags) >= 25
    for d in flags:
        action = actions[d.key]
        assert action.option_strings == [d.param.flag], d.key
        if d.param.choices is not None:
            assert tuple(action.choices or ()) == d.param.choices, d.key
        assert action.help is not None
        assert action.help.startswith(d.param.help), d.key  # the declared help line
    # what the default method fixes is said beside the paper's value
    assert actions["quality"].help is not None
    assert actions["quality"].help.endswith("(sieve 0, sieve-plus 3)")
    # and no select flag sets a SIEVE option that is not declared
    declared_keys = {d.key for d in flags} | {"k_min", "k_max", "encoder"}
    for dest in set(actions) & set(option_keys()):
        assert dest in declared_keys, dest


@pytest.mark.parametrize("d", _RANGED, ids=lambda d: str(d.param.flag))
def test_every_flag_range_equals_its_fields(d: Declared) -> None:
    assert NUMERIC_RANGES[d.key] == d.param.interval
    probes = _probes(d)
    cli = [_cli_refusal(d, v) for v in probes]
    assert cli == [_field_refusal(d, v) for v in probes]
    # the inner neighbours of both ends are allowed, the outer ones refused
    assert cli[2] is None
    assert cli[3] is None
    assert cli[0] is not None
    assert cli[5] is not None


def test_dedup_is_refused_alike_on_the_command_line_and_in_python() -> None:
    with pytest.raises(ConfigError, match=r"--dedup must be >= 0 and < 1, got 5"):
        check_numeric_options(_parse("--dedup", "5"))
    with pytest.raises(ConfigError, match=r"^dedup must be >= 0 and < 1, got 5$"):
        SelectConfig.from_options(dedup=5.0)


def test_k_range_takes_the_ranges_of_k_min_and_k_max() -> None:
    declared_k = {d.name: d for d in declared(PrimitiveConfig)}
    assert declared_k["k_min"].param.flag == declared_k["k_max"].param.flag == "--k-range"
    assert _select_config(_parse("--k-range", "2:40")).primitives.k_max == 40
    with pytest.raises(ConfigError, match=r"^--k-range MIN must be >= 2 and <= 100000, got 1$"):
        _select_config(_parse("--k-range", "1:40"))
    with pytest.raises(ConfigError, match=r"k_max \(--k-range\) must be >= k_min \(9\), got 4"):
        _select_config(_parse("--k-range", "9:4"))


def test_an_option_key_belongs_to_one_stage() -> None:
    keys = [d.key for cls in STAGE_CONFIGS.values() for d in declared(cls)]
    assert len(keys) == len(set(keys))
    assert option_keys() == [*keys, "seed"]


def test_method_opt_takes_the_option_keys_of_a_sieve_method() -> None:
    from sieve.cli.select_cmd import _plan

    opts = ["--method-opt", "k_search=exhaustive", "--method-opt", "dedup=0.25"]
    config = _plan(_parse("--method", "sieve", *opts)).config
    assert config is not None
    assert config.primitives.k_search == "exhaustive"
    assert config.within.dedup == 0.25
    assert config == _plan(_parse("--method", "sieve", "--dedup", "0.25", opts[0], opts[1])).config
    with pytest.raises(ConfigError, match=r"unknown SIEVE option\(s\) \['colour'\]; known: .*"):
        _plan(_parse("--method", "sieve", "--method-opt", "colour=red"))
    with pytest.raises(ConfigError, match=r"^dedup must be >= 0 and < 1, got 5$"):
        _plan(_parse("--method", "sieve", "--method-opt", "dedup=5"))
    with pytest.raises(ConfigError, match=r"--method-opt dedup=0\.25 and --dedup 0\.5 differ"):
        _plan(_parse("--method", "sieve", "--dedup", "0.5", opts[2], opts[3]))
    # an option the method fixes otherwise is refused, as its flag would be
    with pytest.raises(ConfigError, match="--method sieve-plus sets --within"):
        _plan(_parse("--method-opt", "within=random"))

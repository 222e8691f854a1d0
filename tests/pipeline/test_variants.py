"""The variant table (sieve.pipeline.variants) is the one place a SIEVE variant is declared: the
registry, SelectConfig.method_name, the CLI flags and the --method help all follow it."""

from __future__ import annotations

import shlex

import pytest

from sieve.cli import select_cmd
from sieve.methods import available_methods, make_method
from sieve.methods.base import BASELINE_NAMES
from sieve.pipeline.run import SelectConfig
from sieve.pipeline.variants import OPTION_FLAGS, PAPER_VALUES, VARIANTS, as_flags, method_help


def _parser():
    import argparse

    top = argparse.ArgumentParser()
    select_cmd.register(top.add_subparsers())
    return top


def test_every_registered_method_is_a_variant_or_a_baseline() -> None:
    assert available_methods() == sorted({*VARIANTS, *BASELINE_NAMES})
    text = method_help(list(BASELINE_NAMES))
    for name in available_methods():
        assert name in text


def test_options_are_config_fields_with_the_paper_values_as_defaults() -> None:
    defaults = SelectConfig().options()
    assert {o.key for o in OPTION_FLAGS} == set(PAPER_VALUES)
    for name, value in PAPER_VALUES.items():
        assert defaults[name] == value, name
    for variant in VARIANTS.values():
        assert set(variant.options) <= set(PAPER_VALUES)


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_a_variant_is_its_options_in_the_library_and_on_the_command_line(name: str) -> None:
    options = VARIANTS[name].options
    assert SelectConfig.from_options(**options).method_name == name
    method = make_method(name)
    for key, value in options.items():
        assert method.config.options()[key] == value
    # the CLI: --method NAME with its own flags repeated is the same config, no conflict
    flags = shlex.split(as_flags(options))
    args = _parser().parse_args(["select", "--budget", "0.5", "--out", "x", *flags])
    config = select_cmd._select_config(args)
    assert config.method_name == name
    fixed = select_cmd._apply_variant(args, config, options)
    assert fixed == config


def test_a_flag_that_contradicts_the_variant_is_refused() -> None:
    from sieve.errors import ConfigError

    args = _parser().parse_args(
        ["select", "--budget", "0.5", "--out", "x", "--method", "sieve-plus-cross",
         "--task-scope", "--task-floor", "0.3"]
    )  # fmt: skip
    with pytest.raises(ConfigError, match=r"--method sieve-plus-cross sets --task-floor to 0\.5"):
        select_cmd._apply_variant(
            args, select_cmd._select_config(args), VARIANTS["sieve-plus-cross"].options
        )

"""The encoder flags of `sieve embed` and `sieve select`: one definition, one set of names.

``--encoder-batch-size`` is the name on both commands; ``--batch-size`` (the old name on
``sieve embed``) still works there for one release, hidden from ``--help``, and warns.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import pytest

from encoder_helpers import save_tiny_vjepa2
from factories import make_dataset
from sieve.cli import build_parser, main
from sieve.cli._common import encoder_options
from sieve.cli.embed_cmd import encoder_options as embed_encoder_options
from sieve.errors import ConfigError

ENCODER_FLAGS = [
    "--encoder",
    "--encoder-path",
    "--allow-download",
    "--camera",
    "--device",
    "--precision",
    "--encoder-batch-size",
]


def _subparser(name: str) -> argparse.ArgumentParser:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def _actions(name: str) -> dict[str, argparse.Action]:
    return {opt: a for a in _subparser(name)._actions for opt in a.option_strings}


def _vjepa2_args(command: str, *flags: str) -> argparse.Namespace:
    argv = [command, "ds", "--out", "o", "--encoder", "vjepa2", *flags]
    if command == "select":
        argv += ["--budget", "0.5"]
    return build_parser().parse_args(argv)


def test_embed_and_select_define_the_encoder_flags_alike() -> None:
    embed, select = _actions("embed"), _actions("select")
    for flag in ENCODER_FLAGS:
        a, b = embed[flag], select[flag]
        same = ("dest", "default", "choices", "type", "option_strings")
        assert [getattr(a, k) for k in same] == [getattr(b, k) for k in same], flag
        # select's --help keeps one short line per flag (and its own metavars); embed's says more
        assert a.help
        assert b.help
    assert embed["--batch-size"].dest == "encoder_batch_size"
    assert "--batch-size" not in select
    assert "--decode-workers" in embed  # an option of embed's local engine only


@pytest.mark.parametrize("command", ["embed", "select"])
def test_encoder_batch_size_reaches_the_encoder(command: str, caplog) -> None:
    args = _vjepa2_args(command, "--encoder-batch-size", "6")
    with caplog.at_level(logging.WARNING, logger="sieve"):
        opts = encoder_options(args)
    assert opts["batch_size"] == 6
    assert "deprecated" not in caplog.text


def test_embed_batch_size_alias_still_works_and_warns(caplog) -> None:
    args = _vjepa2_args("embed", "--batch-size", "5")
    assert args.encoder_batch_size == 5
    with caplog.at_level(logging.WARNING, logger="sieve"):
        opts = embed_encoder_options(args)
        embed_encoder_options(args)  # the warning is logged once
    assert opts["batch_size"] == 5
    warnings = [r for r in caplog.records if "deprecated" in r.getMessage()]
    assert len(warnings) == 1
    assert warnings[0].name == "sieve"
    assert warnings[0].levelno == logging.WARNING
    assert "--batch-size is deprecated" in warnings[0].getMessage()
    assert "use --encoder-batch-size" in warnings[0].getMessage()


def test_batch_size_alias_is_hidden_from_help() -> None:
    embed = _actions("embed")
    assert embed["--batch-size"].help == argparse.SUPPRESS
    assert "--batch-size, its old name, is deprecated" in str(embed["--encoder-batch-size"].help)
    embed_help = _subparser("embed").format_help()
    assert "[--encoder-batch-size N]" in embed_help
    assert "[--batch-size" not in embed_help
    assert "--batch-size" not in _subparser("select").format_help()


def test_select_refuses_the_embed_only_alias(capsys) -> None:
    with pytest.raises(SystemExit):
        build_parser().parse_args(["select", "--budget", "1", "--out", "o", "--batch-size", "4"])
    assert "unrecognized arguments: --batch-size" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("command", "flag"),
    [
        ("embed", "--encoder-batch-size"),
        ("embed", "--batch-size"),
        ("select", "--encoder-batch-size"),
    ],
)
def test_batch_size_below_one_is_refused(command: str, flag: str) -> None:
    args = _vjepa2_args(command, flag, "0")
    with pytest.raises(ConfigError, match="--encoder-batch-size must be >= 1, got 0"):
        encoder_options(args)


def test_proprio_names_the_new_flag(tmp_path: Path, capsys) -> None:
    root = make_dataset(tmp_path / "ds", n_episodes=2, with_video=False)
    for command, extra in [("embed", []), ("select", ["--budget", "0.5"])]:
        argv = [command, str(root), "--out", str(tmp_path / command), *extra]
        assert main([*argv, "--encoder-batch-size", "4", "--no-progress"]) == 1
        assert "--encoder proprio does not take --encoder-batch-size" in capsys.readouterr().err


def test_embed_runs_with_the_alias_and_logs_the_warning(tmp_path: Path, capsys, caplog) -> None:
    ckpt = save_tiny_vjepa2(tmp_path / "tiny")
    root = make_dataset(tmp_path / "ds", n_episodes=2)
    base = ["embed", str(root), "--encoder", "vjepa2", "--encoder-path", str(ckpt)]
    base += ["--device", "cpu", "--no-progress"]
    with caplog.at_level(logging.WARNING, logger="sieve"):
        assert main([*base, "--out", str(tmp_path / "old"), "--batch-size", "2"]) == 0
    assert "--batch-size is deprecated" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="sieve"):
        assert main([*base, "--out", str(tmp_path / "new"), "--encoder-batch-size", "2"]) == 0
    assert "deprecated" not in caplog.text
    old = (tmp_path / "old" / "features.parquet").read_bytes()
    assert old == (tmp_path / "new" / "features.parquet").read_bytes()

"""Presets: named SIEVE option sets in TOML files, for ``sieve select --preset PATH|NAME``.

A preset fixes some of the selection options of
:data:`sieve.pipeline.variants.OPTION_FLAGS` on top of the paper's method::

    # my-preset.toml
    summary = "sieve-plus whose budget also moves across tasks"

    [options]
    task_scope = true
    scope_text = "auto"
    task_floor = 0.5

The package ships one preset per combination that was measured and kept off the method
list (``sieve-plus-cross``, ``sieve-plus-sqrt``, ...; :func:`preset_names`), so that the
benchmark's stored rows can be reproduced; a path names any other file.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from sieve.errors import ConfigError
from sieve.pipeline.variants import PRESET_FOLDER, PRESET_PACKAGE, preset_names, read_preset_text

__all__ = ["Preset", "load_preset", "preset_names"]


@dataclass(frozen=True)
class Preset:
    """A preset: its name (a shipped one's, or the file's stem), one line on what it is,
    and the options it fixes (SelectConfig fields)."""

    name: str
    summary: str
    options: dict[str, Any] = field(default_factory=dict)


def load_preset(name_or_path: str | os.PathLike[str]) -> Preset:
    """The shipped preset ``NAME``, or the preset file at a path; ConfigError otherwise."""
    text_name = str(name_or_path)
    if text_name in preset_names():
        folder = resources.files(PRESET_PACKAGE).joinpath(PRESET_FOLDER)
        text = folder.joinpath(f"{text_name}.toml").read_text("utf-8")
        name = text_name
    else:
        path = Path(name_or_path)
        if not path.is_file():
            raise ConfigError(
                f"preset {text_name!r} is neither a file nor a shipped preset; shipped:"
                f" {', '.join(preset_names())}"
            )
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"preset {path} cannot be read: {exc}") from None
        name = path.stem
    try:
        variant = read_preset_text(text, name)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    return Preset(name, variant.summary, dict(variant.options))

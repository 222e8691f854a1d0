"""The one table of SIEVE variants and of the selection options a variant may set.

Everything that names a variant or one of these options reads it from here: the method
registry (:mod:`sieve.methods.sieve_method`), :attr:`SelectConfig.method_name`, the
``sieve select`` flags and its ``--method`` help, and the benchmark's cache keys. Adding
a variant is one preset file (a new option is one declared field of a stage config,
:mod:`sieve.stages.configs`, plus the stage code that reads it).

This module holds data only and imports nothing of SIEVE but the stage configs'
declarations (light), so that every layer may read it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sieve.errors import ConfigError
from sieve.stages.configs import STAGE_CONFIGS
from sieve.stages.params import Declared, declared

__all__ = [
    "DEFAULT_METHOD",
    "METHODS",
    "OPTION_FLAGS",
    "PAPER_VALUES",
    "PRESET_FOLDER",
    "PRESET_PACKAGE",
    "VARIANTS",
    "Variant",
    "as_flags",
    "method_help",
    "preset_names",
    "read_preset_text",
]


#: What ``sieve select`` and ``sieve.select`` run when no method is named; ``sieve`` is the
#: paper's method, unchanged.
DEFAULT_METHOD = "sieve-plus"

#: The names ``--method`` offers: SIEVE+ (the default), the paper's SIEVE and the baselines.
METHODS: tuple[str, ...] = ("sieve-plus", "sieve", "random", "deminf", "scizor")


#: The selection options a variant may fix, in the stages' order: the fields declared with
#: ``variant=True`` in :mod:`sieve.stages.configs` (each with its key, flag and help).
OPTION_FLAGS: tuple[Declared, ...] = tuple(
    d for cls in STAGE_CONFIGS.values() for d in declared(cls) if d.param.variant
)

#: The paper's value of every option in :data:`OPTION_FLAGS` (what ``--method sieve`` uses):
#: the defaults of their fields.
PAPER_VALUES: dict[str, Any] = {d.key: d.default for d in OPTION_FLAGS}


@dataclass(frozen=True)
class Variant:
    """A registered SIEVE method: the options it fixes and one line on what it is."""

    summary: str
    options: dict[str, Any] = field(default_factory=dict)
    combination: bool = False  # a SIEVE+ combination (named as a whole by method_name)


_PLUS = {
    "task_scope": True,
    "scope_text": "auto",
    "min_support": 0.05,
    "within": "coverage",
    "quality": 3.0,
    "quality_budget": True,
}

#: Where the preset files live (``sieve select --preset NAME``), inside the package.
PRESET_PACKAGE = "sieve.configs"
PRESET_FOLDER = "presets"


def read_preset_text(text: str, source: str) -> Variant:
    """A preset file's text (TOML: ``summary`` and an ``[options]`` table) as a variant.

    Each value is checked against its field's declaration (the rule of its flag; a whole
    number for a number option is read as the number, ``1`` as ``1.0``); the rules between
    fields are checked where a config is built from the preset and the flags.
    """
    import tomllib

    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"preset {source} is not valid TOML: {exc}") from None
    unknown = sorted(set(raw) - {"summary", "options"})
    if unknown:
        raise ValueError(f"preset {source} has unknown keys {unknown}; a preset holds"
                         " summary and [options]")  # fmt: skip
    options = raw.get("options", {})
    if not isinstance(options, dict):
        raise ValueError(f"preset {source}: options must be a table ([options])")
    known = {o.key for o in OPTION_FLAGS}
    bad = sorted(set(options) - known)
    if bad:
        raise ValueError(f"preset {source} sets unknown option(s) {bad}; known: {sorted(known)}")
    return Variant(str(raw.get("summary", "")), _checked_values(options, source))


def _checked_values(options: dict[str, Any], source: str) -> dict[str, Any]:
    """A preset's options, each checked against its declaration (ValueError naming the
    preset and the option)."""
    by_key = {o.key: o for o in OPTION_FLAGS}
    out: dict[str, Any] = {}
    for key, value in options.items():
        option = by_key[key]
        if option.param.kind == "float" and type(value) is int:
            value = float(value)
        try:
            option.check(value)
        except ConfigError as exc:
            raise ValueError(f"preset {source}: {exc}") from None
        out[key] = value
    return out


def preset_names() -> list[str]:
    """The presets shipped in the package, by name."""
    from importlib import resources

    folder = resources.files(PRESET_PACKAGE).joinpath(PRESET_FOLDER)
    return sorted(f.name[: -len(".toml")] for f in folder.iterdir() if f.name.endswith(".toml"))


def _preset_variants() -> dict[str, Variant]:
    """Every shipped preset as a registered variant (their old ``--method`` names)."""
    from importlib import resources

    folder = resources.files(PRESET_PACKAGE).joinpath(PRESET_FOLDER)
    out: dict[str, Variant] = {}
    for name in preset_names():
        found = read_preset_text(folder.joinpath(f"{name}.toml").read_text("utf-8"), name)
        combination = name.startswith("sieve-plus")
        out[name] = Variant(found.summary, found.options, combination=combination)
    return out


#: Registered name -> what it fixes. ``sieve`` is the paper, ``sieve-plus`` the default; the
#: rest are the presets shipped in the package (configs/presets/NAME.toml: the paper's
#: ablations by their old names, the other SIEVE+ combinations and each SIEVE+ option alone),
#: whose names ``sieve.select(method=...)`` still takes for one release.
VARIANTS: dict[str, Variant] = {
    "sieve": Variant("the paper's method"),
    "sieve-plus": Variant("beyond the paper, the default", dict(_PLUS), combination=True),
    **_preset_variants(),
}


def _flag_text(option: Declared, value: Any) -> str:
    flag = str(option.param.flag)
    if option.param.action != "value":
        return flag
    return f"{flag} {value:g}" if isinstance(value, float) else f"{flag} {value}"


def as_flags(options: dict[str, Any]) -> str:
    """``options`` as the ``sieve select`` flags that set them (``--task-scope --dedup 0.25``)."""
    by_field = {o.key: o for o in OPTION_FLAGS}
    return " ".join(_flag_text(by_field[name], value) for name, value in options.items())


def method_help(baselines: list[str]) -> str:
    """The ``--method`` help: every variant with what it sets, then the baselines."""
    groups: dict[str, list[str]] = {}
    for name, variant in VARIANTS.items():
        text = name if not variant.options else f"{name} ({as_flags(variant.options)})"
        groups.setdefault(variant.summary, []).append(text)
    lines = [f"{summary}: {', '.join(names)}" for summary, names in groups.items()]
    lines.append(f"or a baseline: {', '.join(baselines)}")
    return "; ".join(lines)

"""Names from a dataset that become paths: one rule, checked where the name is read.

A dataset downloaded from a hub is untrusted input. Its metadata holds strings that SIEVE
turns into file names: a camera's feature key (``videos/{video_key}/...``), the
``data_path`` and ``video_path`` templates of ``meta/info.json``, the chunk and file
indices of the episodes table, an RLDS dataset's name and shard template, a repo id's
revision. Each of them could point a read or a write anywhere (``../../x``, ``/etc``,
``{episode_index.__class__}``). The rule:

- a name that stands for one path component (a camera key, a shard file name) is a
  non-empty string of at most 255 bytes, without ``/``, ``\\``, NUL or any other control
  character, and it is neither ``.`` nor ``..``;
- a path built from data is relative, its components follow the rule above, and so it
  stays inside the folder it is joined to (the dataset root on input, ``--out`` on output);
- a path template may name only the fields LeRobot defines, with an integer width at
  most (``{episode_index:06d}``): no attribute or item access, no conversions.

Anything else is refused with a :class:`~sieve.errors.DatasetFormatError` naming the key
and the file it came from. The check is lexical: it does not follow symlinks, because a
Hugging Face snapshot is a folder of links into ``blobs/``; where an input really lives
is :mod:`sieve.io.storage`'s job.
"""

from __future__ import annotations

import re
import string
import unicodedata
from collections.abc import Mapping

from sieve.errors import DatasetFormatError

__all__ = [
    "MAX_COMPONENT_BYTES",
    "bad_component",
    "check_component",
    "check_relative_path",
    "check_template",
    "trial_fields",
]

#: The longest file name most file systems take (ext4, APFS, NTFS: 255 bytes or units).
MAX_COMPONENT_BYTES = 255

# a field's format spec: an optional zero fill and a width of at most two digits, then d
_INT_SPEC = re.compile(r"^(0?[1-9][0-9]?)?d?$")
# what a template field is replaced by when the template is tried out
_TRIAL_INT = 123


def bad_component(name: object) -> str | None:
    """Why ``name`` cannot be one path component, or None if it can."""
    if not isinstance(name, str):
        return f"is a {type(name).__name__}, not a string"
    if not name:
        return "is empty"
    if name in (".", ".."):
        return f"is {name!r}, which names a folder, not a file"
    if "/" in name or "\\" in name:
        return "holds a path separator ('/' or '\\')"
    for ch in name:
        if unicodedata.category(ch) == "Cc":  # NUL, the other C0 and C1 controls, DEL
            return f"holds the control character {ch!r}"
    if len(name.encode("utf-8", errors="surrogatepass")) > MAX_COMPONENT_BYTES:
        return f"is longer than {MAX_COMPONENT_BYTES} bytes"
    return None


def check_component(name: object, what: str, where: object) -> str:
    """``name`` if it can be one path component, else a DatasetFormatError.

    ``what`` says what the name is ("camera key 'x'"), ``where`` the file it came from.
    """
    reason = bad_component(name)
    if reason is not None:
        raise DatasetFormatError(
            f"{where}: {what} {_shown(name)} {reason}; SIEVE makes a file name of it, so it must"
            " be a plain name (no '/', '\\', '..', NUL or control characters, at most"
            f" {MAX_COMPONENT_BYTES} bytes). Rename it in the dataset's metadata"
        )
    assert isinstance(name, str)
    return name


def check_relative_path(path: object, what: str, where: object) -> str:
    """``path`` if it is a relative path whose every component passes :func:`bad_component`."""
    if not isinstance(path, str) or not path:
        raise DatasetFormatError(f"{where}: {what} {_shown(path)} is not a relative path")
    if path.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", path):
        raise DatasetFormatError(
            f"{where}: {what} {_shown(path)} is an absolute path; paths in a dataset's metadata"
            " are relative to the dataset's folder and stay inside it. Fix the metadata"
        )
    for part in path.split("/"):
        reason = bad_component(part)
        if reason is not None:
            raise DatasetFormatError(
                f"{where}: {what} {_shown(path)} would leave the dataset's folder or is not a"
                f" valid path (its part {_shown(part)} {reason}); paths in a dataset's metadata"
                " are relative to the dataset's folder and stay inside it. Fix the metadata"
            )
    return path


def check_template(template: object, fields: Mapping[str, object], what: str, where: object) -> str:
    """``template`` if it formats only ``fields`` into a path inside its folder.

    ``fields`` maps every field the template may use to a value to try it with (an
    integer field is tried with a few digits, a name field with a plain name).
    """
    if not isinstance(template, str):
        raise DatasetFormatError(f"{where}: {what} {_shown(template)} is not a string")
    try:
        parts = list(string.Formatter().parse(template))
    except ValueError as exc:
        raise DatasetFormatError(
            f"{where}: {what} {_shown(template)} is not a valid path template ({exc})"
        ) from exc
    for _text, field, spec, conversion in parts:
        if field is None:
            continue
        if field not in fields or conversion is not None or not _INT_SPEC.match(spec or ""):
            allowed = ", ".join("{" + f + "}" for f in fields)
            raise DatasetFormatError(
                f"{where}: {what} {_shown(template)} uses the field"
                f" {_shown('{' + field + (':' + spec if spec else '') + '}')}; a LeRobot"
                f" template may use only {allowed}, with an integer width at most"
                " (e.g. {episode_index:06d}). Fix the metadata"
            )
        if spec and not isinstance(fields[field], int):
            raise DatasetFormatError(
                f"{where}: {what} {_shown(template)} gives the name field {{{field}}} a format"
                f" {spec!r}; only the integer fields take one. Fix the metadata"
            )
    trial = template.format(**{k: v for k, v in fields.items()})
    check_relative_path(trial, what, where)
    return template


def trial_fields(*names: str, integers: tuple[str, ...] = ()) -> dict[str, object]:
    """Values to try a template with: a plain name for each of ``names``, digits for the rest."""
    out: dict[str, object] = {name: "name" for name in names}
    out.update({name: _TRIAL_INT for name in integers})
    return out


def _shown(value: object) -> str:
    """A value as an error message quotes it: repr, cut to 120 characters."""
    text = repr(value)
    return text if len(text) <= 120 else text[:117] + "..."

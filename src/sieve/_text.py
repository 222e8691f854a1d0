"""Text from a dataset made safe to show on a terminal.

Task strings, feature and camera names, paths and the error messages that quote them all
come from files SIEVE did not write. Sent to a terminal as they are, an escape sequence in
one of them (``ESC [ 2 J``, an OSC title ``ESC ] 0 ; ... BEL``, a C1 ``CSI``), a carriage
return, a backspace or a bidi override can clear the screen, retitle the window, overwrite
what was printed before or make the text read differently from what it holds.

:func:`printable` replaces each such character by a visible escape: ``\\x1b``, ``\\r``,
``\\u202e``. Everything else, including any other non-ASCII text, is kept as it is.
"""

from __future__ import annotations

__all__ = ["printable"]

# Bidirectional formatting characters: embeddings and overrides (U+202A-U+202E), isolates
# (U+2066-U+2069) and the three marks (ALM, LRM, RLM).
_BIDI = (0x061C, 0x200E, 0x200F, *range(0x202A, 0x202F), *range(0x2066, 0x206A))


def _escape(code: int) -> str:
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def _table(*, newlines: bool) -> dict[int, str]:
    codes = [*range(0x00, 0x20), 0x7F, *range(0x80, 0xA0), *_BIDI]
    # Lone surrogates (a file name that is not valid UTF-8) cannot even be encoded for output.
    codes += range(0xD800, 0xE000)
    table = {code: _escape(code) for code in codes}
    table[ord("\t")] = "\t"
    table[ord("\r")] = "\\r"
    if newlines:
        table[ord("\n")] = "\n"
    else:
        table[ord("\n")] = "\\n"
    return table


_KEEP_NEWLINES = _table(newlines=True)
_ONE_LINE = _table(newlines=False)


def printable(text: object, *, newlines: bool = True) -> str:
    """``str(text)`` with every terminal control character shown as an escape.

    Escaped: the C0 controls except tab (and newline, unless ``newlines`` is False), DEL,
    the C1 controls U+0080-U+009F, the bidi embedding, override, isolate and mark
    characters, and lone surrogates. Applying it twice gives the same text as once.
    """
    return str(text).translate(_KEEP_NEWLINES if newlines else _ONE_LINE)

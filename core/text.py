"""Text from files and names made safe to print: valid UTF-8, on one line, with no terminal controls."""

from __future__ import annotations

# Every control character but the tab, written as an escape: a newline or carriage return in a
# file name or a library's message would split a one-line reason, and ESC (ANSI sequences, as in
# torch's messages) or a C1 control (U+009B opens a sequence too) would drive the terminal.
_ESCAPES = {c: f"\\x{c:02x}" for c in (*range(0x20), 0x7F, *range(0x80, 0xA0)) if c != 0x09}
_ESCAPES.update({0x0A: "\\n", 0x0D: "\\r"})


def printable(text: str) -> str:
    """`text` as valid UTF-8 (undecodable bytes of a file name, which reach Python as
    surrogates, e.g. a Latin-1 name from a Windows archive, as backslash escapes instead of
    failing later) and with its control characters escaped."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        text = text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
    return text.translate(_ESCAPES)

"""CSV text as the mocap CSV adapters read it: cells, header lines and numeric blocks, bounded first.

Shared by the Vicon Nexus, OptiTrack Motive and joint-CSV adapters.  Every bound is checked before
a line is split or parsed, and anything unusable is an `AdapterError` naming the file line.
"""

from __future__ import annotations

import csv
import re
from typing import Iterator

import numpy as np

from animgan.adapters.base import AdapterError

MAX_VALUES = 400_000_000  # frames x columns, checked before parsing the numbers
# Cheap bounds checked before a line is split into cells or parsed: a data cell is a number or
# empty ("-1234.5678901234567" is 18 characters; 64 is generous), so a line of more than 64
# characters per header column is no data row; a header row past 1 MiB (~40,000 columns of
# 25-character names; Motive's full-body skeleton export has 767) is refused unsplit.
MAX_CELL_CHARS = 64
MAX_HEADER_LINE_CHARS = 1 << 20
CHUNK_CHARS = 1 << 22  # data text is filled and parsed about 4 MB at a time
_NON_SPACE = re.compile(r"\S")


def csv_cells(line: str, path=None) -> list[str]:
    """One CSV line's cells.  The csv module refuses a stray carriage return or NUL inside a line
    with csv.Error: an AdapterError when `path` is given, no cells (not this format) otherwise."""
    try:
        return next(csv.reader([line]), [])
    except csv.Error as e:
        if path is None:
            return []
        raise AdapterError(path, f"CSV: unreadable line {line[:40]!r} ({e})") from None


def head_lines(path, text: str, start: int = 0) -> Iterator[tuple[str, int]]:
    """The lines of text[start:], lazily, as (line without its newline, index of that newline or
    len(text)); a line over MAX_HEADER_LINE_CHARS is refused before it is copied or split, so
    only the lines a header parser reads are checked (slicing the text by lines copied all of it)."""
    pos = start
    while pos < len(text):
        nl = text.find("\n", pos, pos + MAX_HEADER_LINE_CHARS + 1)
        if nl < 0:
            if len(text) - pos > MAX_HEADER_LINE_CHARS:
                line = text.count("\n", 0, pos) + 1
                raise AdapterError(
                    path, f"header line {line} is over {MAX_HEADER_LINE_CHARS} characters (not a header row)"
                )
            nl = len(text)
        yield text[pos:nl], nl
        pos = nl + 1


def check_data_lines(path, text: str, start: int, end: int, n_cols: int, first_line: int) -> None:
    """Refuse, before any line of text[start:end] is split or parsed, a data line that cannot hold
    `n_cols` cells: longer than MAX_CELL_CHARS a column, or with more cells than columns.

    Line boundaries are found by window: rfind the last newline within the longest allowed line,
    so the loop steps a line's worth at a time, and a 200 MB line costs one failed search.  Cells
    are counted per ~4 MB chunk with str.count (a line is looked at only when a chunk has too many)."""
    limit = n_cols * MAX_CELL_CHARS + 1  # + 1: a CR before the newline
    pos = chunk = start
    while pos < end:
        if end - pos <= limit:
            pos = end
        else:
            nl = text.rfind("\n", pos, pos + limit + 1)
            if nl < 0:
                _too_long(path, text, start, pos, end, n_cols, first_line)
            pos = nl + 1
        if pos - chunk >= CHUNK_CHARS or pos >= end:
            _check_cells(path, text, start, chunk, pos, n_cols, first_line)
            chunk = pos


def _too_long(path, text: str, start: int, pos: int, end: int, n_cols: int, first_line: int):
    stop = text.find("\n", pos, end)
    size = (end if stop < 0 else stop) - pos
    line = first_line + text.count("\n", start, pos)
    raise AdapterError(
        path,
        f"data line {line} is {size} characters: too long for the {n_cols} columns "
        f"the header names (at most {MAX_CELL_CHARS} characters a cell)",
    )


def _check_cells(path, text: str, start: int, a: int, b: int, n_cols: int, first_line: int) -> None:
    """More commas in text[a:b] than its lines may hold (n_cols - 1 each): name the first such line."""
    lines = text.count("\n", a, b) + (text[b - 1] != "\n")
    if text.count(",", a, b) <= lines * (n_cols - 1):
        return
    for k, ln in enumerate(text[a:b].split("\n")):
        if ln.count(",") >= n_cols:
            line = first_line + text.count("\n", start, a) + k
            raise AdapterError(
                path, f"data line {line} has {ln.count(',') + 1} cells: more than the {n_cols} columns the header names"
            )


def numeric_block(
    path, text: str, first_line: int, n_cols: int | None = None, start: int = 0, end: int | None = None
) -> np.ndarray:
    """Comma-separated numbers text[start:end] -> (rows, cols) float array; empty cells -> NaN.

    Uses numpy's C parser (np.loadtxt) after writing "nan" into empty cells, so a ragged row or a
    non-numeric cell is an error naming the file line.  `first_line` is the 1-based file line of
    the block's first row.  The text is filled and handed to loadtxt a chunk of lines at a time
    (one loadtxt call, so its checks span every row): filling the whole block and wrapping it
    in StringIO held ~6 copies of the text (StringIO keeps 4 bytes a character)."""
    end = len(text) if end is None else end
    while end > start and text[end - 1] in "\r\n":
        end -= 1
    if _NON_SPACE.search(text, start, end) is None:
        raise AdapterError(path, "no data rows")
    n_rows = text.count("\n", start, end) + 1
    if n_cols is None:
        nl = text.find("\n", start, end)
        n_cols = text.count(",", start, end if nl < 0 else nl) + 1
        check_cols = False
    else:
        check_cols = True
    if n_rows * max(n_cols, 1) > MAX_VALUES:
        raise AdapterError(path, f"{n_rows} rows x {n_cols} columns exceeds the {MAX_VALUES}-value limit")
    try:
        data = np.loadtxt(_filled_lines(text, start, end), delimiter=",", dtype=np.float64, ndmin=2, comments=None)
    except ValueError as e:
        raise AdapterError(path, _loadtxt_reason(str(e), first_line)) from None
    if check_cols and data.shape[1] != n_cols:
        raise AdapterError(path, f"data rows have {data.shape[1]} columns, the header names {n_cols}")
    if np.isinf(data).any():
        r, c = np.argwhere(np.isinf(data))[0]
        raise AdapterError(path, f"infinite value at file line {first_line + int(r)}, column {int(c) + 1}")
    return data


def _filled_lines(text: str, start: int, end: int) -> Iterator[str]:
    """The lines of text[start:end] with empty cells filled, a chunk of whole lines at a time
    (_fill_empty's rules are local to a line, so chunks fill as the whole block does)."""
    a = start
    while a < end:
        nl = text.find("\n", min(a + CHUNK_CHARS, end), end)
        b = end if nl < 0 else nl + 1
        lines = _fill_empty(text[a:b]).split("\n")
        if b < end:
            lines.pop()  # the empty piece after the chunk's last newline
        yield from lines
        a = b


def _fill_empty(text: str) -> str:
    """Write "nan" into empty cells (line start, between commas, line end).  Plain str.replace:
    a regex here costs more than the number parsing; two passes cover runs of empty cells."""
    t = text.replace(",,", ",nan,").replace(",,", ",nan,")
    t = t.replace("\n,", "\nnan,").replace(",\r\n", ",nan\r\n").replace(",\n", ",nan\n")
    if t.startswith(","):
        t = "nan" + t
    if t.endswith(","):
        t += "nan"
    return t


def _loadtxt_reason(msg: str, first_line: int) -> str:
    """numpy's parse error -> a reason with the file line (numpy counts rows from 1 for ragged
    rows and from 0 for bad values)."""
    m = re.search(r"number of columns changed from (\d+) to (\d+) at row (\d+)", msg)
    if m:
        return (
            f"ragged row: file line {first_line + int(m.group(3)) - 1} has {m.group(2)} cells, "
            f"the rows before it {m.group(1)}"
        )
    m = re.search(r"could not convert string '(.*)' to float64 at row (\d+), column (\d+)", msg)
    if m:
        return f"non-numeric cell {m.group(1)[:40]!r} at file line {first_line + int(m.group(2))}, column {m.group(3)}"
    return f"bad data block: {msg[:200]}"

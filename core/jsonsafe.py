"""JSON from users' files, parsed within bounds: one `BadJSON` reason instead of the json module's
RecursionError (60,000 `[`) or ValueError (an integer past Python's 4,300-digit conversion limit).

- Nesting deeper than MAX_DEPTH arrays/objects is refused before the parser sees the text: the
  brackets outside strings are counted over the structural characters only (numpy), and not at
  all when the text holds fewer brackets than the limit (an OpenPose frame: about 12 a person).
- An integer of more than MAX_DIGITS digits is refused: past float64's range (1.8e308) it
  overflows wherever it is used as a float, and past 4,300 Python will not convert it.  Floats
  need no bound: any length parses quickly to a float64 (inf past its range, which the readers
  of numbers refuse as non-finite).  Only integers go through a hook, so an OpenPose frame (all
  floats but a few zeros) parses 20-35% slower than with json alone (13 -> 16-17 us a frame).
- `finite=True` refuses NaN and Infinity, which are not JSON.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

MAX_DEPTH = 64  # the formats read here nest 5 levels at most; far under Python's recursion limit
MAX_DIGITS = 300  # 10**300 still converts to a float64


class BadJSON(ValueError):
    """Text that is not JSON within the bounds; the message is one line saying what is wrong."""


def loads(text: str, *, finite: bool = False) -> Any:
    """`json.loads(text)` within the bounds above; anything else is BadJSON with the reason."""
    brackets = text.count("[") + text.count("{")
    if brackets > MAX_DEPTH and (depth := nesting(text)) > MAX_DEPTH:
        raise BadJSON(f"nested {depth} levels deep (at most {MAX_DEPTH} are read)")
    hooks: dict[str, Any] = {"parse_int": _bounded_int}
    if finite:
        hooks["parse_constant"] = _no_constant
    try:
        return json.loads(text, **hooks)
    except BadJSON:
        raise
    except json.JSONDecodeError as e:
        raise BadJSON(f"malformed JSON: {e}") from None
    except (ValueError, RecursionError) as e:  # what the bounds should have caught: still one reason
        raise BadJSON(f"unreadable JSON: {str(e)[:120]}") from None


def nesting(text: str) -> int:
    """The deepest nesting of arrays and objects in `text`, brackets inside strings not counted.
    On text that is not JSON it may be any number, but never below the depth the parser would
    reach before it stops (the prefix it accepts is valid JSON, where this count is exact)."""
    b = np.frombuffer(text.encode("utf-8", "surrogatepass"), np.uint8)  # ASCII bytes stay themselves
    quotes = np.flatnonzero(b == 0x22)
    slashes = np.flatnonzero(b == 0x5C)
    if len(quotes) and len(slashes):
        quotes = quotes[_unescaped(quotes, slashes)]
    opens = np.flatnonzero((b == 0x5B) | (b == 0x7B))
    closes = np.flatnonzero((b == 0x5D) | (b == 0x7D))
    pos = np.concatenate([opens, closes])
    step = np.concatenate([np.ones(len(opens), np.int64), np.full(len(closes), -1, np.int64)])
    outside = np.searchsorted(quotes, pos) % 2 == 0  # an even number of string quotes before it
    pos, step = pos[outside], step[outside]
    return int(np.cumsum(step[np.argsort(pos, kind="stable")]).max(initial=0))


def _unescaped(quotes: np.ndarray, slashes: np.ndarray) -> np.ndarray:
    """Which quotes end or start a string: those after an even run of backslashes (`\\\\"` ends
    one, `\\"` does not)."""
    new_run = np.ones(len(slashes), bool)
    new_run[1:] = np.diff(slashes) != 1
    run_start = slashes[np.maximum.accumulate(np.where(new_run, np.arange(len(slashes)), 0))]
    last = np.searchsorted(slashes, quotes) - 1  # the last backslash before each quote
    at = np.maximum(last, 0)
    touching = (last >= 0) & (slashes[at] == quotes - 1)
    run = np.where(touching, slashes[at] - run_start[at] + 1, 0)
    return run % 2 == 0


def _bounded_int(literal: str) -> int:
    if len(literal) > MAX_DIGITS + 1:  # + 1: a minus sign
        raise BadJSON(
            f"an integer of {len(literal)} characters ({literal[:12]}...): at most {MAX_DIGITS} digits are read"
        )
    return int(literal)


def _no_constant(name: str) -> float:
    raise BadJSON(f"non-finite number {name} in the JSON (JSON has none)")

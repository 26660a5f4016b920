"""argparse types for numeric and key=value flags: the one place where a flag's number is parsed.

`int_in(lo, hi)` and `float_in(lo, hi)` refuse text that is not a number, NaN, infinities and
values outside [lo, hi] while the command line is parsed, before any work or any file. `key_value`
parses `--set key=value`. The limits are also what `navmem.cli.main` applies to flags whose
verb module declares a plain `type=int` / `type=float` (see `check_numbers`).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from navmem.config import BadValue, split_assignment

# Bounds for numbers no verb declares tighter limits for: far past any real use, well inside what
# numpy, JSON and C ints take (a seed of 10**30 or a float of 1e308 are typos or attacks).
INT_LIMIT = 2**53
FLOAT_LIMIT = 1e12


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    """An argparse type: an integer in [lo, hi]."""

    def parse(text: str) -> int:
        try:
            value = int(text.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must lie in {lo}..{hi}, got {value}")
        return value

    parse.__name__ = "int"  # argparse names the type in its messages
    return parse


def float_in(lo: float, hi: float) -> Callable[[str], float]:
    """An argparse type: a finite number in [lo, hi] (NaN and infinities refused)."""

    def parse(text: str) -> float:
        try:
            value = float(text.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must lie in {lo:g}..{hi:g}, got {value:g}")
        return value

    parse.__name__ = "float"
    return parse


def key_value(text: str) -> tuple[str, str]:
    """An argparse type: 'key=value' -> (key, value); the key non-empty, the value any text."""
    try:
        return split_assignment(text)
    except BadValue as exc:  # the words of every --set
        raise argparse.ArgumentTypeError(str(exc)) from None


def agent_options(pairs: list[tuple[str, str]]) -> dict[str, str]:
    """The `--set key=value` pairs of an agent as a dict; a key given twice is a NavmemError."""
    from navmem.errors import NavmemError

    options: dict[str, str] = {}
    for key, value in pairs:
        if key in options:
            raise NavmemError(f"--set {key}: given twice ({options[key]!r} and {value!r})")
        options[key] = value
    return options


def check_number(flag: str, value: object) -> str | None:
    """Why a parsed flag value is unusable (NaN, infinite, far out of range), or None when it is fine.

    Seeds must be >= 0 (numpy refuses negative seeds); lists are checked element by element.
    """
    values = value if isinstance(value, (list, tuple)) else [value]
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        if isinstance(v, float) and not math.isfinite(v):
            return f"{flag}: expected a finite number, got {v}"
        if isinstance(v, int) and abs(v) > INT_LIMIT or isinstance(v, float) and abs(v) > FLOAT_LIMIT:
            return f"{flag}: {v:g} is out of range"
        if "seed" in flag and v < 0:
            return f"{flag}: must be >= 0, got {v}"
    return None

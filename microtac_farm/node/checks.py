"""Argument checks for remote calls: each names the call, the argument and what it must be.

Pure functions, no Pyro5: a node's and the world's exposed methods run every argument through one
of these before it touches any state, so NaN, infinity, a negative time, a string where a number
belongs or a 50 MB list is refused by name at once.

Example::

    as_float("read_next", "timeout_s", 0.5, 0.0, 5.0)     # -> 0.5
    as_float("read_next", "timeout_s", float("nan"), 0.0, 5.0)
    # BadArgumentError: read_next: timeout_s must be a finite number in [0, 5], got nan
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Optional

from microtac_farm.common.errors import BadArgumentError

MAX_SHOWN_CHARS = 40  # an argument's value is shown, never echoed whole


def show(value) -> str:
    """A short repr of ``value`` for an error message."""
    text = repr(value) if not isinstance(value, (bytes, bytearray, str, list, tuple, dict)) or \
        len(value) < 200 else f"<{type(value).__name__} of length {len(value)}>"
    return text if len(text) <= MAX_SHOWN_CHARS else text[:MAX_SHOWN_CHARS] + "..."


def _fmt(x: float) -> str:
    return f"{x:g}"


def as_float(call: str, name: str, value, lo: float, hi: float, lo_open: bool = False) -> float:
    """``value`` as a float in [lo, hi] (or (lo, hi] with ``lo_open``); bools and text refused."""
    bracket = "(" if lo_open else "["
    what = f"{call}: {name} must be a finite number in {bracket}{_fmt(lo)}, {_fmt(hi)}]"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise BadArgumentError(f"{what}, got {type(value).__name__} {show(value)}")
    try:
        x = float(value)
    except OverflowError:  # an int too large for a float
        raise BadArgumentError(f"{what}, got {show(value)}") from None
    if not math.isfinite(x) or x > hi or x < lo or (lo_open and x == lo):
        raise BadArgumentError(f"{what}, got {show(value)}")
    return x


def as_int(call: str, name: str, value, lo: int, hi: int) -> int:
    """``value`` as an int in [lo, hi]; floats, bools and text refused."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise BadArgumentError(f"{call}: {name} must be an integer in [{lo}, {hi}], got"
                               f" {type(value).__name__} {show(value)}")
    if not lo <= value <= hi:
        raise BadArgumentError(f"{call}: {name} must be an integer in [{lo}, {hi}], got {show(value)}")
    return int(value)


def as_bool(call: str, name: str, value) -> bool:
    if not isinstance(value, bool):
        raise BadArgumentError(f"{call}: {name} must be true or false, got {type(value).__name__}"
                               f" {show(value)}")
    return value


def as_choice(call: str, name: str, value, choices: Sequence[str]) -> str:
    if not isinstance(value, str) or value not in choices:
        raise BadArgumentError(f"{call}: {name} must be one of {', '.join(choices)}; got {show(value)}")
    return value


def as_floats(call: str, name: str, value, n: int, lo: float, hi: float) -> list[float]:
    """A list (or tuple) of exactly ``n`` finite numbers, each in [lo, hi]."""
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise BadArgumentError(f"{call}: {name} must be a list of {n} numbers, got {show(value)}")
    return [as_float(call, f"{name}[{i}]", v, lo, hi) for i, v in enumerate(value)]


def as_waypoints(call: str, name: str, value, max_points: int, limit: float) -> Optional[list]:
    """None, or a list of 1..max_points points of three finite numbers within +-limit."""
    if value is None:
        return None
    if not isinstance(value, (list, tuple)) or not 1 <= len(value) <= max_points:
        raise BadArgumentError(f"{call}: {name} must be a list of 1 to {max_points} [x, y, z] points,"
                               f" got {show(value)}")
    return [as_floats(call, f"{name}[{i}]", p, 3, -limit, limit) for i, p in enumerate(value)]

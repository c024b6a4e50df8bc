"""argparse ``type=`` checks for command-line numbers, so that a bench, calibration or emulator
given ``--seconds 0``, ``--repeat 0`` or ``--port 99999`` stops at once with a one-line usage
error (exit 2), not with a ZeroDivisionError, an OverflowError at a bind or an empty ``max()``
after minutes of work."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def _number(text: str, cast: Callable[[str], float], ok: Callable[[float], bool],
            expected: str) -> float:
    """``cast(text)`` if it parses and ``ok`` holds (finite for floats), else a usage error."""
    try:
        value = cast(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
    if not (math.isfinite(value) and ok(value)):
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0 (durations, rates, ratios)."""
    return _number(text, float, lambda v: v > 0, "a finite number > 0")


def positive_int(text: str) -> int:
    """An integer >= 1 (counts: repeats, sizes)."""
    return int(_number(text, int, lambda v: v >= 1, "an integer >= 1"))


def non_negative_float(text: str) -> float:
    """A finite number >= 0 (noise levels, latencies, loads)."""
    return _number(text, float, lambda v: v >= 0, "a finite number >= 0")


def probability(text: str) -> float:
    """A probability in [0, 1] (drop, corruption)."""
    return _number(text, float, lambda v: 0.0 <= v <= 1.0, "a probability in [0, 1]")


def non_negative_int(text: str) -> int:
    """An integer >= 0 (seeds: random generators take no negative ones)."""
    return int(_number(text, int, lambda v: v >= 0, "an integer >= 0"))


def float_in(lo: float, hi: float, unit: str = "") -> Callable[[str], float]:
    """A check for a finite number in [lo, hi] (e.g. a device's scan-rate range)."""
    expected = f"a number in [{lo:.4g}, {hi:.4g}]{' ' + unit if unit else ''}"

    def check(text: str) -> float:
        return _number(text, float, lambda v: lo <= v <= hi, expected)
    return check


def _list(text: str, cast: Callable[[str], float], ok: Callable[[float], bool],
          expected: str) -> list[float]:
    """Each comma-separated item of ``text`` checked as ``_number`` does; at least one."""
    try:
        items = [_number(v, cast, ok, expected) for v in text.split(",") if v.strip()]
    except argparse.ArgumentTypeError:
        items = []
    if not items:
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
    return items


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    """A check for an integer in [lo, hi] (e.g. frames held in memory)."""
    expected = f"an integer in [{lo}, {hi}]"

    def check(text: str) -> int:
        return int(_number(text, int, lambda v: lo <= v <= hi, expected))
    return check


def number_list(text: str) -> tuple[float, ...]:
    """Comma-separated finite numbers, at least one (turning points, angles)."""
    return tuple(_list(text, float, lambda _: True, "comma-separated finite numbers"))


def size_list(text: str) -> tuple[int, ...]:
    """Comma-separated integers >= 1, at least one (hidden layer sizes like 16,16)."""
    return tuple(int(v) for v in _list(text, int, lambda v: v >= 1,
                                       "comma-separated integers >= 1 like 16,16"))


def port(text: str) -> int:
    """A TCP/UDP port number, 0..65535 (0: any free one)."""
    return int(_number(text, int, lambda v: 0 <= v <= 65535, "a port 0..65535"))

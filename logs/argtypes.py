"""argparse types for numbers, shared by every command (bad values: one line, exit 2)."""
from __future__ import annotations

import argparse
import math
from typing import Callable


def _number(text: str, cast: Callable, ok: Callable, what: str):
    try:
        value = cast(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not ok(value):
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
    return value


def int_at_least(minimum: int) -> Callable[[str], int]:
    """An integer ≥ ``minimum``."""
    return lambda text: _number(text, int, lambda v: v >= minimum, f"an integer >= {minimum}")


def port_number(text: str) -> int:
    """A TCP/UDP port 1 … 65535."""
    return _number(text, int, lambda v: 0 < v < 65536, "a port 1 … 65535")


def positive_float(text: str) -> float:
    """A finite number > 0."""
    return _number(text, float, lambda v: math.isfinite(v) and v > 0, "a positive number")


def nonneg_float(text: str) -> float:
    """A finite number ≥ 0."""
    return _number(text, float, lambda v: math.isfinite(v) and v >= 0, "a number >= 0")

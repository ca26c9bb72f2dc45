"""What every command shares at the CLI edge: argparse types for numbers and the user-mistake
error (bad values: one line, exit 2; anything else is a bug and shows its traceback)."""
from __future__ import annotations

import argparse
import math
from contextlib import contextmanager
from typing import Callable, Iterator


class UsageError(ValueError):
    """A user mistake: ``uavtraffic`` reports it as one line on stderr, exit status 2.

    A ValueError, so library callers that catch bad input keep working."""


@contextmanager
def usage_errors() -> Iterator[None]:
    """Settings built from what the user typed: a ValueError raised here is the user's
    mistake (a bad flag, file or name) and becomes :class:`UsageError`. Also a decorator."""
    try:
        yield
    except UsageError:
        raise
    except ValueError as exc:
        raise UsageError(str(exc)) from exc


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

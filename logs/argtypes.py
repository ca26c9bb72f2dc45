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


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def int_at_least(minimum: int) -> Callable[[str], int]:
    """An integer ≥ ``minimum``."""
    def parse(text: str) -> int:
        value = _integer(text)
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value
    return parse


def port_number(text: str) -> int:
    """A TCP/UDP port 1 … 65535."""
    value = _integer(text)
    if not 0 < value < 65536:
        raise argparse.ArgumentTypeError(f"must be a port 1 … 65535, got {value}")
    return value


def _float_type(ok: Callable[[float], bool], what: str) -> Callable[[str], float]:
    """A finite float satisfying ``ok``."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value) or not ok(value):
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return value
    return parse


positive_float = _float_type(lambda v: v > 0, "a positive number")
positive_float.__doc__ = "A finite number > 0."
nonneg_float = _float_type(lambda v: v >= 0, ">= 0")
nonneg_float.__doc__ = "A finite number ≥ 0."

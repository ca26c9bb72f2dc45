"""The user-mistake error every layer may raise: ``uavtraffic`` reports it as one line on
stderr and exit status 2 (anything else is a bug and shows its traceback)."""
from __future__ import annotations

from contextlib import contextmanager
from typing import Iterator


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

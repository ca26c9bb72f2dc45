"""What every command shares at the CLI edge: argparse types for numbers, the live-view
flags and ``--config FILE`` (the user-mistake error itself lives in :mod:`logs.errors`,
re-exported here)."""
from __future__ import annotations

import argparse
import math
import socket
from typing import Any, Callable

from logs.errors import UsageError, usage_errors  # noqa: F401  (re-exported)
from logs.live import DEFAULT_HOST, DEFAULT_PORT
from sitl.runspec import RunSpec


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


def cluster_address(text: str) -> str:
    """A Dask scheduler address; a ``tcp://host:port`` where nothing listens is refused at
    once (Dask's client retries a refused connection until its 10 s timeout)."""
    scheme, sep, rest = text.rpartition("://")
    host, _, port = rest.rpartition(":")
    if (sep and scheme != "tcp") or not host or not port.isdigit():
        return text                       # other schemes and forms: Dask's own checks
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=10.0).close()
    except OSError as exc:
        raise argparse.ArgumentTypeError(
            f"cannot reach the Dask scheduler at {text}: {exc.strerror or exc}") from None
    return text


def add_live_args(p: Any, flag: str = "--live") -> None:
    """``--live [PORT]`` and ``--live-host ADDR`` (``flag`` renames the first)."""
    p.add_argument(flag, nargs="?", type=port_number, const=DEFAULT_PORT, default=None,
                   metavar="PORT",
                   help=f"serve the log's channels live to Foxglove over WebSocket "
                        f"(default port {DEFAULT_PORT}; connect with Open connection → "
                        f"Foxglove WebSocket → ws://127.0.0.1:PORT)")
    p.add_argument(f"{flag}-host", default=DEFAULT_HOST, metavar="ADDR",
                   help=f"address the live view binds (default {DEFAULT_HOST}, loopback only)")


def add_config_arg(p: argparse.ArgumentParser, flags: Callable[[RunSpec], dict[str, Any]]) -> None:
    """``--config FILE``: the settings of a RunSpec JSON file (flags after it override it)."""

    class ConfigAction(argparse.Action):
        def __call__(self, parser, namespace, path, option_string=None) -> None:
            try:
                spec = RunSpec.read(path)
            except UsageError as exc:                   # one line, exit 2
                raise argparse.ArgumentError(self, str(exc)) from None
            for dest, value in flags(spec).items():
                setattr(namespace, dest, value)
            setattr(namespace, self.dest, path)

    p.add_argument("--config", action=ConfigAction, metavar="FILE", default=None,
                   help="take the run's settings from a JSON file (`uavtraffic run ... "
                        "--write-config FILE` writes one); flags after it override it")

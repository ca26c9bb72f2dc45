"""Shared test helpers and the suite's tiers.

Helpers (``from conftest import uav, one_error_line, free_udp_port``): the ``uavtraffic``
command as a subprocess, the bad-input contract's one-line check, free loopback ports.
The SITL's port layout helpers (free_base, Sitl, sitl) stay in test_sitl_util.

Tiers: tests that take more than about 10 s on a busy 2-core machine are marked ``slow``
(``python -m pytest -m "not slow"`` is the fast tier); tests that start SITL processes and
companions over loopback are marked ``loop``.  The marks are listed here, by file and test
name, so that they are in one place; a name listed for a collected file that matches no
test is an error (a renamed test would otherwise silently leave its tier).
"""
from __future__ import annotations

import socket
import subprocess
import sys
from typing import Mapping

import pytest

UAV = [sys.executable, "-m", "uavtraffic"]


def uav(*argv: str, timeout: float = 300,
        env: Mapping[str, str] | None = None) -> subprocess.CompletedProcess:
    """``uavtraffic ARGV…`` in a fresh process, its output captured as text."""
    return subprocess.run(UAV + list(argv), capture_output=True, text=True, timeout=timeout,
                          env=env)


def one_error_line(r: subprocess.CompletedProcess) -> str:
    """The bad-input contract: exactly one non-empty line on stderr, no traceback; returns it."""
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    return lines[0]


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# file -> test names (without parameters) marked slow; "*" marks the whole file
SLOW: dict[str, set[str]] = {}
# files whose tests start SITL processes and companions over loopback
LOOP: set[str] = set()


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    files = {}
    for item in items:
        file = item.path.name
        files.setdefault(file, item.path)
        wanted = SLOW.get(file, set())
        if "*" in wanted or getattr(item, "originalname", item.name) in wanted:
            item.add_marker(pytest.mark.slow)
        if file in LOOP:
            item.add_marker(pytest.mark.loop)
    stale = [f"{file}::{name}" for file, path in files.items()
             for name in SLOW.get(file, set()) - {"*"}
             if f"def {name}(" not in path.read_text()]
    if stale:
        raise pytest.UsageError(f"conftest.SLOW names tests that do not exist: {', '.join(stale)}")

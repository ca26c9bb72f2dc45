"""Shared test helpers and the suite's tiers.

Helpers (``from conftest import uav, one_error_line, free_udp_port``): the ``uavtraffic``
command as a subprocess, the bad-input contract's one-line check, free loopback ports.
The SITL's port layout helpers (free_base, Sitl, sitl) stay in test_sitl_util.

Tiers: tests that take more than about 10 s on a busy 2-core machine are marked ``slow``
(``python -m pytest -m "not slow"`` is the fast tier); tests that start SITL processes and
companions over loopback are marked ``loop``.  The marks are listed here, by file and test
name (MARKS), so that they are in one place; a name listed for a collected file that
matches no test is an error (a renamed test would otherwise silently leave its tier).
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


ALL = "*"
# marker -> file -> the test names (without parameters) it marks; ALL marks the whole file
MARKS: dict[str, dict[str, set[str]]] = {
    "slow": {},
    "loop": {
        **dict.fromkeys(["test_run_job.py", "test_run_agreement.py", "test_run_errors.py",
                         "test_run_trajectory.py", "test_readme_snippet.py", "test_logs_run.py",
                         "test_sitl_ardupilot.py", "test_sitl_clock.py", "test_sitl_faults.py",
                         "test_sitl_fuzz.py", "test_sitl_log.py", "test_sitl_mavsdk.py",
                         "test_sitl_mission.py", "test_sitl_params.py", "test_sitl_safety.py",
                         "test_sitl_setpoints.py"], {ALL}),
        "test_mvp.py": {"test_mvp_flies_over_mavlink", "test_mvp_is_validated_like_cv_and_fifo"},
        "test_live.py": {"test_run_live_streams_while_it_flies_and_results_do_not_change"},
        "test_plugin_example.py": {"test_example_flies_over_mavlink_in_lockstep",
                                   "test_module_name_plugin_evolves_scans_and_validates"},
        "test_plugins.py": {"test_mavlink_run_ends_when_a_companion_controller_fails"},
        "test_validate.py": {"test_validate_end_to_end_with_a_companion_really_lost"},
        "test_bridge_link.py": {"test_mavsdk_shaped_flight_against_the_sitl"},
        "test_bad_input.py": {"test_run_with_a_port_in_use_exits_2"},
    },
}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    files = {}
    for item in items:
        files.setdefault(item.path.name, item.path)
        name = getattr(item, "originalname", item.name)
        for marker, table in MARKS.items():
            wanted = table.get(item.path.name, set())
            if ALL in wanted or name in wanted:
                item.add_marker(getattr(pytest.mark, marker))
    stale = [f"{marker}: {file}::{name}" for marker, table in MARKS.items()
             for file, path in files.items() for name in table.get(file, set()) - {ALL}
             if f"def {name}(" not in path.read_text()]
    if stale:
        raise pytest.UsageError(f"conftest.MARKS names tests that do not exist: {', '.join(stale)}")

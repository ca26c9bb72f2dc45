"""`uavtraffic run` limits said up front and failing children's stderr in its error."""
from __future__ import annotations

import socket
import subprocess

from conftest import UAV
from test_sitl_util import free_base

PY = UAV


def test_run_refuses_fleet_beyond_sysid_space_in_one_line(tmp_path) -> None:
    p = subprocess.run(PY + ["run", "--n", "1001", "--log", str(tmp_path / "x.mcap")],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "at most 1000 vehicles" in lines[0], p.stderr
    assert not (tmp_path / "x.mcap").exists()


def test_run_shows_the_failing_sitls_stderr(tmp_path) -> None:
    base = free_base(2)
    hog = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    hog.bind(("127.0.0.1", base + 1))                  # vehicle 2's offboard port
    try:
        p = subprocess.run(PY + ["run", "--n", "2", "--duration", "40", "--base-port", str(base),
                                 "--log", str(tmp_path / "y.mcap")],
                           capture_output=True, text=True, timeout=120)
    finally:
        hog.close()
    assert p.returncode == 2                           # a port in use is bad input
    assert "SITL refused to start" in p.stderr         # the SITL's own error, shown
    assert f"127.0.0.1:{base + 1} (vehicle 2 offboard link) is already in use" in p.stderr

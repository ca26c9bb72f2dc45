"""A fleet that does not fit in memory is refused before anything is allocated, in one line
with exit status 2 and the bound; the estimate behind it covers what a run really uses."""
import os
import subprocess
import sys

import pytest

from traffic_algos.sim.memory import MEMORY_ENV, fleet_memory_bytes, largest_fleet, memory_problem

PY = [sys.executable, "-m", "uavtraffic"]


def sim(*argv, env=None, timeout=300):
    return subprocess.run(PY + ["sim", *argv], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


def test_a_fleet_beyond_the_memory_is_refused_in_one_line():
    r = sim("--n", "50000", "--duration", "40", env={MEMORY_ENV: str(10**9)})
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "--n" in lines[0] and f"at most {largest_fleet(10**9)} agents fit" in lines[0], lines[0]
    assert r.stdout == ""


def test_the_bound_follows_the_memory(monkeypatch):
    monkeypatch.setenv(MEMORY_ENV, str(fleet_memory_bytes(1000)))
    assert memory_problem(1000) is None
    assert "1001 agents need" in memory_problem(1001)
    monkeypatch.setenv(MEMORY_ENV, "lots")
    with pytest.raises(ValueError, match=MEMORY_ENV):
        memory_problem(10)


def test_a_bad_memory_setting_is_one_line():
    r = sim("--n", "10", "--duration", "40", env={MEMORY_ENV: "lots"})
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr


@pytest.mark.slow
def test_the_estimate_covers_a_real_run():
    """The sim's own peak RSS, read by a fresh parent whose only child it is (this worker's
    RUSAGE_CHILDREN holds the largest of every child it ever had)."""
    probe = ("import resource, subprocess, sys; "
             "r = subprocess.run(sys.argv[1:], capture_output=True); "
             "print(r.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)")
    r = subprocess.run([sys.executable, "-c", probe, *PY, "sim", "--n", "5000", "--duration", "31",
                        "--json"], capture_output=True, text=True, timeout=300)
    rc, peak_kib = map(int, r.stdout.split())
    assert rc == 0, r.stderr
    assert peak_kib * 1024 > 50 * 2**20              # it did measure the 5000-agent sim
    assert peak_kib * 1024 <= fleet_memory_bytes(5000), (peak_kib * 1024, fleet_memory_bytes(5000))

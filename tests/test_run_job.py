"""`uavtraffic run` / `uavtraffic companions` end to end over loopback UDP, with faults.

Small fleets and short scenarios keep this file at about a minute of CI time.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import time
from pathlib import Path


import pytest

from conftest import UAV, children_of
from logs.reader import logged_until_s, read_run
from test_sitl_util import free_base

PY = UAV


def base_port() -> int:
    """A port layout (up to 12 vehicles) that was free a moment ago."""
    return free_base(12)


def run_cmd(*extra: str, port: int, log: Path) -> list[str]:
    return PY + ["run", "--n", "4", "--mfp", "30", "--duration", "40", "--json",
                 "--base-port", str(port), "--log", str(log), *extra]


def wait_for(pred, timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.05)


def start_run(extra: tuple[str, ...], log: Path, ready, timeout_s: float,
              tries: int = 4) -> subprocess.Popen:
    """`run` with ``extra`` flags on a port layout that was free a moment ago, returned once
    ``ready()`` holds.  A run that exits first fails the test with its stderr, except for a
    port another test took between the check and the bind: that is retried on a fresh layout."""
    for _ in range(tries):
        job = subprocess.Popen(run_cmd(*extra, port=base_port(), log=log),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        end = time.monotonic() + timeout_s
        while job.poll() is None and not ready():
            if time.monotonic() > end:
                job.kill()
                raise AssertionError(f"run not ready in {timeout_s} s: {job.communicate()[1]}")
            time.sleep(0.05)
        if job.poll() is None:
            return job
        err = job.communicate()[1]
        if job.returncode != 2 or "already in use" not in err:
            raise AssertionError(f"run exited {job.returncode} early: {err}")
        log.unlink(missing_ok=True)
    raise AssertionError(f"no free port layout in {tries} tries: {err}")


def test_run_small_fleet_reports_metrics_and_log(tmp_path):
    log = tmp_path / "run.mcap"
    p = subprocess.run(run_cmd(port=base_port(), log=log), capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    for key in ("v_eff", "collision_risk", "collisions", "flux", "fitness", "min_separation",
                "mfp", "sim_s", "wall_s", "losses"):
        assert key in out
    assert out["losses"]["companions"] == [] and out["losses"]["failsafe_vehicles"] == []
    assert abs(out["sim_s"] - 40.0) < 0.5
    assert 1.0 < out["v_eff"] <= 4.0
    assert out["late_fraction"] == 0.0
    run = read_run(log)                        # the SITL's log carries the scenario config
    assert run.config["t0_s"] == out["t0_s"] and run.config["v0_m_s"] == 4.0
    m = subprocess.run(PY + ["metrics", str(log), "--json"], capture_output=True, text=True, timeout=60)
    if m.returncode == 0:                      # same numbers from `uavtraffic metrics`
        assert abs(json.loads(m.stdout.strip().splitlines()[-1])["v_eff"] - out["v_eff"]) < 1e-9


def test_run_ardupilot_flavour(tmp_path):
    p = subprocess.run(run_cmd("--flavour", "ardupilot", port=base_port(), log=tmp_path / "a.mcap"),
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["flavour"] == "ardupilot" and out["v_eff"] > 1.0 and not out["losses"]["companions"]


def test_run_with_signing(tmp_path):
    p = subprocess.run(run_cmd("--signing-key", "ab" * 32, port=base_port(), log=tmp_path / "s.mcap"),
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["v_eff"] > 1.0 and not out["losses"]["companions"]


def test_killed_companion_fails_safe_and_is_reported(tmp_path):
    """SIGKILL one of two companion processes mid-run: its vehicles hold (PX4 offboard-loss
    failsafe), the others fly on, the summary names the lost agents."""
    log = tmp_path / "k.mcap"
    # paced in vehicle time (--speed 4: 22 s start + 60 s scenario ≈ 20 s wall), so the kill
    # lands mid-scenario however fast the machine is; lockstep would race past it
    job = start_run(("--companion-procs", "2", "--speed", "4", "--duration", "60"), log,
                    lambda: (logged_until_s(log) or 0.0) > 5.0, 60)
    try:
        wait_for(lambda: children_of(job.pid, "--agents 1,3"), 30)
        wait_for(lambda: (logged_until_s(log) or 0.0) > 40.0, 60)   # mid-scenario                          # ≈ 40 s of vehicle time: mid-scenario
        for pid in children_of(job.pid, "--agents 1,3"):
            os.kill(pid, signal.SIGKILL)
        out, err = job.communicate(timeout=120)
    finally:
        if job.poll() is None:
            job.kill()
    assert job.returncode == 0, err
    res = json.loads(out.strip().splitlines()[-1])
    assert res["losses"]["companions"] == [1, 3]
    assert res["losses"]["failsafe_vehicles"] == [1, 3]
    assert abs(res["sim_s"] - 60.0) < 0.5


def test_injected_companion_fault_continues(tmp_path):
    p = subprocess.run(run_cmd("--fault", "2@35", "--lockstep-timeout", "0.3", port=base_port(),
                               log=tmp_path / "f.mcap"), capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["losses"]["companions"] == [2] and out["losses"]["failsafe_vehicles"] == [2]


def test_killed_sitl_ends_run_with_clear_message_and_keeps_log(tmp_path):
    log = tmp_path / "s.mcap"
    job = start_run(("--duration", "600"), log,
                    lambda: log.exists() and log.stat().st_size > 300_000, 60)
    try:
        for pid in children_of(job.pid, " sitl "):
            os.kill(pid, signal.SIGKILL)
        out, err = job.communicate(timeout=60)
    finally:
        if job.poll() is None:
            job.kill()
    assert job.returncode == 1
    assert "SITL exited unexpectedly (signal SIGKILL)" in err and str(log) in err
    assert len(err.strip().splitlines()) == 1
    run = read_run(log)                        # what was flushed is still readable
    assert run.truncated and run.times_s[-1] > 10.0
    assert not children_of(job.pid, "companions")


@pytest.mark.slow
def test_ctrl_c_stops_everything(tmp_path):
    log = tmp_path / "c.mcap"
    # past take-off (t0 = 22 s) and the 30 s transient, so there are metrics to report
    job = start_run(("--duration", "600"), log, lambda: (logged_until_s(log) or 0.0) > 60.0, 150)
    try:
        kids = children_of(job.pid, "uavtraffic")
        job.send_signal(signal.SIGINT)
        out, err = job.communicate(timeout=60)
    finally:
        if job.poll() is None:
            job.kill()
    assert job.returncode == 130
    line = err.strip().splitlines()[-1]
    assert "interrupted at t = " in line and "of 6" in line and f"log kept: {log}" in line, err
    assert all(not Path(f"/proc/{k}").exists() or "zombie" in Path(f"/proc/{k}/status").read_text()
               for k in kids)
    run = read_run(log)
    assert not run.truncated                   # the SITL closed its log cleanly ...
    stop = run.interrupted_at_s                # ... and it says the run stopped early
    assert stop is not None and not run.complete and 0 < stop < 600
    assert f"t = {stop:.1f} s" in line or abs(float(line.split("t = ")[1].split()[0]) - stop) < 2
    summary = json.loads(out.strip().splitlines()[-1])    # run's own summary, as interrupted
    assert summary["complete"] is False and summary["interrupted_at_s"] == pytest.approx(stop)
    assert summary["samples"] > 0 and summary["log"] == str(log)
    _reports_interrupted(log, stop)


def _reports_interrupted(log: Path, stop: float) -> None:
    """`log info`, `metrics` and `plot` of a closed but interrupted log say so."""
    from logs.plot import run_title

    info = json.loads(subprocess.run(PY + ["log", "info", str(log), "--json"], capture_output=True,
                                     text=True, timeout=60, check=True).stdout)
    assert info["complete"] is False and abs(info["interrupted_at_s"] - stop) < 1.0
    text = subprocess.run(PY + ["log", "info", str(log)], capture_output=True, text=True,
                          timeout=60, check=True).stdout
    assert "status: interrupted at t = " in text and "status: complete" not in text
    m = subprocess.run(PY + ["metrics", str(log)], capture_output=True, text=True, timeout=60)
    assert m.returncode == 0, m.stderr
    assert f"interrupted at t = {stop:.1f} s of 6" in m.stdout.splitlines()[0]
    mj = subprocess.run(PY + ["metrics", str(log), "--json"], capture_output=True, text=True,
                        timeout=60, check=True).stdout
    assert json.loads(mj)["complete"] is False
    assert f"interrupted at t = {stop:.1f} s" in run_title(read_run(log))


def test_companion_on_silent_port_gives_up_with_one_line():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    t = time.monotonic()
    p = subprocess.run(PY + ["companions", "--n", "2", "--agents", "0", "--connect-timeout", "1",
                             "--connect-base", f"udpin:127.0.0.1:{port}"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 1
    lines = [ln for ln in p.stderr.strip().splitlines() if "agent 0" in ln]
    assert len(lines) == 1 and "no autopilot heartbeat" in lines[0] and str(port) in lines[0]
    assert time.monotonic() - t < 20


PX4_OFFBOARD = 6 << 16        # HEARTBEAT.custom_mode: PX4's main mode OFFBOARD
ARMED = 128                   # MAV_MODE_FLAG_SAFETY_ARMED


def _wait_flying(gcs: socket.socket, sysids: set[int], timeout_s: float) -> None:
    """Until the GCS stream's HEARTBEATs show every vehicle in ``sysids`` armed in OFFBOARD:
    their companions have finished setting up and fly."""
    from pymavlink.dialects.v20 import common as mavlink2
    mav, flying, t_end = mavlink2.MAVLink(None), set(), time.monotonic() + timeout_s
    mav.robust_parsing = True
    while flying != sysids:
        if time.monotonic() > t_end:
            raise AssertionError(f"only {sorted(flying)} of {sorted(sysids)} flew within {timeout_s} s")
        try:
            data = gcs.recv(65535)
        except socket.timeout:
            continue
        for m in mav.parse_buffer(data) or []:
            if (m.get_type() == "HEARTBEAT" and m.base_mode & ARMED
                    and m.custom_mode & 0xFF0000 == PX4_OFFBOARD):
                flying.add(m.get_srcSystem())


def test_companions_exit_when_sitl_dies(tmp_path):
    port = base_port()
    ready = tmp_path / "ready"
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.5)
    comp = subprocess.Popen(PY + ["companions", "--n", "2", "--lockstep", "--link-timeout", "1",
                                  "--connect-timeout", "120",   # a busy machine's SITL start-up
                                  "--connect-base", f"udpin:127.0.0.1:{port - 40}",
                                  "--ready-file", str(ready)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sitl = None
    try:
        wait_for(ready.exists, 30)
        sitl = subprocess.Popen(PY + ["sitl", "--n", "2", "--lockstep", "--base-port", str(port),
                                      "--gcs-remote", str(gcs.getsockname()[1]), "--quiet"],
                                stderr=subprocess.DEVNULL)
        _wait_flying(gcs, {1, 2}, 90)          # both companions through their set-up
        sitl.kill()
        out, err = comp.communicate(timeout=60)
    finally:
        gcs.close()
        for p in (comp, sitl):
            if p is not None and p.poll() is None:
                p.kill()
    assert comp.returncode == 1
    assert err.count("silent for 1 s") == 2, err


def test_lockstep_run_is_deterministic(tmp_path):
    """--lockstep-wait-all holds t=0 until every vehicle is under control, so the same seed
    gives the same run whatever the processes' start-up timing."""
    outs = []
    for k in range(2):
        p = subprocess.run(run_cmd("--seed", "3", "--n", "12", port=base_port(),
                                   log=tmp_path / f"d{k}.mcap"),
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr
        outs.append(json.loads(p.stdout.strip().splitlines()[-1]))
    for key in ("v_eff", "collision_risk", "collisions", "min_separation", "samples"):
        assert outs[0][key] == outs[1][key]


def test_companion_failing_setup_ends_run_instead_of_hanging(tmp_path):
    """The lockstep clock is held until every vehicle is set up: a companion that dies in
    setup must end the job with a clear line, not leave it waiting."""
    p = subprocess.run(run_cmd("--fault", "1@0", port=base_port(), log=tmp_path / "h.mcap"),
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 1
    assert "could not set its vehicle up" in p.stderr and "agent 1" in p.stderr

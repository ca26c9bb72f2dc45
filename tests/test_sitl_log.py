"""--log: the SITL writes one MCAP per run (true state at 10 Hz, events, targets, raw frames)."""
from __future__ import annotations

import json
import math
import os
import time

import numpy as np
from pymavlink import mavutil

from logs import reader
from test_sitl_util import command, connect, latest, sitl

M = mavutil.mavlink


def test_log_holds_state_events_targets_and_frames(tmp_path) -> None:
    path = str(tmp_path / "run.mcap")
    with sitl(2, "--speed", "4", "--log", path, "--seed", "3") as s:
        m = connect(s.remote(0))
        assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert command(m, M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7)) == M.MAV_RESULT_ACCEPTED
        utm = m.mav.utm_global_position_encode(
            time=0, uas_id=bytes(18), lat=473977420, lon=85455940, alt=490000, relative_alt=0,
            vx=0, vy=0, vz=0, h_acc=0, v_acc=0, vel_acc=0, next_lat=473978420, next_lon=85455940,
            next_alt=498000, update_rate=20, flight_state=3, flags=0)
        m.write(utm.pack(m.mav))
        t0 = time.monotonic()
        while latest(m, "LOCAL_POSITION_NED").z > -2.0:
            assert time.monotonic() - t0 < 10
        time.sleep(0.5)
        s.stop()
    assert os.path.getsize(path) > 0
    run = reader.read_run(path)
    assert run.n_vehicles == 2 and not run.truncated and run.summary is not None
    dt = np.diff(run.times_s)
    assert np.allclose(dt, 0.1, atol=1e-6)
    assert run.pos_ned_m[-1, 0, 2] < -2.0 and run.pos_ned_m[-1, 1, 2] == 0.0   # true state
    kinds = {e["kind"] for e in run.events if e["vehicle"] == 0}
    assert {"arming", "takeoff", "mode"} <= kinds
    cfg = run.config
    for key in ("home", "flavour", "n", "seed", "clock", "radio_params", "vehicle_params"):
        assert key in cfg, key
    assert cfg["seed"] == 3 and cfg["flavour"] == "px4"
    nxt = run.tgt_next_ned_m[-1, 0]
    assert abs(nxt[0] - 11.1) < 0.2 and abs(nxt[2] + 10.0) < 0.1      # 1e-3 deg north, 498 m
    from mcap.reader import make_reader
    with open(path, "rb") as fh:
        topics = {ch.topic for ch in make_reader(fh).get_summary().channels.values()}
    assert {"/mavlink/v1/offboard/in", "/mavlink/v1/offboard/out"} <= topics


def test_metrics_and_plot_of_a_bare_sitl_log(tmp_path, capsys) -> None:
    """A `sitl --log` file without --run-config: metrics say what is missing and how to give
    it, then work with --v0/--mfp; the plot title does not invent a 3D run or an MFP."""
    from logs.plot import infer_dim, plot_title
    from uavtraffic.cli import main

    path = str(tmp_path / "bare.mcap")
    with sitl(2, "--speed", "10", "--duration", "35", "--log", path) as s:
        t0 = time.monotonic()
        while s.proc.poll() is None:
            assert time.monotonic() - t0 < 60
            time.sleep(0.1)
    assert main(["metrics", path]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "v0_m_s and mfp_m" in err[0] and "--v0 M/S --mfp M" in err[0]
    assert main(["metrics", path, "--v0", "4", "--mfp", "25", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["mfp"] == 25.0 and out["samples"] > 0
    assert main(["metrics", path, "--v0", "4", "--mfp", "25"]) == 0   # the heading uses them
    head = capsys.readouterr().out.splitlines()[0]
    assert head == f"uavtraffic metrics: {path}: N=2, MFP=25 m, v0=4 m/s, seed=0", head
    run = reader.read_run(path)
    dim = infer_dim(run.pos_ned_m)
    assert dim == 2
    assert plot_title(run.config, dim, run.n_vehicles, "sitl") == "sitl log, 2D, N=2, seed=0"

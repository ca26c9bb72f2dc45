"""Noise off, the lockstep MAVLink loop flies the fast path's trajectories tick for tick.

With GPS and turbulence noise switched off both paths are deterministic functions of the
same initial positions and targets, so any difference in tick order, radio delay,
neighbour timeout or setpoint timing would show up at once.  What remains is the
MAVLink start state (hovering within mm of the start point) and the wire quantisation of
UTM_GLOBAL_POSITION (1 cm, 1 cm/s): the trajectories stay within a few cm for 20 s.

Both paths fly the 5 m capture rule, passed to the companions as ``--r-target 5`` (so the
flag's way to them is checked too).  Under the 10 m default these six agents meet closer
between 11 and 16 s, and the repulsion amplifies the 1 cm quantisation like any chaotic
interaction: measured 0.047 m at 15.0 s, 0.17 m at 15.6 s, 1.7 m at 20 s — not a mismatch of
the two paths, which agree within 5 mm for the first 10 s there as well.
"""
from __future__ import annotations

import json
from pathlib import Path
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np

from logs.reader import read_run
from sitl.world import VehicleParams
import traffic_algos
from traffic_algos.algorithms.params import default_params
from traffic_algos.sim.fastpath import FleetSim, SimConfig
from traffic_algos.sim.scenarios import Scenario, initial_positions
from test_sitl_util import free_base

N, SEED, T_S, START_S = 6, 1, 25.0, 22.0
R_TARGET_M = 5.0
QUIET = VehicleParams(sigma_gps_xy_m2_s2=0.0, sigma_outer_xy_m2_s3=0.0)
SITL = textwrap.dedent("""
    import json, sys
    from uavtraffic.commands.sitl import open_log
    from sitl.server import ServerConfig, SitlServer, write_ready_file
    from sitl.world import VehicleParams
    n, log, spawn, dur, base, ready = sys.argv[1:7]
    cfg = ServerConfig(n=int(n), lockstep=True, lockstep_wait_all=True, base_port=int(base),
                       log=log, spawn_ned_m=json.load(open(spawn))["pos_ned_m"],
                       duration_s=float(dur), gcs=False,
                       vehicle=VehicleParams(sigma_gps_xy_m2_s2=0.0, sigma_outer_xy_m2_s3=0.0))
    srv = SitlServer(cfg)
    srv.open()
    srv.log = open_log(cfg)
    srv.run(lambda: write_ready_file(ready, cfg))
    srv.close()
""")


def test_noise_free_lockstep_run_tracks_fast_path(tmp_path):
    sc = Scenario(n=N, mfp_m=30.0, r_target_m=R_TARGET_M)
    fast = FleetSim(SimConfig(scenario=sc, params=default_params("cv"), duration_s=T_S,
                              seed=SEED, vehicle=QUIET)).advance(10 ** 6)
    spawn = initial_positions(sc, np.random.default_rng(SEED))
    spawn[:, 2] = 0.0
    (tmp_path / "spawn.json").write_text(json.dumps({"pos_ned_m": spawn.tolist()}))
    (tmp_path / "quiet_sitl.py").write_text(SITL)
    base = free_base(N)
    py = [sys.executable]
    hand_tuned = Path(traffic_algos.__file__).parent / "paramsets" / "cv_default.json"
    comp = subprocess.Popen(py + ["-m", "uavtraffic", "companions", "--n", str(N), "--mfp", "30",
                                  "--params", str(hand_tuned),
                                  "--seed", str(SEED), "--r-target", str(R_TARGET_M), "--lockstep", "--start-s", str(START_S),
                                  "--connect-base", f"udpin:127.0.0.1:{base - 40}",
                                  "--ready-file", str(tmp_path / "c.ready"), "--json"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 30
        while not (tmp_path / "c.ready").exists():
            assert time.monotonic() < end and comp.poll() is None
            time.sleep(0.05)
        log = tmp_path / "quiet.mcap"
        subprocess.run(py + [str(tmp_path / "quiet_sitl.py"), str(N), str(log), str(tmp_path / "spawn.json"),
                             str(START_S + T_S), str(base), str(tmp_path / "ready")],
                       check=True, timeout=120, env={**os.environ, "PYTHONPATH": os.getcwd()})
    finally:
        comp.send_signal(signal.SIGINT)
        comp.wait(20)
    run = read_run(log)
    for tau in (0.5, 2.0, 5.0, 10.0, 20.0):
        a = fast.pos_ned_m[np.argmin(np.abs(fast.times_s - tau))]
        b = run.pos_ned_m[np.argmin(np.abs(run.times_s - (START_S + tau)))]
        assert np.abs(a - b).max() < 0.05, (tau, np.abs(a - b).max())
    moved = np.linalg.norm(fast.pos_ned_m[-1] - fast.pos_ned_m[0], axis=1)
    assert moved.min() > 20.0                 # they really flew (and met: t_del = 1 s)

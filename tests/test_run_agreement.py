"""Fast path vs lockstep MAVLink: the same story over several seeds (docs/PATHS.md).

The two paths share the initial positions, targets, controllers, world and radio models,
but not the random draws (the SITL's noise streams and the pre-scenario takeoff are its
own), so they are compared as distributions: per seed the v_eff difference d_s; the mean
of d_s must be within 3 standard errors of 0 (and below 0.35 m/s outright), and the
collision totals must be Poisson-compatible (|z| < 3).  A delay of 3 s makes collisions
frequent enough to compare.  The long comparison is bench/agreement.py.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys

PY = [sys.executable, "-m", "uavtraffic"]
SEEDS = (0, 1, 2, 3)
ARGS = ["--n", "10", "--mfp", "25", "--duration", "100", "--t-del", "3", "--json"]


def _json(cmd: list[str]) -> dict:
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_lockstep_mavlink_agrees_with_fast_path(tmp_path):
    port = 36040 + (os.getpid() % 50) * 20
    d, cs, cr = [], 0, 0
    for s in SEEDS:
        sim = _json(PY + ["sim", *ARGS, "--seed", str(s)])
        run = _json(PY + ["run", *ARGS, "--seed", str(s), "--base-port", str(port),
                          "--log", str(tmp_path / f"{s}.mcap")])
        assert not run["losses"]["companions"]
        d.append(run["v_eff"] - sim["v_eff"])
        cs += sim["collisions"]
        cr += run["collisions"]
    mean = sum(d) / len(d)
    se = math.sqrt(sum((x - mean) ** 2 for x in d) / (len(d) - 1) / len(d))
    assert abs(mean) < max(3 * se, 0.05), (d, mean, se)
    assert abs(mean) < 0.35, d
    z = 0.0 if cs + cr == 0 else (cr - cs) / math.sqrt(cs + cr)
    assert cs + cr > 0 and abs(z) < 3.0, (cs, cr)

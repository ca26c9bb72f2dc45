"""Fast path vs lockstep MAVLink: the same story over several seeds (docs/PATHS.md).

The two paths share the initial positions, targets, controllers, world and radio models,
but not the random draws (the SITL's noise streams and the pre-scenario takeoff are its
own), so they are compared as distributions.  v_eff: the mean over seeds of the per-seed
difference must be below 0.3 m/s (7.5 % of v0); measured per-seed sd of the difference is
0.15 m/s here, so that is 4 standard errors.  Collisions: the totals must pass a Poisson
test with overdispersion phi = 2 (a close pass can enter r_coll several times),
|a - b| / sqrt(phi (a + b)) < 3.  A 3 s delay makes collisions frequent enough to compare.
The longer comparison is bench/agreement.py (figures in docs/PATHS.md).
"""
from __future__ import annotations

import json
import math
import subprocess
from typing import Callable

from conftest import UAV
from test_sitl_util import run_on_free_ports

PY = UAV
SEEDS = (0, 1, 2, 3)
ARGS = ["--n", "20", "--mfp", "25", "--duration", "100", "--t-del", "3", "--json"]
V_EFF_TOL_M_S = 0.3
PHI = 2.0


def _json(cmd: list[str] | Callable[[int], list[str]]) -> dict:
    """The last JSON line of ``cmd`` (a ``run`` is given as a function of its base port)."""
    p = (run_on_free_ports(cmd, n=20) if callable(cmd)
         else subprocess.run(cmd, capture_output=True, text=True, timeout=300))
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_lockstep_mavlink_agrees_with_fast_path(tmp_path):
    d, cs, cr = [], 0, 0
    for s in SEEDS:
        sim = _json(PY + ["sim", *ARGS, "--seed", str(s)])
        run = _json(lambda port: PY + ["run", *ARGS, "--seed", str(s), "--base-port",
                                       str(port), "--log", str(tmp_path / f"{s}.mcap")])
        assert not run["losses"]["companions"]
        d.append(run["v_eff"] - sim["v_eff"])
        cs += sim["collisions"]
        cr += run["collisions"]
    mean = sum(d) / len(d)
    assert abs(mean) < V_EFF_TOL_M_S, d
    assert cs + cr > 0
    z = (cr - cs) / math.sqrt(PHI * (cs + cr))
    assert abs(z) < 3.0, (cs, cr)

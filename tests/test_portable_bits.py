"""A run's bits must not depend on which SIMD code numpy picks for this CPU.

numpy dispatches some array functions to AVX-512 code whose last bits differ from the
scalar ones (its vectorised ``power`` did: the closed-form segment coefficients, and with
them every run, came out different on AVX-512 machines, so goldens and evolutions recorded
on one machine did not reproduce on another).  The same short run is flown in two fresh
processes, one with numpy limited to its baseline SIMD, and must agree bit for bit.  On a
CPU without AVX-512 both processes take the same code and the test passes trivially.
"""
from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest

RUN = r"""
import hashlib
import numpy as np
from traffic_algos.algorithms.params import default_params
from traffic_algos.sim.fastpath import FleetSim, SimConfig
from traffic_algos.sim.scenarios import Scenario
from sitl.world import segment_coefficients
h = hashlib.sha256()
for algo in ("cv", "fifo"):
    sim = FleetSim(SimConfig(scenario=Scenario(n=30, mfp_m=25.0), params=default_params(algo),
                             seed=3))
    smp = sim.advance(60)
    for a in (smp.pos_ned_m, smp.vel_ned_m_s, sim.gerr_p, sim.vsp):
        h.update(np.ascontiguousarray(a).tobytes())
for c in segment_coefficients(0.5, 0.01, np.array([0.3, 0.3, 0.1]), 20):
    h.update(c.tobytes())
print(h.hexdigest())
"""
BASELINE_ONLY = "X86_V3 X86_V4 AVX512_ICL AVX512_SPR"


def _digest(extra_env: dict[str, str]) -> str:
    env = {**os.environ, **extra_env}
    r = subprocess.run([sys.executable, "-c", RUN], capture_output=True, text=True, env=env,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"),
                    reason="numpy's x86 SIMD dispatch names")
def test_runs_do_not_depend_on_numpys_simd_dispatch():
    native = _digest({})
    baseline = _digest({"NPY_DISABLE_CPU_FEATURES": BASELINE_ONLY})
    assert native == baseline

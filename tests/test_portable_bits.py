"""A run's bits must not depend on which SIMD code numpy or OpenBLAS picks for this CPU.

numpy dispatches some array functions to AVX-512 code whose last bits differ from the
scalar ones (its vectorised ``power`` did), and OpenBLAS picks a dot-product kernel per CPU,
each summing in its own order: the closed-form segment coefficients, and with them every
run, came out different from one machine to another, so goldens and evolutions recorded on
one machine did not reproduce on the next.  The same short run is flown in fresh processes:
as this CPU runs it, with numpy limited to its baseline SIMD, and with OpenBLAS's oldest
x86-64 kernels (Prescott, which every x86-64 CPU runs); all must agree bit for bit.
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
def test_runs_do_not_depend_on_the_cpus_simd_kernels():
    native = _digest({})
    assert _digest({"NPY_DISABLE_CPU_FEATURES": BASELINE_ONLY}) == native
    assert _digest({"OPENBLAS_CORETYPE": "Prescott"}) == native

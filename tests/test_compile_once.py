"""Processes that start together on a cold kernel cache compile the tick loop once: the
first call of a generated loop holds a lock on it, the others wait and load numba's cache
(an evolution's workers used to compile the same loop each, ~10 s of CPU apiece)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

CHILD = """
import json, sys
from traffic_algos.sim.fastpath import FleetSim, SimConfig
from traffic_algos.sim.scenarios import Scenario
from traffic_algos.algorithms.params import default_params
sim = FleetSim(SimConfig(scenario=Scenario(n=4, mfp_m=30.0), params=default_params("cv"),
                         duration_s=2.0))
sim.advance(20)
print(json.dumps({"misses": sum(sim.loop.fn.stats.cache_misses.values()),
                  "hits": sum(sim.loop.fn.stats.cache_hits.values())}))
"""


def test_two_processes_on_a_cold_cache_compile_the_loop_once(tmp_path):
    env = {**os.environ, "UAVTRAFFIC_KERNEL_DIR": str(tmp_path / "kernels")}
    procs = [subprocess.Popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for _ in range(2)]
    outs = []
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
        outs.append(json.loads(out.strip().splitlines()[-1]))
    assert sorted(o["misses"] for o in outs) == [0, 1]      # one compiled, one loaded it
    assert sorted(o["hits"] for o in outs) == [0, 1]

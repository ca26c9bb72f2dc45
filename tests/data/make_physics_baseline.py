"""Write ``physics_baseline.json``: per-seed v_eff, ψ and collisions of the fast path.

Run on the reference code (``python tests/data/make_physics_baseline.py``).  The slow test
``tests/test_physics_equivalence.py`` reruns the same cases on the current code and checks
that each metric's seed distribution agrees with this one (two-sample tests at 99 %): the
random streams may change, the physics may not.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from traffic_algos.algorithms.params import default_params  # noqa: E402
from traffic_algos.sim.fastpath import SimConfig, run_sim  # noqa: E402
from traffic_algos.sim.scenarios import Scenario  # noqa: E402

OUT = Path(__file__).with_name("physics_baseline.json")
ALGOS = ("cv", "fifo", "mvp")
SCENARIOS = ("random", "star")
N, MFP_M, DURATION_S = 100, 20.0, 300.0   # denser than the paper's 25 m: ψ and collisions > 0
# The capture rule the baseline was flown with (the only rule before it became a scenario
# parameter); pinned so that the comparison is of physics, not of the default rule.
R_TARGET_M = 5.0
SEEDS = range(1000, 1020)


def case_metrics(algo: str, scenario: str, seed: int) -> dict:
    rule = {"r_target_m": R_TARGET_M} if "r_target_m" in Scenario.__dataclass_fields__ else {}
    cfg = SimConfig(scenario=Scenario(scenario, dim=2, n=N, mfp_m=MFP_M, **rule),
                    params=default_params(algo), duration_s=DURATION_S, seed=seed)
    m = run_sim(cfg).metrics
    return {"v_eff": m.v_eff, "psi": m.collision_risk, "collisions": m.collisions}


def main() -> None:
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip()
    cases = {}
    for algo in ALGOS:
        for sc in SCENARIOS:
            rows = [case_metrics(algo, sc, s) for s in SEEDS]
            cases[f"{algo}-{sc}"] = {k: [r[k] for r in rows] for k in rows[0]}
            print(algo, sc, {k: sum(v) / len(v) for k, v in cases[f"{algo}-{sc}"].items()},
                  flush=True)
    OUT.write_text(json.dumps({"commit": commit, "n": N, "mfp_m": MFP_M,
                               "duration_s": DURATION_S, "r_target_m": R_TARGET_M, "seeds": list(SEEDS),
                               "cases": cases}, indent=1) + "\n")


if __name__ == "__main__":
    main()

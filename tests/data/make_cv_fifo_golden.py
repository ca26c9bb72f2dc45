"""Write ``cv_fifo_golden.json``: CV and FIFO figures that must never change.

Run once on the reference code (``python tests/data/make_cv_fifo_golden.py``); the test
``tests/test_cv_fifo_golden.py`` recomputes the same figures and demands bit equality:
long evolutions ship results computed with that code.  The figures pin the 5 m capture
rule they were made with (LEGACY_R_TARGET_M), so a change of the default capture rule
leaves them valid: they test the kernel, not the default.
"""
from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from sitl.radio import RadioParams  # noqa: E402
from traffic_algos.algorithms.controllers import desired_velocity  # noqa: E402
from traffic_algos.algorithms.params import default_params  # noqa: E402
from traffic_algos.sim.fastpath import FleetSim, SimConfig, run_sim  # noqa: E402
from traffic_algos.sim.scenarios import LEGACY_R_TARGET_M, Scenario  # noqa: E402

OUT = Path(__file__).with_name("cv_fifo_golden.json")

# (algo, scenario, dim, n, mfp, duration, seed, t_del, loss_ratio)
RUNS = [
    ("cv", "random", 2, 100, 25.0, None, 1, 1.0, 0.0),
    ("fifo", "random", 2, 100, 25.0, None, 1, 1.0, 0.0),
    ("cv", "star", 3, 30, 20.0, 60.0, 2, 1.0, 0.0),
    ("fifo", "star", 3, 30, 20.0, 60.0, 2, 1.0, 0.0),
    ("cv", "edge", 2, 40, 25.0, 80.0, 3, 0.0, 0.3),
    ("fifo", "cross", 2, 40, 40.0, 80.0, 4, 2.0, 0.3),
]


def state_digest(sim: FleetSim) -> str:
    h = hashlib.sha256()
    for a in (sim.pos, sim.vel, sim.gerr_p, sim.gerr_v, sim.vsp, sim.tgt_idx):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def sim_config(algo, name, dim, n, mfp, duration, seed, t_del, loss) -> SimConfig:
    return SimConfig(scenario=Scenario(name, dim=dim, n=n, mfp_m=mfp, r_target_m=LEGACY_R_TARGET_M),
                     params=default_params(algo), duration_s=duration, seed=seed,
                     radio=RadioParams(t_del_s=t_del, loss_ratio=loss))


def run_figures(spec) -> dict:
    cfg = sim_config(*spec)
    metrics = run_sim(cfg).metrics.to_dict()
    sim = FleetSim(cfg)
    sim.advance(150)
    return {"spec": list(spec), "metrics": metrics, "state_after_150_ticks": state_digest(sim)}


def controller_cases(algo: str, k: int = 40) -> list:
    rng = np.random.default_rng(123)
    out = []
    for _ in range(k):
        m = int(rng.integers(0, 6))
        args = (rng.uniform(-30, 30, 3), rng.uniform(-5, 5, 3), rng.uniform(-60, 60, 3),
                rng.uniform(-40, 40, (m, 3)), rng.uniform(-5, 5, (m, 3)))
        v = desired_velocity(default_params(algo), *args)
        out.append([a.tolist() for a in args] + [v.tolist()])
    return out


def evolve_row() -> dict:
    from traffic_algos.experiments import evolve as ev
    from traffic_algos.experiments.evaluate import LocalEvaluator

    cfg = ev.EvolveConfig(algo="fifo", scenarios=("random",), n=8, popsize=4, generations=1,
                          duration_s=40.0, seed=5, r_target_m=LEGACY_R_TARGET_M)
    state = ev.new_state(cfg)
    row = ev.run_generation(state, LocalEvaluator(1))
    return {k: v for k, v in row.items() if k != "wall_s"}


def main() -> None:
    data = {"runs": [run_figures(s) for s in RUNS],
            "controllers": {a: controller_cases(a) for a in ("cv", "fifo")},
            "evolve_fifo_generation": evolve_row()}
    OUT.write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()

"""How much the capture rule decides the result: v_eff and collisions against r_target.

    python scripts/r_target_sensitivity.py [--seeds 5] [--radii 5,10,20,40] [--workers 2]
        [--sets cv-2d-random,cv-2d-star,fifo-2d-random,fifo-2d-star] [--json FILE]

Each shipped set flies its own scenario (2D, N = 100, MFP 25 m, t_del 1 s, full length
10·L/v0) on seeds 1…K at every capture radius; the table gives the mean per run ± s.e.m.
It also prints the physical scales the choice is judged against: the model's GPS position
error (measured from its noise oscillator), r_coll and the arena side.
"""
from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace

import numpy as np

from logs.metrics import R_COLL_M
from sitl.radio import RadioParams
from sitl.world import VehicleParams, gps_step_inplace
from traffic_algos.algorithms.params import resolve_params
from traffic_algos.experiments.evaluate import evaluate, make_evaluator
from traffic_algos.sim.fastpath import SimConfig
from traffic_algos.sim.scenarios import Scenario

SETS = "cv-2d-random,cv-2d-star,fifo-2d-random,fifo-2d-star"


def gps_error_m(seconds: float = 20000.0, vehicles: int = 200, seed: int = 1) -> float:
    """Stationary std of the model's horizontal GPS position error, per axis (m)."""
    vp = VehicleParams()
    rng = np.random.default_rng(seed)
    pos, vel = np.zeros((vehicles, 3)), np.zeros((vehicles, 3))
    period = 1.0 / vp.f_s_hz
    steps = int(seconds / period)
    burn = steps // 5
    acc = []
    for k in range(steps):
        gps_step_inplace(pos, vel, vp.sigma_gps(), period, rng)
        if k >= burn and k % 25 == 0:
            acc.append(pos[:, :2].copy())
    return float(np.std(np.concatenate(acc)))


def _mean_sem(x: list[float]) -> tuple[float, float]:
    a = np.asarray(x, dtype=float)
    return float(a.mean()), float(a.std(ddof=1) / math.sqrt(len(a))) if len(a) > 1 else 0.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--radii", default="5,10,20,40")
    ap.add_argument("--sets", default=SETS)
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--json", default=None, help="also write the rows to this file")
    args = ap.parse_args()
    radii = [float(r) for r in args.radii.split(",")]
    names = args.sets.split(",")
    sc0 = Scenario(n=args.n, mfp_m=25.0)
    print(f"scales: GPS position error σ {gps_error_m():.2f} m per axis (model, measured), "
          f"r_coll {R_COLL_M:g} m, arena side L {sc0.arena_m:g} m (N={args.n}, MFP 25 m)")
    radio = replace(RadioParams(), t_del_s=1.0)
    points = []
    for name in names:
        params, scenario = resolve_params(name), name.split("-")[2]
        for r in radii:
            cfgs = [SimConfig(scenario=Scenario(scenario, n=args.n, mfp_m=25.0, r_target_m=r),
                              params=params, seed=s, radio=radio) for s in range(1, args.seeds + 1)]
            points.append(({"set": name, "scenario": scenario, "r_target_m": r}, cfgs))
    ev = make_evaluator(args.workers)
    try:
        outs = ev.map(evaluate, [c for _, cfgs in points for c in cfgs])
    finally:
        ev.close()
    rows, k = [], 0
    for meta, cfgs in points:
        mine = outs[k:k + len(cfgs)]
        k += len(cfgs)
        v, v_sem = _mean_sem([o.v_eff for o in mine])
        c, c_sem = _mean_sem([o.collisions for o in mine])
        f, _ = _mean_sem([o.fitness for o in mine])
        rows.append({**meta, "v_eff": v, "v_eff_sem": v_sem, "collisions": c,
                     "collisions_sem": c_sem, "fitness": f, "runs": len(mine)})
    print(f"N={args.n}, MFP 25 m, t_del 1 s, full length, seeds 1–{args.seeds}, mean per run ± s.e.m.")
    print(f"  {'set':<16} {'r_target m':>10} {'v_eff m/s':>15} {'collisions':>15} {'F':>7}")
    for r in rows:
        print(f"  {r['set']:<16} {r['r_target_m']:10g} {r['v_eff']:7.3f} ±{r['v_eff_sem']:5.3f} "
              f"{r['collisions']:7.2f} ±{r['collisions_sem']:5.2f} {r['fitness']:7.3f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()

"""Time CMA-ES generations at the paper's budget and extrapolate to the whole evolution.

    python bench/evolve.py [--algo cv|fifo] [--scenario random] [--generations 3] [--workers 2]
                           [--popsize 100] [--n 100]

The paper's budget: population 100, 100 generations, N = 100, each run 10·L/v0 (625 s for
2D RANDOM at MFP 25 m).  The first generation includes starting the worker processes and
loading numba's cache; it is reported apart and added once to the extrapolation.
"""
from __future__ import annotations

import argparse
import os
import time

from logs.startup import one_thread_per_library

one_thread_per_library()   # before numpy is imported

from traffic_algos.experiments.evaluate import LocalEvaluator  # noqa: E402
from traffic_algos.experiments.evolve import EvolveConfig, new_state, run_generation  # noqa: E402

PAPER_GENERATIONS = 100


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algo", default="cv")
    ap.add_argument("--scenario", default="random")
    ap.add_argument("--mfp", type=float, default=25.0)
    ap.add_argument("--generations", type=int, default=3, help="generations to time (>= 2)")
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    ap.add_argument("--popsize", type=int, default=100)
    ap.add_argument("--n", type=int, default=100)
    args = ap.parse_args()
    cfg = EvolveConfig(algo=args.algo, scenarios=(args.scenario,), mfp_m=(args.mfp,), n=args.n,
                       popsize=args.popsize, generations=args.generations)
    state = new_state(cfg)
    ev = LocalEvaluator(args.workers)
    print(f"{args.algo.upper()} {args.scenario.upper()} 2D, N={args.n}, popsize {args.popsize}, "
          f"{args.workers} workers, load average {os.getloadavg()[0]:.2f}")
    times = []
    try:
        for g in range(args.generations):
            t = time.perf_counter()
            row = run_generation(state, ev)
            times.append(time.perf_counter() - t)
            print(f"  generation {g + 1}: {times[-1]:7.1f} s  (best F {row['best_fitness']:.4f})",
                  flush=True)
    finally:
        ev.close()
    steady = sum(times[1:]) / max(1, len(times) - 1)
    runs = args.popsize
    total = times[0] + steady * (PAPER_GENERATIONS - 1)
    print(f"steady state: {steady:.1f} s per generation = {steady / runs * args.workers:.3f} s "
          f"per run per worker; first generation {times[0]:.1f} s (workers start, caches load)")
    print(f"extrapolated to the paper's budget ({PAPER_GENERATIONS} generations x {runs}): "
          f"{total / 60:.1f} min")


if __name__ == "__main__":
    main()

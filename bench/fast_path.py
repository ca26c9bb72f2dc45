"""Real-time factor of the fast path (simulated s per wall s, one process, one thread).

    python bench/fast_path.py [--repeat 3] [--big-duration 120]

N = 100, 2D RANDOM, MFP = 25 m, full length (625 s) for CV, FIFO and MVP, and N = 5000 at the
same density (the full 4419 s would take minutes, so a shorter run, > 30 s for the transient; the
factor is per simulated second either way).  Compile/cache-load time is measured and excluded.  Wall and CPU time are both reported:
on a busy machine the CPU figure is the fairer comparison.
"""
from __future__ import annotations

import argparse
import os
import time

from logs.startup import one_thread_per_library

one_thread_per_library()   # before numpy is imported

from traffic_algos.algorithms.params import default_params  # noqa: E402
from traffic_algos.sim.fastpath import SimConfig, run_sim, warm_up  # noqa: E402
from traffic_algos.sim.scenarios import Scenario  # noqa: E402


def measure(algo: str, n: int, duration: float | None, repeat: int,
            r_target_m: float) -> tuple[float, float, float]:
    """(simulated s, best wall s, best CPU s of this process) over ``repeat`` seeds."""
    best, best_cpu, res = float("inf"), float("inf"), None
    for seed in range(repeat):
        cfg = SimConfig(scenario=Scenario(n=n, mfp_m=25.0, r_target_m=r_target_m), params=default_params(algo),
                        duration_s=duration, seed=seed)
        cpu = time.process_time()
        res = run_sim(cfg)
        best_cpu = min(best_cpu, time.process_time() - cpu)
        best = min(best, res.wall_s)
    return res.sim_s, best, best_cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs per case; the best is reported")
    ap.add_argument("--big-duration", type=float, default=120.0, help="simulated s at N = 5000")
    ap.add_argument("--r-target", type=float, default=5.0,
                    help="capture radius, m (default 5: the rule of the figures measured before "
                         "the 10 m default, so old and new code fly the same workload)")
    args = ap.parse_args()
    t = time.perf_counter()
    compile_s = warm_up()
    print(f"compile/cache load: {compile_s:.2f} s (first call; excluded below)")
    print(f"load average {os.getloadavg()[0]:.2f} (2 cores: above ~1 the wall figures are "
          "inflated; CPU seconds are what this process got)")
    print(f"{'case':<34} {'sim s':>8} {'wall s':>8} {'RTF':>9} {'CPU s':>8} {'RTF(CPU)':>9}")
    for algo, n, dur in (("cv", 100, None), ("fifo", 100, None), ("mvp", 100, None),
                         ("cv", 5000, args.big_duration), ("fifo", 5000, args.big_duration)):
        sim_s, wall, cpu = measure(algo, n, dur, args.repeat if n <= 100 else 1, args.r_target)
        case = f"{algo.upper()} N={n} 2D RANDOM MFP=25"
        print(f"{case:<34} {sim_s:8.0f} {wall:8.3f} {sim_s / wall:8.0f}x {cpu:8.3f} "
              f"{sim_s / cpu:8.0f}x", flush=True)
    print(f"total bench time {time.perf_counter() - t:.1f} s")


if __name__ == "__main__":
    main()

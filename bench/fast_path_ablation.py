"""What each stage of the tick loop costs where it runs: the loop with one stage done twice.

    python bench/fast_path_ablation.py [--algo cv] [--n 100] [--rounds 2]

Timing a stage alone (bench/fast_path_profile.py) flatters it: its data stay in cache and
its branches repeat.  Here the real tick loop is compiled in variants in which one stage —
the controllers, the neighbour tables or the radio reception lists — runs a second time on
the same data (the second result is the one used, so the flight is the same; the runs are
lossless, so the radio's second pass draws no random number); the extra time is that
stage's cost inside the loop.  Loop time only (no Python
chunk hand-over, no metrics), CPU time, best of 3 seeds (1 above N = 100), ns per
agent-step (dt = 0.01 s); "loop" is the plain loop, "other" what the three stages leave.
"""
from __future__ import annotations

import argparse
import functools
import inspect
import os
import time

from logs.startup import one_thread_per_library

one_thread_per_library()   # before numpy is imported

import numba  # noqa: E402

import traffic_algos.sim.tickloop as tl  # noqa: E402
from traffic_algos.algorithms.params import default_params  # noqa: E402
from traffic_algos.algorithms.registry import algorithm_of  # noqa: E402
from traffic_algos.sim.fastpath import FleetSim, SimConfig, warm_up  # noqa: E402
from traffic_algos.sim.scenarios import Scenario  # noqa: E402

# (stage, the statement in tick_loop, its second copy placed before it)
TWICE = {
    "controllers": ("ok = agent_setpoint(ctrl, prm, est_p, est_v, tgt, nb_pos, nb_vel, n_nb, hold_alt,\n"
                    "                                    0.0, floor_z, out)",
                    "ok = agent_setpoint(ctrl, prm, est_p, est_v, tgt, nb_pos, nb_vel, n_nb, hold_alt, "
                    "0.0, floor_z, out)\n                "),
    "neighbour tables": ("n_nb = gather_neighbours(i, k, delay, timeout, snap, ptr, idx, valid, stamp,\n"
                         "                                     k * n + i + 1, nb_pos, nb_vel)",
                         "n_nb = gather_neighbours(i, k, delay, timeout, snap, ptr, idx, valid, stamp, "
                         "-(k * n + i + 1), nb_pos, nb_vel)\n            "),
    "radio lists": ("m = build_rx_lists(pos, radio[0], radio[1], radio[2], rng, ptr[s], idx[s])",
                    "m = build_rx_lists(pos, radio[0], radio[1], radio[2], rng, ptr[s], idx[s])\n        "),
}


def variant(source: str, stage: str | None):
    """tick_loop compiled from ``source`` with ``stage`` done twice (None: as it is)."""
    if stage is not None:
        stmt, extra = TWICE[stage]
        if stmt not in source:
            raise SystemExit(f"tick_loop no longer contains the {stage} statement; update TWICE")
        source = source.replace(stmt, extra + stmt)
    source = source.replace('@numba.njit(error_model="numpy", inline="always")\n', "")
    scope = dict(tl.__dict__)
    exec(source, scope)                              # noqa: S102 - our own module's text
    return numba.njit(error_model="numpy")(scope["tick_loop"])


def loop_ns(loop, algo: str, n: int) -> float:
    """CPU ns per agent-step of the loop alone, best over the seeds."""
    params = default_params(algo)
    ctrl = functools.partial(loop, algorithm_of(params).controller)
    best = float("inf")
    for seed in range(3 if n <= 100 else 1):
        cfg = SimConfig(scenario=Scenario(n=n, mfp_m=25.0, r_target_m=5.0), params=params,
                        seed=seed, duration_s=300.0 if n <= 100 else 30.0)
        sim = FleetSim(cfg)
        sim.loop = ctrl
        sim.advance(5)                               # compile, and leave the start behind
        t, k0 = time.process_time(), sim.tick
        while not sim.done:
            sim.advance(50)
        steps = (sim.tick - k0) * sim.steps_per_tick * n
        best = min(best, (time.process_time() - t) / steps * 1e9)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algo", default="cv")
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds; medians reported")
    args = ap.parse_args()
    warm_up()
    source = inspect.getsource(tl.tick_loop.py_func)
    loops = {stage: variant(source, stage) for stage in (None, *TWICE)}
    times: dict = {stage: [] for stage in loops}
    for _ in range(args.rounds):
        for stage, loop in loops.items():
            times[stage].append(loop_ns(loop, args.algo, args.n))
    med = {s: sorted(v)[len(v) // 2] for s, v in times.items()}
    print(f"{args.algo.upper()} N={args.n} 2D RANDOM MFP=25, loop only, CPU ns per agent-step "
          f"(median of {args.rounds} rounds, load average {os.getloadavg()[0]:.2f})")
    print(f"  {'loop':<20} {med[None]:6.1f}")
    rest = med[None]
    for stage in TWICE:
        cost = med[stage] - med[None]
        rest -= cost
        print(f"  {stage:<20} {cost:6.1f}")
    print(f"  {'other':<20} {rest:6.1f}  (vehicles, samples, GPS, snapshots, targets, glue)")


if __name__ == "__main__":
    main()

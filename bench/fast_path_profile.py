"""Where the fast path's time goes: per-stage timers over one realistic fleet state.

    python bench/fast_path_profile.py [--algo cv] [--n 100] [--mfp 25] [--reps 200]

A fleet (2D RANDOM) is flown for 60 s, then each stage of the tick loop is timed alone on
that state, in compiled loops (no Python per call), best of three by CPU time: the outer-noise
draws and the vehicle kinematics (every dt), the sample copy (every sample period), the radio
reception lists, the neighbour tables and the controllers (every 1/f_s), the GPS noise
(every 1/f_s) and the metrics of the samples.  Each stage is reported in ns per
agent-step (dt = 0.01 s) beside the whole run's figure; the rest is Python's share
(chunk hand-over, targets).
"""
from __future__ import annotations

import argparse
import time

from logs.startup import one_thread_per_library

one_thread_per_library()   # before numpy is imported

import numba  # noqa: E402
import numpy as np  # noqa: E402

from logs.metrics import MetricsAccumulator  # noqa: E402
from sitl.radio import build_rx_lists, gather_neighbours  # noqa: E402
from sitl.world import gps_step_inplace, vehicle_step_inplace  # noqa: E402

try:                                   # since the fast-path work; absent in older checkouts
    from sitl.world import draw_outer_kicks, vehicle_kinematics  # noqa: E402
except ImportError:                    # (run this script with PYTHONPATH=<old checkout>)
    draw_outer_kicks = vehicle_kinematics = None
try:                                   # since the closed-form segments
    from sitl.world import fleet_segment  # noqa: E402
except ImportError:
    fleet_segment = None
from traffic_algos.algorithms.params import default_params  # noqa: E402
from traffic_algos.algorithms.registry import algorithm_of  # noqa: E402
from traffic_algos.sim.fastpath import FleetSim, SimConfig, run_sim, warm_up  # noqa: E402
from traffic_algos.sim.scenarios import Scenario  # noqa: E402


@numba.njit(error_model="numpy")
def _step(reps, pos, vel, gerr_v, vsp, active, veh, outer_std, rng):
    for _ in range(reps):
        vehicle_step_inplace(pos, vel, gerr_v, vsp, active, veh[0], veh[1], veh[2], veh[3],
                             outer_std, rng)


@numba.njit(error_model="numpy")
def _vehicle(reps, pos, vel, gerr_v, vsp, active, veh, outer_std, kick):
    for _ in range(reps):
        vehicle_kinematics(pos, vel, gerr_v, vsp, active, veh[0], veh[1], veh[2], veh[3],
                           outer_std, kick)


@numba.njit(error_model="numpy")
def _kicks(reps, kick, active, outer_std, rng):
    for _ in range(reps):
        draw_outer_kicks(kick, active, outer_std, rng)


@numba.njit(error_model="numpy")
def _segments(reps, pos, vel, gerr_v, vsp, active, veh, outer_std, m, coef, margin, noise):
    """``reps`` steps of every vehicle in segments of m."""
    for _ in range(reps // m):
        fleet_segment(pos, vel, gerr_v, vsp, active, veh[0], veh[1], veh[2], veh[3],
                      outer_std, m, coef, margin, noise)


@numba.njit(error_model="numpy")
def _sample_copy(reps, pos, vel, tgt_table, tgt_idx, s_pos, s_vel, s_last, s_next):
    n = pos.shape[0]
    for r in range(reps):
        ns = r % s_pos.shape[0]
        for i in range(n):
            for c in range(3):
                s_pos[ns, i, c] = pos[i, c]
                s_vel[ns, i, c] = vel[i, c]
                s_last[ns, i, c] = tgt_table[i, tgt_idx[i] - 1, c]
                s_next[ns, i, c] = tgt_table[i, tgt_idx[i], c]


@numba.njit(error_model="numpy")
def _radio(reps, pos, radio, rng, ptr, idx):
    m = 0
    for _ in range(reps):
        m = build_rx_lists(pos, radio[0], radio[1], radio[2], rng, ptr, idx)
    return m


@numba.njit(error_model="numpy")
def _gather(reps, k, delay, timeout, snap, ptr, idx, valid, stamp, nb_pos, nb_vel):
    n = snap.shape[1]
    tot = 0
    for r in range(reps):
        for i in range(n):
            tot += gather_neighbours(i, k, delay, timeout, snap, ptr, idx, valid, stamp,
                                     (r * n + i + 1) * 7919, nb_pos, nb_vel)
    return tot


@numba.njit(error_model="numpy")
def _tables(k, delay, timeout, snap, ptr, idx, valid, stamp, width):
    """Every agent's neighbour table at tick k, stacked (so the controllers alone can be timed)."""
    n = snap.shape[1]
    nbp = np.zeros((n, width, 3))
    nbv = np.zeros((n, width, 3))
    cnt = np.zeros(n, dtype=np.int64)
    for i in range(n):
        cnt[i] = gather_neighbours(i, k, delay, timeout, snap, ptr, idx, valid, stamp,
                                   -(i + 1), nbp[i], nbv[i])
    return nbp, nbv, cnt


@numba.njit(error_model="numpy")
def _control(ctrl, reps, prm, snap_s, tgt, nbp, nbv, cnt):
    n = nbp.shape[0]
    out = np.empty(3)
    acc = 0.0
    for _ in range(reps):
        for i in range(n):
            ctrl(prm, snap_s[i, 0:3], snap_s[i, 3:6], tgt[i], nbp[i], nbv[i], cnt[i], out)
            acc += out[0]
    return acc


@numba.njit(error_model="numpy")
def _gps(reps, gerr_p, gerr_v, sigma, period, rng):
    for _ in range(reps):
        gps_step_inplace(gerr_p, gerr_v, sigma, period, rng)


def _timed(fn, *args) -> float:
    """CPU seconds of the best of three calls (after one to compile): fair on a busy machine."""
    fn(*args)
    best = float("inf")
    for _ in range(3):
        t = time.process_time()
        fn(*args)
        best = min(best, time.process_time() - t)
    return best


def profile(algo: str, n: int, mfp: float, reps: int) -> None:
    cfg = SimConfig(scenario=Scenario(n=n, mfp_m=mfp), params=default_params(algo),
                    duration_s=None if n <= 100 else 120.0, seed=1)   # ≥ 110 s: 300 + 250 ticks below
    warm_up(algorithm_of(cfg.params))
    cpu = time.process_time()
    whole = run_sim(cfg)
    cpu = time.process_time() - cpu
    steps_total = whole.sim_s / cfg.vehicle.dt_s * n
    whole_ns = cpu / steps_total * 1e9

    sim = FleetSim(cfg)
    sim.advance(300)
    spt, every = sim.steps_per_tick, sim.sample_every          # 20 steps per tick, 10 per sample
    per_step = 1.0 / (reps * n)                                 # seconds → per agent-step
    rng = np.random.default_rng(7)
    rows = []
    p, v = sim.pos.copy(), sim.vel.copy()
    if fleet_segment is not None:
        mdl = sim.model
        t = _timed(_segments, reps, p, v, sim.gerr_v, sim.vsp, sim.active, sim.veh, sim.outer_std,
                   every, mdl.seg_coef, mdl.seg_margin, sim.noise.copy())
        rows.append((f"vehicles incl. outer noise (segments of {every} steps)", t * per_step))
    elif draw_outer_kicks is None:
        t = _timed(_step, reps, p, v, sim.gerr_v, sim.vsp, sim.active, sim.veh, sim.outer_std, rng)
        rows.append(("vehicle step with its outer noise (every dt)", t * per_step))
    else:
        kick = np.zeros((n, 3))
        t_noise = _timed(_kicks, reps, kick, sim.active, sim.outer_std, rng)
        t = _timed(_vehicle, reps, p, v, sim.gerr_v, sim.vsp, sim.active, sim.veh, sim.outer_std,
                   kick)
        rows.append(("outer noise (2 normal draws, every dt)", t_noise * per_step))
        rows.append(("vehicle kinematics (every dt)", t * per_step))
    buf = [np.empty((16, n, 3)) for _ in range(4)]
    t = _timed(_sample_copy, reps, sim.pos, sim.vel, sim.tgt_table, sim.tgt_idx, *buf)
    rows.append(("sample copy (every 10 steps)", t * per_step / every))
    ring = sim.ring
    s = (sim.tick - 1) % ring.snap.shape[0]
    ptr, idx = ring.ptr[s].copy(), ring.idx[s].copy()
    r_reps = max(1, reps // spt)
    t = _timed(_radio, r_reps, sim.pos, sim.radio, rng, ptr, idx)
    rows.append(("radio reception lists (per tick)", t / (r_reps * n) / spt))
    rad = cfg.radio
    stamp = np.zeros(n, dtype=np.int64)
    nbp, nbv = np.zeros((n, 3)), np.zeros((n, 3))
    t = _timed(_gather, r_reps, sim.tick - 1 + rad.delay_periods(), rad.delay_periods(),
               rad.timeout_periods, ring.snap, ring.ptr, ring.idx, ring.valid, stamp, nbp, nbv)
    rows.append(("neighbour tables (per tick)", t / (r_reps * n) / spt))
    tabs = _tables(sim.tick - 1 + rad.delay_periods(), rad.delay_periods(), rad.timeout_periods,
                   ring.snap, ring.ptr, ring.idx, ring.valid, np.zeros(n, dtype=np.int64), n)
    tgt = np.ascontiguousarray(sim.tgt_table[np.arange(n), sim.tgt_idx])
    t = _timed(_control, sim.algorithm.controller, r_reps, sim.prm, ring.snap[s], tgt, *tabs)
    rows.append((f"{algo} controllers (per tick; {tabs[2].mean():.0f} nb)", t / (r_reps * n) / spt))
    t = _timed(_gps, r_reps, sim.gerr_p.copy(), sim.gerr_v.copy(), cfg.vehicle.sigma_gps(),
               0.2, rng)
    rows.append(("GPS noise (per tick)", t / (r_reps * n) / spt))
    smp = sim.advance(250)
    acc = MetricsAccumulator(n, v0_m_s=4.0, mfp_m=mfp, transient_s=0.0)
    t = _timed(lambda: acc.add(smp.times_s, smp.pos_ned_m, smp.vel_ned_m_s, smp.tgt_last_ned_m,
                               smp.tgt_next_ned_m))
    rows.append(("metrics of the samples (ψ, v_eff)", t / (smp.times_s.shape[0] * every * n)))
    staged = sum(r[1] for r in rows)
    print(f"{algo.upper()} N={n} 2D RANDOM MFP={mfp:g}: whole run {whole_ns:.1f} ns per agent-step "
          f"CPU (RTF {whole.sim_s / cpu:.0f}x of CPU time, {whole.sim_s / whole.wall_s:.0f}x of wall time)")
    for name, sec in rows:
        print(f"  {name:<44} {sec * 1e9:7.1f} ns")
    print(f"  {'rest (Python, targets, loop glue)':<44} {whole_ns - staged * 1e9:7.1f} ns")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algo", default="cv")
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--mfp", type=float, default=25.0)
    ap.add_argument("--reps", type=int, default=2000, help="integration steps timed per stage")
    args = ap.parse_args()
    profile(args.algo, args.n, args.mfp, args.reps)


if __name__ == "__main__":
    main()

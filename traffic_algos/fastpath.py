"""The fast path: an in-process fleet simulation with the SITL's vehicle and radio models
and the same controllers, no sockets.

Per control tick k (period T = 1/f_s): targets reached within r_target (own estimate) are
replaced → every agent broadcasts its estimate and target → each controller runs on its
delayed neighbour table → the setpoints are held for T while the vehicle model steps at
dt → the GPS noise advances one period.  The whole tick loop runs in numba; Python only
hands over chunks (for targets, radio capacity, progress and logging).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numba
import numpy as np

from logs.metrics import R_COLL_M, Metrics, MetricsAccumulator
from sitl.radio import RadioParams, RadioRing, build_rx_lists, gather_neighbours
from sitl.world import VehicleParams, gps_step_inplace, vehicle_step_inplace
from traffic_algos.controllers import cv_control, fifo_control, floor_guard
from traffic_algos.faults import FleetFaults, StraightLineSchedule, fault_setpoint, filter_receptions
from traffic_algos.params import AlgoParams, default_params
from traffic_algos.scenarios import TRANSIENT_S, Scenario, TargetSchedule, initial_positions

ALGO_IDS = {"cv": 0, "fifo": 1}
NEED_TARGETS, NEED_RADIO = 1, 2
TARGET_BLOCK = 16


@dataclass(frozen=True)
class SimConfig:
    """Everything that defines a fast-path run."""

    scenario: Scenario = field(default_factory=Scenario)
    params: AlgoParams = field(default_factory=lambda: default_params("cv"))
    duration_s: float | None = None      # None: the scenario's full length, 10·L/v0
    seed: int = 0
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    radio: RadioParams = field(default_factory=RadioParams)
    r_coll_m: float = R_COLL_M
    transient_s: float = TRANSIENT_S
    sample_rate_hz: float = 10.0
    faults: FleetFaults | None = None    # adverse roles (traffic_algos.faults); None: none

    def __post_init__(self) -> None:
        if self.duration_s is not None and not self.duration_s > 0:
            raise ValueError(f"duration must be > 0 s, got {self.duration_s!r}")
        if self.radio.f_s_hz != self.vehicle.f_s_hz:
            raise ValueError("radio and vehicle f_s must agree")
        steps = 1.0 / (self.sample_rate_hz * self.vehicle.dt_s) if self.sample_rate_hz > 0 else 0.0
        if steps < 1.0 or abs(steps - round(steps)) > 1e-6:
            raise ValueError("the sample period must be a positive multiple of dt")
        periods = self.radio.t_del_s * self.radio.f_s_hz
        if abs(periods - round(periods)) > 1e-6:
            raise ValueError(f"t_del must be a multiple of the broadcast period 1/f_s = "
                             f"{1.0 / self.radio.f_s_hz:g} s in the fast path, got {self.radio.t_del_s:g} s")

    @property
    def sample_every_steps(self) -> int:
        """Integration steps between two samples."""
        return int(round(1.0 / (self.sample_rate_hz * self.vehicle.dt_s)))

    @property
    def length_s(self) -> float:
        return self.duration_s or self.scenario.duration_s(self.params.v0_m_s)

    def to_dict(self) -> dict:
        """The run configuration as logged (keys the metrics readers rely on)."""
        sc, veh, rad = self.scenario, self.vehicle, self.radio
        return {"algo": self.params.algo, "scenario": sc.name, "dim": sc.dim, "n": sc.n,
                "mfp_m": sc.mfp_m, "arena_m": sc.arena_m, "seed": self.seed,
                "duration_s": self.length_s, "v0_m_s": self.params.v0_m_s,
                "r_coll_m": self.r_coll_m, "transient_s": self.transient_s, "t0_s": 0.0,
                "params": self.params.to_dict(), "vehicle": veh.__dict__.copy(),
                "radio": rad.__dict__.copy(), "r_target_m": sc.r_target_m,
                **({"faults": self.faults.to_dict()} if self.faults else {})}


@dataclass
class Samples:
    """Fleet samples of one chunk at the sample rate (true state, targets)."""

    times_s: np.ndarray
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    tgt_last_ned_m: np.ndarray
    tgt_next_ned_m: np.ndarray


@dataclass
class SimResult:
    metrics: Metrics
    sim_s: float
    wall_s: float
    compile_s: float
    config: SimConfig
    jammed_share: float = 0.0   # agents that reached no target in the whole run


@numba.njit(cache=True)
def _control(algo, prm, pos, vel, target, nb_pos, nb_vel, n_nb, out) -> None:
    if algo == 0:
        cv_control(prm, pos, vel, target, nb_pos, nb_vel, n_nb, out)
    else:
        fifo_control(prm, pos, vel, target, nb_pos, nb_vel, n_nb, out)


@numba.njit(cache=True)
def _run_ticks(k0, k1, algo, prm, hold_alt, floor_z, pos, vel, gerr_p, gerr_v, vsp, active,
               veh, outer_std, sigma_gps, steps_per_tick, r_target, tgt_table, tgt_idx,
               snap, ptr, idx, valid, delay, timeout, radio, stamp, nb_pos, nb_vel,
               sample_every, s_t, s_pos, s_vel, s_last, s_next, rng,
               roles, fail_tick, hold_tick, silent_tick, straight, hold_pt, extra_loss):
    """Advance ticks k0..k1−1 in place; returns (next tick, samples written, status, radio
    capacity needed).  A tick that needs more targets or radio room returns before it
    changes anything, so Python can make room and resume at the same tick."""
    n = pos.shape[0]
    v_max, a_max, tau, dt, period = veh[0], veh[1], veh[2], veh[3], veh[4]
    r2 = r_target * r_target
    est_p = np.empty(3)
    est_v = np.empty(3)
    out = np.empty(3)
    ns = 0
    slots = snap.shape[0]
    for k in range(k0, k1):
        for i in range(n):                      # targets: never run out mid-tick
            if tgt_idx[i] + 1 >= tgt_table.shape[1]:
                return k, ns, 1, 0
        s = k % slots
        m = build_rx_lists(pos, radio[0], radio[1], radio[2], rng, ptr[s], idx[s])
        if m < 0:                               # nothing done yet this tick: grow, redo
            return k, ns, 2, -m
        if roles:                               # silent vehicles, extra loss
            filter_receptions(k, silent_tick, extra_loss, rng, ptr[s], idx[s])
        for i in range(n):                      # arrivals, then the broadcast snapshot
            d2 = 0.0
            for c in range(3):
                e = pos[i, c] + gerr_p[i, c] - tgt_table[i, tgt_idx[i], c]
                d2 += e * e
            if d2 < r2:
                tgt_idx[i] += 1
            for c in range(3):
                snap[s, i, c] = pos[i, c] + gerr_p[i, c]
                snap[s, i, 3 + c] = vel[i, c] + gerr_v[i, c]
                snap[s, i, 6 + c] = tgt_table[i, tgt_idx[i], c]
        valid[s] = True
        for i in range(n):                      # controllers on delayed neighbour tables
            if not active[i]:
                continue
            stamp_val = k * n + i + 1
            n_nb = gather_neighbours(i, k, delay, timeout, snap, ptr, idx, valid, stamp,
                                     stamp_val, nb_pos, nb_vel)
            for c in range(3):
                est_p[c] = snap[s, i, c]
                est_v[c] = snap[s, i, 3 + c]
            role = 0
            if roles:
                role = fault_setpoint(i, k, fail_tick, hold_tick, straight, hold_pt, est_p,
                                      est_v, tgt_table[i, tgt_idx[i]], prm[0], tau, out)
                if role == 2:
                    continue
            if role == 0:
                _control(algo, prm, est_p, est_v, tgt_table[i, tgt_idx[i]], nb_pos, nb_vel, n_nb, out)
            for c in range(3):
                vsp[i, c] = out[c]
            if hold_alt:
                vsp[i, 2] = 0.0
            else:
                floor_guard(vsp[i], est_p, floor_z)
        for st in range(steps_per_tick):
            vehicle_step_inplace(pos, vel, gerr_v, vsp, active, v_max, a_max, tau, dt,
                                 outer_std, rng)
            g = k * steps_per_tick + st + 1
            if g % sample_every == 0:
                s_t[ns] = g * dt
                for i in range(n):
                    for c in range(3):
                        s_pos[ns, i, c] = pos[i, c]
                        s_vel[ns, i, c] = vel[i, c]
                        s_last[ns, i, c] = tgt_table[i, tgt_idx[i] - 1, c]
                        s_next[ns, i, c] = tgt_table[i, tgt_idx[i], c]
                ns += 1
        gps_step_inplace(gerr_p, gerr_v, sigma_gps, period, rng)
    return k1, ns, 0, 0


class FleetSim:
    """Holds the arrays of one fast-path run; :meth:`advance` runs chunks of ticks."""

    def __init__(self, cfg: SimConfig) -> None:
        self.cfg = cfg
        sc, veh, rad = cfg.scenario, cfg.vehicle, cfg.radio
        n = sc.n
        self.rng = np.random.default_rng(cfg.seed)
        self.pos = initial_positions(sc, self.rng)
        self.vel = np.zeros((n, 3))
        self.gerr_p = np.zeros((n, 3))
        self.gerr_v = np.zeros((n, 3))
        self.vsp = np.zeros((n, 3))
        self.active = np.ones(n, dtype=np.bool_)
        self.schedule = TargetSchedule(sc, cfg.seed)
        faults = cfg.faults
        (self.fail_tick, self.hold_tick, self.silent_tick,
         self.straight) = (faults or FleetFaults()).arrays(n, veh.f_s_hz)
        self.hold_pt = np.zeros((n, 3))
        if faults is not None and faults.non_cooperative:
            self.schedule = StraightLineSchedule(self.schedule, sc, cfg.seed,
                                                 faults.non_cooperative, self.pos)
        self.tgt_table = np.zeros((n, 0, 3))
        self.tgt_idx = np.ones(n, dtype=np.int64)
        self._extend_targets(first=True)
        self.steps_per_tick = veh.gps_period_steps()
        self.sample_every = cfg.sample_every_steps
        self.ring = RadioRing(n, rad)
        self.stamp = np.zeros(n, dtype=np.int64)
        self.nb = [np.zeros((n, 3)) for _ in range(2)]
        self.veh = np.array([veh.v_max_m_s, veh.a_max_m_s2, veh.tau_s, veh.dt_s, 1.0 / veh.f_s_hz])
        self.outer_std = np.sqrt(2.0 * veh.sigma_outer() * veh.dt_s)
        self.radio = np.array([rad.r_c_m, rad.loss_ratio, rad.loss_distance_m])
        self.prm = cfg.params.to_vector()
        self.algo = ALGO_IDS[cfg.params.algo]
        self.tick = 0
        self.n_ticks = int(round(cfg.length_s * veh.f_s_hz))

    def _extend_targets(self, first: bool = False) -> None:
        n = self.cfg.scenario.n
        old = self.tgt_table.shape[1]
        grown = np.zeros((n, old + TARGET_BLOCK, 3))
        grown[:, :old] = self.tgt_table
        for i in range(n):
            k0 = old
            if first:
                grown[i, 0] = self.pos[i]          # "last target" before the first
                grown[i, 1] = self.schedule.first(i)
                k0 = 2
            for k in range(k0, old + TARGET_BLOCK):
                grown[i, k] = self.schedule.after(i)
        self.tgt_table = grown

    def advance(self, n_ticks: int) -> Samples:
        """Run up to ``n_ticks`` more ticks; returns the samples taken."""
        k1 = min(self.tick + n_ticks, self.n_ticks)
        cap = (k1 - self.tick) * self.steps_per_tick // self.sample_every + 1
        n = self.cfg.scenario.n
        buf = Samples(np.empty(cap), *(np.empty((cap, n, 3)) for _ in range(4)))
        written = 0
        rad = self.cfg.radio
        while self.tick < k1:
            o = written
            k, ns, status, need = _run_ticks(
                self.tick, k1, self.algo, self.prm, self.cfg.scenario.dim == 2,
                self.cfg.scenario.floor_z_ned_m, self.pos,
                self.vel, self.gerr_p, self.gerr_v, self.vsp, self.active, self.veh,
                self.outer_std, self.cfg.vehicle.sigma_gps(), self.steps_per_tick,
                self.cfg.scenario.r_target_m, self.tgt_table, self.tgt_idx, self.ring.snap,
                self.ring.ptr, self.ring.idx, self.ring.valid, rad.delay_periods(),
                rad.timeout_periods,
                self.radio, self.stamp, *self.nb, self.sample_every, buf.times_s[o:],
                buf.pos_ned_m[o:], buf.vel_ned_m_s[o:], buf.tgt_last_ned_m[o:],
                buf.tgt_next_ned_m[o:], self.rng, self.cfg.faults is not None, self.fail_tick,
                self.hold_tick, self.silent_tick, self.straight, self.hold_pt,
                self.cfg.faults.extra_loss if self.cfg.faults else 0.0)
            self.tick, written = k, written + ns
            if status == NEED_TARGETS:
                self._extend_targets()
            elif status == NEED_RADIO:
                self.ring.grow(need)
        return Samples(*(a[:written] for a in (buf.times_s, buf.pos_ned_m, buf.vel_ned_m_s,
                                               buf.tgt_last_ned_m, buf.tgt_next_ned_m)))

    @property
    def done(self) -> bool:
        return self.tick >= self.n_ticks


_WARM = False


def warm_up() -> float:
    """Compile (or load from cache) the kernels on a tiny run, once per process; returns
    the seconds it took (0 after the first call)."""
    global _WARM
    if _WARM:
        return 0.0
    _WARM = True
    t = time.perf_counter()
    for algo in ALGO_IDS:
        cfg = SimConfig(scenario=Scenario(n=4, mfp_m=30.0), params=default_params(algo),
                        duration_s=0.4)
        sim = FleetSim(cfg)
        smp = sim.advance(10)
        MetricsAccumulator(4, v0_m_s=4.0, mfp_m=30.0, transient_s=0.0).add(
            smp.times_s, smp.pos_ned_m, smp.vel_ned_m_s, smp.tgt_last_ned_m, smp.tgt_next_ned_m)
    return time.perf_counter() - t


def run_sim(cfg: SimConfig,
            on_samples: Callable[[Samples, list[tuple[float, int, int]]], None] | None = None,
            progress: Callable[[float], None] | None = None, chunk_s: float = 10.0) -> SimResult:
    """Run the whole scenario; ``on_samples`` sees every chunk and the collision events
    (t_s, i, j) counted in it (e.g. a log writer)."""
    compile_s = warm_up()
    t0 = time.perf_counter()
    sim = FleetSim(cfg)
    acc = MetricsAccumulator(cfg.scenario.n, v0_m_s=cfg.params.v0_m_s, mfp_m=cfg.scenario.mfp_m,
                             r_coll_m=cfg.r_coll_m, transient_s=cfg.transient_s)
    chunk = max(1, int(round(chunk_s * cfg.vehicle.f_s_hz)))
    while not sim.done:
        samples = sim.advance(chunk)
        acc.add(samples.times_s, samples.pos_ned_m, samples.vel_ned_m_s,
                samples.tgt_last_ned_m, samples.tgt_next_ned_m)
        if on_samples is not None:
            on_samples(samples, acc.last_events)
        if progress is not None:
            progress(sim.tick / sim.n_ticks)
    wall = time.perf_counter() - t0
    return SimResult(metrics=acc.result(), sim_s=sim.tick / cfg.vehicle.f_s_hz, wall_s=wall,
                     compile_s=compile_s, config=cfg,
                     jammed_share=float(np.mean(sim.tgt_idx <= 1)))

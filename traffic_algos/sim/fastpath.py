"""The fast path: an in-process fleet simulation with the SITL's vehicle and radio models
and the same controllers, no sockets.

Per control tick k (period T = 1/f_s): targets reached within r_target (own estimate) are
replaced → every agent broadcasts its estimate and target → each controller runs on its
delayed neighbour table → the setpoints are held for T while the vehicle model steps at
dt (between two samples in closed form where the a_max cap cannot bind:
:func:`sitl.world.fleet_segment`) → the GPS noise advances one period.  The whole tick loop runs in numba; Python only
hands over chunks (for targets, radio capacity, progress and logging).  The loop is
compiled once per controller (:mod:`traffic_algos.sim.tickloop`), so every registered
algorithm runs the same loop; a controller that raises or returns a non-finite velocity
ends the run with a :class:`ControllerError` naming the agent.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from logs.metrics import R_COLL_M, Metrics, MetricsAccumulator
from logs.startup import quiet_gc
from sitl.normal import normal_state
from sitl.radio import RadioParams, RadioRing, gather_neighbours
from sitl.world import VehicleParams, segment_coefficients
from traffic_algos.algorithms.params import default_params
from traffic_algos.algorithms.paramset import ParamSet
from traffic_algos.algorithms.registry import BUILTINS, Algorithm, algorithm_of, get_algorithm
from traffic_algos.sim.faults import FleetFaults, StraightLineSchedule, fault_setpoint
from traffic_algos.sim.scenarios import (TRANSIENT_S, Scenario, TargetSchedule, initial_positions,
                                         spatial_order)
from traffic_algos.sim.tickloop import (NEED_RADIO, NEED_TARGETS, Faults, Model, Ring, SampleBuf,
                                        Targets, World, loop_for)

TARGET_BLOCK = 16     # targets drawn at once for an agent about to run out
FIRST_TARGETS = 3     # table entries per agent at the start: last, first, next
NOISE_STREAM = 1      # the outer noise's state is drawn from default_rng([seed, NOISE_STREAM])


@dataclass(frozen=True)
class SimConfig:
    """Everything that defines a fast-path run."""

    scenario: Scenario = field(default_factory=Scenario)
    params: ParamSet = field(default_factory=lambda: default_params("cv"))
    duration_s: float | None = None      # None: the scenario's full length, 10·L/v0
    seed: int = 0
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    radio: RadioParams = field(default_factory=RadioParams)
    r_coll_m: float = R_COLL_M
    transient_s: float = TRANSIENT_S
    sample_rate_hz: float = 10.0
    faults: FleetFaults | None = None    # adverse roles (traffic_algos.sim.faults); None: none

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


class ControllerError(RuntimeError):
    """A controller raised or returned a non-finite velocity mid-run: the run ends there."""

    def __init__(self, algo: str, agent: int, t_s: float, detail: str) -> None:
        super().__init__(algo, agent, t_s, detail)
        self.algo, self.agent, self.t_s, self.detail = algo, agent, t_s, detail

    def __str__(self) -> str:
        return f"algorithm {self.algo!r}: agent {self.agent} at t={self.t_s:g} s: {self.detail}"


class FleetSim:
    """Holds the arrays of one fast-path run; :meth:`advance` runs chunks of ticks."""

    def __init__(self, cfg: SimConfig) -> None:
        self.cfg = cfg
        sc, veh, rad = cfg.scenario, cfg.vehicle, cfg.radio
        n = sc.n
        self.rng = np.random.default_rng(cfg.seed)
        self.pos = initial_positions(sc, self.rng)
        if cfg.faults is None:        # faults name agents: keep their numbering
            self.pos = self.pos[spatial_order(sc, self.pos)]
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
        self.tgt_idx = np.ones(n, dtype=np.int64)
        self._extend_targets(first=True)
        self.steps_per_tick = veh.gps_period_steps()
        self.sample_every = cfg.sample_every_steps
        self.ring = RadioRing(n, rad)
        self.stamp = np.zeros(n, dtype=np.int64)
        self.nb = [np.zeros((n, 3)) for _ in range(2)]
        self.veh = np.array([veh.v_max_m_s, veh.a_max_m_s2, veh.tau_s, veh.dt_s, 1.0 / veh.f_s_hz])
        self.outer_std = np.sqrt(2.0 * veh.sigma_outer() * veh.dt_s)
        self.noise = normal_state(np.random.default_rng([cfg.seed, NOISE_STREAM]))
        self.radio = np.array([rad.r_c_m, rad.loss_ratio, rad.loss_distance_m])
        self.prm = cfg.params.to_vector()
        self.algorithm = algorithm_of(cfg.params)
        self.loop = loop_for(self.algorithm.controller)
        self.tick = 0
        self.n_ticks = int(round(cfg.length_s * veh.f_s_hz))
        self.failure: ControllerError | None = None
        self.world = World(self.pos, self.vel, self.gerr_p, self.gerr_v, self.vsp, self.active,
                           np.zeros(2, dtype=np.int64))
        self.model = Model(self.prm, self.veh, self.outer_std, veh.sigma_gps(),
                           int(self.steps_per_tick), int(self.sample_every),
                           float(sc.r_target_m), sc.dim == 2, float(sc.floor_z_ned_m),
                           *segment_coefficients(veh.tau_s, veh.dt_s, self.outer_std,
                                                 int(self.steps_per_tick)))
        self.faults = None if faults is None else Faults(
            self.fail_tick, self.hold_tick, self.silent_tick, self.straight, self.hold_pt,
            float(faults.extra_loss))

    def _ring(self) -> Ring:
        """The radio ring as the loop sees it (its index array grows between calls)."""
        r, rad = self.ring, self.cfg.radio
        return Ring(r.snap, r.ptr, r.idx, r.valid, int(rad.delay_periods()),
                    int(rad.timeout_periods), self.radio, self.stamp, self.nb[0], self.nb[1])

    def _extend_targets(self, first: bool = False) -> None:
        """Draw targets ahead, per agent: at the start the last/first/next of each, later
        TARGET_BLOCK more for just the agents about to run out (drawing targets is Python,
        ≈ 15 µs each: 16 for every agent up front took seconds for large fleets).  Each
        agent's targets come from its own generator, so when they are drawn changes
        nothing."""
        n = self.cfg.scenario.n
        if first:
            self.tgt_table = np.zeros((n, FIRST_TARGETS, 3))
            for i in range(n):
                self.tgt_table[i, 0] = self.pos[i]          # "last target" before the first
                self.tgt_table[i, 1] = self.schedule.first(i)
                for k in range(2, FIRST_TARGETS):
                    self.tgt_table[i, k] = self.schedule.after(i)
            self.tgt_fill = np.full(n, FIRST_TARGETS, dtype=np.int64)
            return
        need = np.flatnonzero(self.tgt_idx + 1 >= self.tgt_fill)
        width = int(self.tgt_fill[need].max()) + TARGET_BLOCK
        if width > self.tgt_table.shape[1]:
            grown = np.zeros((n, max(width, self.tgt_table.shape[1] + TARGET_BLOCK), 3))
            grown[:, : self.tgt_table.shape[1]] = self.tgt_table
            self.tgt_table = grown
        for i in need.tolist():
            f = int(self.tgt_fill[i])
            self.tgt_table[i, f: f + TARGET_BLOCK] = self.schedule.after_many(i, TARGET_BLOCK)
            self.tgt_fill[i] = f + TARGET_BLOCK

    def advance(self, n_ticks: int) -> Samples:
        """Run up to ``n_ticks`` more ticks; returns the samples taken."""
        k1 = min(self.tick + n_ticks, self.n_ticks)
        cap = (k1 - self.tick) * self.steps_per_tick // self.sample_every + 1
        n = self.cfg.scenario.n
        buf = Samples(np.empty(cap), *(np.empty((cap, n, 3)) for _ in range(4)))
        written = 0
        while self.tick < k1 and self.failure is None:
            o = written
            self.world.progress[:] = (-1, 0)        # no tick begun yet (e.g. a compile error)
            try:
                k, ns, status, need, n_nb = self.loop(
                    self.tick, k1, self.world, self.model,
                    Targets(self.tgt_table, self.tgt_idx, self.tgt_fill), self._ring(),
                    SampleBuf(*(a[o:] for a in (buf.times_s, buf.pos_ned_m, buf.vel_ned_m_s,
                                                buf.tgt_last_ned_m, buf.tgt_next_ned_m))),
                    self.faults, self.noise, self.rng)
            except Exception as exc:
                k, ns = (int(x) for x in self.world.progress)
                if k < self.tick:                    # not raised inside a tick
                    raise
                self.tick, written = k, written + ns
                self.failure = self._raised(k, exc)
                break
            self.tick, written = k, written + ns
            if status == NEED_TARGETS:
                self._extend_targets()
            elif status == NEED_RADIO:
                self.ring.grow(need)
            elif status:
                self.failure = self._failure(k, need, n_nb, raised=False)
        return Samples(*(a[:written] for a in (buf.times_s, buf.pos_ned_m, buf.vel_ned_m_s,
                                               buf.tgt_last_ned_m, buf.tgt_next_ned_m)))

    def _raised(self, k: int, exc: Exception) -> ControllerError:
        """The agent whose controller raised ``exc`` at tick k, found by running tick k's
        controllers again from Python in the loop's order (the loop stopped mid-tick; its
        inputs for tick k are in place).  An exception no controller repeats is not a
        controller's: it is raised again."""
        ring, rad, n = self.ring, self.cfg.radio, self.cfg.scenario.n
        stamp = np.zeros(n, dtype=np.int64)
        nb_pos, nb_vel = np.zeros((n, 3)), np.zeros((n, 3))
        for i in range(n):
            if not self.active[i]:
                continue
            args = self._agent_inputs(k, i, nb_pos, nb_vel, 0)
            if self.faults is not None and fault_setpoint(
                    i, k, self.fail_tick, self.hold_tick, self.straight, self.hold_pt.copy(),
                    *args[1:4], self.prm[0], self.cfg.vehicle.tau_s, np.zeros(3)) != 0:
                continue                             # a fault role: no controller ran
            n_nb = gather_neighbours(i, k, rad.delay_periods(), rad.timeout_periods, ring.snap,
                                     ring.ptr, ring.idx, ring.valid, stamp, i + 1, nb_pos, nb_vel)
            try:
                self.algorithm.controller(*self._agent_inputs(k, i, nb_pos, nb_vel, n_nb))
            except Exception:
                return self._failure(k, i, n_nb, raised=True, nb=(nb_pos, nb_vel))
        raise exc

    def _agent_inputs(self, k: int, agent: int, nb_pos: np.ndarray, nb_vel: np.ndarray,
                      n_nb: int) -> tuple:
        """The controller's arguments for ``agent`` at tick k, as copies: parameters, own
        estimate and target as broadcast, the neighbour table, a fresh output."""
        snap = self.ring.snap[k % self.ring.snap.shape[0], agent]
        return (self.prm.copy(), snap[0:3].copy(), snap[3:6].copy(), snap[6:9].copy(),
                nb_pos.copy(), nb_vel.copy(), n_nb, np.zeros(3))

    def _failure(self, k: int, agent: int, n_nb: int, raised: bool,
                 nb: tuple[np.ndarray, np.ndarray] | None = None) -> ControllerError:
        """Describe a controller failure; a raise is repeated from Python for its message
        (``nb``: the agent's neighbour table, default the loop's)."""
        args = self._agent_inputs(k, agent, *(nb or self.nb), n_nb)
        detail = "controller returned a non-finite velocity"
        try:
            self.algorithm.controller(*args)
            if not raised:
                detail += f" {args[-1].tolist()}"
        except Exception as exc:
            detail = f"controller raised {type(exc).__name__}: {str(exc).strip() or '(no message)'}"
        return ControllerError(self.algorithm.name, agent, k / self.cfg.vehicle.f_s_hz,
                               detail + f" ({n_nb} neighbours)")

    @property
    def done(self) -> bool:
        return self.tick >= self.n_ticks or self.failure is not None


_WARM: set[str] = set()


def warm_up(algorithm: Algorithm | None = None) -> float:
    """Compile (or load from cache) the kernels of ``algorithm`` (default: the built-ins)
    on a tiny run, once per process; returns the seconds it took (0 once warm)."""
    algs = [algorithm] if algorithm is not None else [get_algorithm(a) for a in BUILTINS]
    todo = [a for a in algs if a.name not in _WARM]
    if not todo:
        return 0.0
    t = time.perf_counter()
    with quiet_gc():                  # numba's registries and kernels: see logs.startup
        for alg in todo:
            _WARM.add(alg.name)
            cfg = SimConfig(scenario=Scenario(n=4, mfp_m=30.0), params=alg.defaults(),
                            duration_s=0.4)
            sim = FleetSim(cfg)
            smp = sim.advance(10)
            MetricsAccumulator(4, v0_m_s=4.0, mfp_m=30.0, transient_s=0.0).add(
                smp.times_s, smp.pos_ned_m, smp.vel_ned_m_s, smp.tgt_last_ned_m,
                smp.tgt_next_ned_m)
    return time.perf_counter() - t


SAMPLE_CHUNK_BYTES = 4 << 20   # samples handed over per chunk: stay in cache, not in RAM


def default_chunk_s(cfg: SimConfig) -> float:
    """Simulated seconds per chunk: 10 s, shorter for large fleets so that one chunk's
    samples (4 arrays of 3 floats per agent and sample) fit in SAMPLE_CHUNK_BYTES (at
    N = 5000 a 10 s chunk held 48 MB of samples, written and read back from memory)."""
    per_s = cfg.scenario.n * 4 * 3 * 8 * cfg.sample_rate_hz
    return min(10.0, max(1.0 / cfg.vehicle.f_s_hz, SAMPLE_CHUNK_BYTES / per_s))


def run_sim(cfg: SimConfig,
            on_samples: Callable[[Samples, list[tuple[float, int, int]]], None] | None = None,
            progress: Callable[[float], None] | None = None,
            chunk_s: float | None = None) -> SimResult:
    """Run the whole scenario; ``on_samples`` sees every chunk and the collision events
    (t_s, i, j) counted in it (e.g. a log writer) — also the last one before a
    :class:`ControllerError`, which ends the run."""
    compile_s = warm_up(algorithm_of(cfg.params))
    t0 = time.perf_counter()
    sim = FleetSim(cfg)
    acc = MetricsAccumulator(cfg.scenario.n, v0_m_s=cfg.params.v0_m_s, mfp_m=cfg.scenario.mfp_m,
                             r_coll_m=cfg.r_coll_m, transient_s=cfg.transient_s)
    if chunk_s is None:
        chunk_s = default_chunk_s(cfg)
    chunk = max(1, int(round(chunk_s * cfg.vehicle.f_s_hz)))
    while not sim.done:
        samples = sim.advance(chunk)
        acc.add(samples.times_s, samples.pos_ned_m, samples.vel_ned_m_s,
                samples.tgt_last_ned_m, samples.tgt_next_ned_m)
        if on_samples is not None:
            on_samples(samples, acc.last_events)
        if sim.failure is not None:
            raise sim.failure
        if progress is not None:
            progress(sim.tick / sim.n_ticks)
    wall = time.perf_counter() - t0
    return SimResult(metrics=acc.result(), sim_s=sim.tick / cfg.vehicle.f_s_hz, wall_s=wall,
                     compile_s=compile_s, config=cfg,
                     jammed_share=float(np.mean(sim.tgt_idx <= 1)))

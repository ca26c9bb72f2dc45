"""The SITL server's airframes: the fleet's true and estimated state and one control
period of the world model (T/dt Euler steps, the GPS oscillator at f_s, ground clamping,
ballistic fall with motors off), a part of :class:`sitl.server.SitlServer`."""
from __future__ import annotations

import math
from typing import Callable

import numba
import numpy as np

from sitl.autopilot import G_M_S2
from sitl import hold
from sitl.config import ServerConfig
from sitl.world import draw_outer_kicks, gps_step_inplace, vehicle_kinematics


@numba.njit(cache=True)
def advance_world(pos, vel, gerr_p, gerr_v, vel_sp, active, falling, v_max, a_max, tau, dt,
                  outer_std, nsteps, rng) -> None:
    """``nsteps`` Euler steps of the fleet with ground clamping at z = 0 (NED); vehicles
    ``falling`` (motors off) fly ballistically under gravity instead.  The wind kicks are
    drawn for every vehicle at every step, flying or not, so the random stream does not
    depend on which vehicles fly, nor on which shard of a split world flies them."""
    everyone = np.ones(pos.shape[0], dtype=np.bool_)
    kick = np.zeros((pos.shape[0], 3))
    for _ in range(nsteps):
        draw_outer_kicks(kick, everyone, outer_std, rng)
        vehicle_kinematics(pos, vel, gerr_v, vel_sp, active, v_max, a_max, tau, dt,
                           outer_std, kick)
        for i in range(pos.shape[0]):
            if falling[i]:
                pos[i, 0] += vel[i, 0] * dt
                pos[i, 1] += vel[i, 1] * dt
                pos[i, 2] += vel[i, 2] * dt
                vel[i, 2] += G_M_S2 * dt
            if pos[i, 2] > 0.0:
                pos[i, 2] = 0.0
                if vel[i, 2] > 0.0:
                    vel[i, 2] = 0.0


def spawn_points(cfg: ServerConfig) -> np.ndarray:
    """The vehicles' spawn points (= homes), NED m: ``cfg.spawn_ned_m`` or a square grid."""
    n = cfg.n
    if cfg.spawn_ned_m is not None:
        spawn = np.asarray(cfg.spawn_ned_m, dtype=float).reshape(-1, 3)
        if spawn.shape[0] != n or not np.isfinite(spawn).all():
            raise ValueError(f"--spawn must hold {n} finite [n, e, d] positions")
    else:
        side = int(math.ceil(math.sqrt(n)))
        d = cfg.spawn_spacing_m
        spawn = np.array([[d * (i // side), d * (i % side), 0.0] for i in range(n)])
    spawn[:, 2] = np.minimum(spawn[:, 2], 0.0)
    return spawn


class Airframes:
    """True state (``pos``, ``vel``), GPS errors, the estimate the autopilots see
    (``p_est``, ``v_est``: changes only in :meth:`step`) and the per-tick inputs."""

    __slots__ = ("cfg", "homes", "pos", "vel", "gerr_p", "gerr_v", "p_est", "v_est",
                 "vel_sp", "active", "falling", "outer_std", "rng", "steps_per_tick",
                 "log_every", "gps_every")

    def __init__(self, cfg: ServerConfig, spawn: np.ndarray, rng: np.random.Generator) -> None:
        vp = cfg.vehicle
        n = cfg.n
        self.cfg = cfg
        self.steps_per_tick = int(round(cfg.period_s / vp.dt_s))
        self.log_every = max(1, int(round(0.1 / vp.dt_s)))
        self.gps_every = vp.gps_period_steps()
        self.homes = spawn.copy()
        self.pos = spawn.copy()
        self.vel = np.zeros((n, 3))
        self.gerr_p = np.zeros((n, 3))
        self.gerr_v = np.zeros((n, 3))
        self.p_est = self.pos + self.gerr_p
        self.v_est = self.vel + self.gerr_v
        self.vel_sp = np.zeros((n, 3))
        self.active = np.zeros(n, dtype=np.bool_)
        self.falling = np.zeros(n, dtype=np.bool_)
        self.outer_std = np.sqrt(2.0 * vp.sigma_outer() * vp.dt_s)
        self.rng = rng

    def step(self, k: int, log_state: Callable[[float], None] | None) -> None:
        """Control period ``k`` → ``k + 1``: Euler steps in chunks that end at every GPS
        update and log sample (``log_state(t_s)``); then the new estimate."""
        vp = self.cfg.vehicle
        done = 0
        n_steps = self.steps_per_tick
        step0 = k * n_steps
        while done < n_steps:
            chunk = min(self.log_every - (step0 + done) % self.log_every,
                        self.gps_every - (step0 + done) % self.gps_every,
                        n_steps - done)
            advance_world(self.pos, self.vel, self.gerr_p, self.gerr_v, self.vel_sp, self.active,
                          self.falling, vp.v_max_m_s, vp.a_max_m_s2, vp.tau_s, vp.dt_s,
                          self.outer_std, chunk, self.rng)
            done += chunk
            s = step0 + done
            if s % self.gps_every == 0:
                gps_step_inplace(self.gerr_p, self.gerr_v, vp.sigma_gps(), 1.0 / vp.f_s_hz, self.rng)
            if log_state is not None and s % self.log_every == 0:
                log_state(s * vp.dt_s)
        self.p_est = self.pos + self.gerr_p
        self.v_est = self.vel + self.gerr_v

    def warm_up(self) -> None:
        """Load/compile the numba kernels before the clock starts (no state changes)."""
        vp = self.cfg.vehicle
        z = np.zeros((1, 3))
        advance_world(z.copy(), z.copy(), z.copy(), z.copy(), z.copy(), np.zeros(1, np.bool_),
                      np.zeros(1, np.bool_), vp.v_max_m_s, vp.a_max_m_s2, vp.tau_s, vp.dt_s,
                      self.outer_std, 1, np.random.default_rng(0))
        gps_step_inplace(z.copy(), z.copy(), vp.sigma_gps(), 1.0 / vp.f_s_hz,
                         np.random.default_rng(0))
        hold.warm_up()

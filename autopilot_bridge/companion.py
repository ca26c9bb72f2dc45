"""A companion: one :class:`~autopilot_bridge.link.Link`, a traffic controller and that
agent's target schedule, flown in vehicle time.

Phases: SETUP (connect, [GUIDED], arm, take off, offboard — a generator of link steps),
POSITION (offboard P-control to the agent's initial position of the scenario, no radio),
SCENARIO (from vehicle time ``start_s``: each control tick k, on the LOCAL_POSITION_NED
stamped t_k: own estimate → target reached? next → UTM broadcast → controller on the
neighbour table → velocity setpoint stamped t_k, the lockstep answer), then DONE/FAILED.
This is the fast path's per-tick order (:mod:`traffic_algos.sim.fastpath`).
"""
from __future__ import annotations

import math
import time
from typing import Optional

import numpy as np

from autopilot_bridge.link import CMD_NAV_LAND, Action, Link, LinkError, Wait
from traffic_algos.algorithms.controllers import agent_setpoint
from traffic_algos.algorithms.paramset import ParamSet
from traffic_algos.algorithms.registry import algorithm_of
from traffic_algos.sim.scenarios import Scenario, TargetSchedule

SETUP, POSITION, SCENARIO, DONE, FAILED = "setup", "position", "scenario", "done", "failed"
KP_POSITION_1_S = 0.5        # positioning / altitude-hold gain
TAKEOFF_ALT_MAX_M = 5.0      # take off this high, then climb to the start point in offboard
_agent_setpoint = agent_setpoint.py_func   # the fast path's per-agent step, called from Python
GIVE_UP_S = 10.0             # autopilot silent this long (wall) while flying: give up
REENTER_S = 2.0              # offboard lost while we fly: try to re-enter this often


class Companion:
    """One agent's companion (see module docstring)."""

    def __init__(self, agent: int, link: Link, params: ParamSet, scenario: Scenario,
                 schedule: TargetSchedule, start_ned_m: np.ndarray, start_s: float,
                 end_s: float | None = None, speed: float | None = 1.0,
                 connect_timeout_s: float = 10.0, land_at_end: bool = False,
                 fail_at_s: float | None = None, give_up_s: float = GIVE_UP_S) -> None:
        self.agent = agent
        self.link = link
        self.schedule = schedule
        self.prm = params.to_vector()
        self.v0 = params.v0_m_s
        self.algorithm = algorithm_of(params)
        self.ctrl = self.algorithm.controller
        self.controller_failed = False
        self.start = np.asarray(start_ned_m, dtype=np.float64)
        self.period_ms = link.period_ms
        self.start_ms = int(round(start_s * 1000))
        self.end_ms = None if end_s is None else int(round(end_s * 1000))
        self.fail_ms = None if fail_at_s is None else int(round(fail_at_s * 1000))
        self.speed = speed                     # vehicle/wall time ratio; None = lockstep
        if speed:                              # wall seconds per vehicle ms / per tick
            self._wall_per_ms = 1.0 / 1000.0 / speed
            self._tick_wall_s = self.period_ms * self._wall_per_ms
        self.hold_alt = scenario.dim == 2
        self.floor_z = scenario.floor_z_ned_m
        self.r2 = scenario.r_target_m ** 2
        self.land_at_end = land_at_end
        self.give_up_s = give_up_s
        self.failed_in_setup = False
        self.phase = SETUP
        self.error: Optional[str] = None
        self.streaming = False
        self.target: Optional[np.ndarray] = None
        self.targets_reached = 0
        self.est_p = np.zeros(3)
        self.est_v = np.zeros(3)
        self.out = np.zeros(3)
        self.next_tick_ms = 0
        self.last_k = -1
        self.last_t_ms = -1
        self.ticks = self.late = self.missed = self.late_scenario = 0
        self.max_late_s = 0.0
        self.late_ticks_ms: list[int] = []
        self._wall0 = math.inf                 # wall time of vehicle time 0 (min filter)
        self._action: Optional[Action] = self._setup(connect_timeout_s)
        self._wait: Optional[Wait] = None
        self._next_reenter = 0.0
        self._next_stream = 0.0
        link.on_position = self.on_position
        z = np.zeros((1, 3))                   # compile/load the controller now, not at t0
        self.ctrl(self.prm, self.est_p, self.est_v, self.start, z, z, 0, self.out)

    # ---------------------------------------------------------------- setup
    def _setup(self, connect_timeout_s: float) -> Action:
        """PX4: arm on the ground, stream setpoints, OFFBOARD, climb in offboard (MAVSDK's
        offboard example; under control, so holding a lockstep clock, from OFFBOARD on).  ArduPilot: GUIDED, arm, take off, then velocity setpoints
        right away (they take over the climb)."""
        ln = self.link
        yield from ln.connect(connect_timeout_s)
        if ln.flavour == "ardupilot":
            home_amsl = ln.home_amsl
            alt = (ln.home[2] - self.start[2]) - home_amsl    # start altitude above home
            climb = min(alt, TAKEOFF_ALT_MAX_M)
            yield from ln.offboard.start()                    # GUIDED before arming
            if not ln.telemetry.armed:
                yield from ln.action.arm()
            if (ln.home[2] - ln.telemetry.pos[2]) - home_amsl < climb - 1.0:
                # do not wait for the climb: a lockstep clock may be held until our
                # velocity setpoints (accepted once airborne in GUIDED) take over
                yield from ln.action.takeoff(climb, wait=False)
            self.streaming = True
        else:
            if not ln.telemetry.armed:        # arm first: then entering OFFBOARD is entering
                yield from ln.action.arm()    # control, and a held lockstep clock is only
            yield from self._enter_offboard()  # released once every vehicle is set up
        if self.phase == SETUP:
            self.phase = POSITION

    def _enter_offboard(self) -> Action:
        self.streaming = True
        yield from self.link.offboard.start()

    # ------------------------------------------------------------ per frame
    def on_position(self, t_ms: int) -> None:
        """A LOCAL_POSITION_NED arrived: run a control tick if one is due."""
        if self.fail_ms is not None and t_ms >= self.fail_ms and self.phase != FAILED:
            self._die()                       # also in setup (t = 0 is held until all are up)
            return
        if not self.streaming:
            return
        if t_ms < self.next_tick_ms:
            if t_ms == self.last_t_ms:        # the same tick asked again (lockstep): answer it
                out = self.out
                self.link.offboard.send_velocity_ned(out[0], out[1], out[2], t_ms)
            return
        period = self.period_ms
        k = t_ms // period
        self.next_tick_ms = (k + 1) * period
        self.last_t_ms = t_ms
        if self.last_k >= 0 and k > self.last_k + 1:
            self.missed += k - self.last_k - 1
        self.last_k = k
        tel = self.link.telemetry
        p, v = self.est_p, self.est_v
        p[0], p[1], p[2] = tel.pos
        v[0], v[1], v[2] = tel.vel
        out = self.out
        if self.phase == SCENARIO or t_ms >= self.start_ms:
            if self.end_ms is not None and t_ms >= self.end_ms:
                self._finish()
                return
            if self.phase != SCENARIO:
                self.phase = SCENARIO
                self.target = self.schedule.first(self.agent)
            tgt = self.target
            d0, d1, d2 = p[0] - tgt[0], p[1] - tgt[1], p[2] - tgt[2]
            if d0 * d0 + d1 * d1 + d2 * d2 < self.r2:
                tgt = self.target = self.schedule.after(self.agent)
                self.targets_reached += 1
            self.link.neighbours.broadcast(p, v, tgt)
            nb_pos, nb_vel, n_nb = self.link.neighbours.current(t_ms, period)
            vz_hold = KP_POSITION_1_S * (self.start[2] - p[2])     # 2D: hold the altitude
            try:
                ok = _agent_setpoint(self.ctrl, self.prm, p, v, tgt, nb_pos, nb_vel, n_nb,
                                     self.hold_alt, vz_hold, self.floor_z, out)
            except Exception as exc:
                self._controller_failure(t_ms, n_nb, f"controller raised {type(exc).__name__}: "
                                         f"{str(exc).strip() or '(no message)'}")
                return
            if not ok:
                self._controller_failure(t_ms, n_nb, "controller returned a non-finite velocity "
                                         f"{out.tolist()}")
                return
        else:
            # to the start point, also while setup still runs: what a tick sends must not
            # depend on when (in wall time) an action completed — lockstep determinism
            out[:] = KP_POSITION_1_S * (self.start - p)
            n = math.sqrt(float(out @ out))
            if n > self.v0:
                out *= self.v0 / n
        self.link.offboard.send_velocity_ned(out[0], out[1], out[2], t_ms)
        self.ticks += 1
        if self.speed:
            wall = time.monotonic()
            w0 = wall - t_ms * self._wall_per_ms
            if w0 < self._wall0:
                self._wall0 = w0
            tick_s = self._tick_wall_s
            late = wall - (self._wall0 + k * tick_s)
            if late > tick_s:
                self.late += 1
                if self.phase == SCENARIO:
                    self.late_scenario += 1
                if len(self.late_ticks_ms) < 20:
                    self.late_ticks_ms.append(k * period)
            self.max_late_s = max(self.max_late_s, late)

    # ------------------------------------------------------------ periodic
    def service(self, now: float) -> None:
        """Heartbeat, setup steps, offboard re-entry and silence checks (called ~20 Hz)."""
        ln = self.link
        ln.service(now)
        if self.phase in (DONE, FAILED):
            return
        if self._action is not None:
            if self.streaming and now >= self._next_stream:   # keep the stream > 2 Hz in wall time
                self._next_stream = now + 0.1
                o = self.out                  # the last setpoint again: idempotent
                ln.offboard.send_velocity_ned(o[0], o[1], o[2])
            self.step(now)
            return
        if now - ln.telemetry.last_rx > self.give_up_s:
            self._fail(f"autopilot on {ln.ep} silent for {self.give_up_s:g} s (SITL gone?)")
            return
        if not ln.offboard.is_active() and now >= self._next_reenter and now - ln.telemetry.last_rx < 1.0:
            self._next_reenter = now + REENTER_S
            self._action = self._enter_offboard()

    @property
    def busy(self) -> bool:
        """An action (setup, offboard re-entry) is in progress."""
        return self._action is not None

    def step(self, now: float) -> None:
        """Advance the current action as far as its conditions allow (cheap; the runner
        calls it after every batch of datagrams so setup costs round trips, not polls)."""
        if self._action is None or self.phase == FAILED:
            return
        try:
            while True:
                if self._wait is None:
                    self._wait = next(self._action)
                if self._wait.until():
                    self._wait = None
                    continue
                if now > self._wait.deadline:
                    raise self._wait.error(self._wait.what)
                break
        except StopIteration:
            self._action = self._wait = None
        except LinkError as exc:
            self._action = self._wait = None
            self._fail(str(exc))

    def _finish(self) -> None:
        self.phase = DONE
        self.streaming = False
        if self.land_at_end:
            self.link.action.send_command(CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)

    def _fail(self, why: str) -> None:
        self.failed_in_setup = self.phase == SETUP
        self.phase = FAILED
        self.streaming = False
        self.error = why

    def _controller_failure(self, t_ms: int, n_nb: int, what: str) -> None:
        """The algorithm failed: stop this agent (zero setpoint, then silence: the autopilot
        holds) and flag it, so the runner can end the run."""
        self.out[:] = 0.0
        self.link.offboard.send_velocity_ned(0.0, 0.0, 0.0, t_ms)
        self.controller_failed = True
        self._fail(f"algorithm {self.algorithm.name!r}: agent {self.agent} at "
                   f"t={t_ms / 1000:g} s: {what} ({n_nb} neighbours)")

    def _die(self) -> None:
        """Fault injection: stop answering as if the process had been killed."""
        self._fail(f"fault injected at t={self.fail_ms / 1000:g} s")
        self.link.on_position = None
        self.link.close()

    def summary(self) -> dict:
        ln = self.link
        return {"agent": self.agent, "phase": self.phase, "error": self.error,
                "ticks": self.ticks, "late": self.late, "missed": self.missed,
                "late_scenario": self.late_scenario, "late_ticks_ms": self.late_ticks_ms,
                "max_late_s": round(self.max_late_s, 4), "targets_reached": self.targets_reached,
                "frames_in": ln.frames_in, "frames_out": ln.frames_out,
                "utm_in": ln.neighbours.frames, "rejected_signature": sum(ln.rejected.values()),
                "reconnects": ln.reconnects}

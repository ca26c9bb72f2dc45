"""Many companions in one process: one selector over their sockets, no threads.

Per datagram the cost is the link's frame scan; control ticks run inside the
LOCAL_POSITION_NED handler; everything slow (setup steps, heartbeats, silence checks)
runs from :meth:`Runner.run` at ~20 Hz wall.
"""
from __future__ import annotations

import math
import selectors
import signal
import sys
import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from autopilot_bridge.companion import DONE, FAILED, GIVE_UP_S, Companion
from autopilot_bridge.link import Link, parse_url
from logs.geo import DEFAULT_HOME
from logs.identity import MAX_VEHICLES, sysid_of, uas_id_of
from sitl.runspec import RunSpec
from traffic_algos.algorithms.params import flown_params
from traffic_algos.algorithms.paramset import ParamSet
from traffic_algos.sim.scenarios import Scenario, TargetSchedule, default_start_s, initial_positions

SERVICE_PERIOD_S = 0.05
EXIT_CONTROLLER_FAILED = 4   # `companions`: an agent's controller raised or returned NaN


@dataclass
class FleetPlan:
    """What the companions of one scenario run need to agree on."""

    scenario: Scenario
    params: ParamSet
    seed: int = 0
    start_s: Optional[float] = None      # vehicle time of the scenario start (default: derived)
    home: tuple = DEFAULT_HOME

    @classmethod
    def from_spec(cls, spec: RunSpec) -> "FleetPlan":
        """The plan of a run's settings (ValueError on a bad parameter set or scenario)."""
        w = spec.world
        params = flown_params(spec.paramset, spec.algorithm, w.scenario, w.dim)
        sc = Scenario(name=w.scenario, dim=w.dim, n=w.n, mfp_m=w.mfp_m, r_target_m=w.r_target_m)
        return cls(sc, params, seed=w.seed, start_s=w.start_s, home=w.home_lat_deg_lon_deg_alt_m)

    def start_time_s(self) -> float:
        return self.start_s if self.start_s is not None else default_start_s(
            self.scenario, self.params.v0_m_s)

    def initial_positions(self) -> np.ndarray:
        """The placement of this seed (same generator, same draws as the fast path's; the
        fast path numbers fleets of LOCALITY_MIN_AGENTS and more in spatial order, a size
        MAVLink runs do not reach)."""
        return initial_positions(self.scenario, np.random.default_rng(self.seed))


def agent_url(base: str, agent: int) -> str:
    """The connection string of one agent: the base port shifted by the agent index."""
    ep = parse_url(base)
    if ep.port + agent > 65535:
        raise ValueError(f"port {ep.port + agent} out of range for agent {agent}")
    return f"{ep.kind}:{ep.host}:{ep.port + agent}"


def build_companions(plan: FleetPlan, agents: list[int], connect_base: str, *,
                     end_s: float | None = None, speed: float | None = 1.0,
                     connect_timeout_s: float = 10.0, signing_key: bytes | None = None,
                     land_at_end: bool = False, faults: dict[int, float] | None = None,
                     give_up_s: float = GIVE_UP_S) -> list[Companion]:
    """One companion per agent, agent i on ``connect_base`` port + i, its autopilot's
    sysid and radio id those of vehicle i (:mod:`logs.identity`)."""
    sc = plan.scenario
    bad = [a for a in agents if not 0 <= a < sc.n]
    if bad:
        raise ValueError(f"agent {bad[0]} out of range 0..{sc.n - 1}")
    if max(agents, default=0) >= MAX_VEHICLES:
        raise ValueError(f"agent {max(agents)}: one SITL hosts at most {MAX_VEHICLES} vehicles")
    start = plan.initial_positions()
    schedule = TargetSchedule(sc, plan.seed, agents=agents)
    out = []
    try:
        for a in agents:
            link = Link(agent_url(connect_base, a), target_sysid=sysid_of(a), home=plan.home,
                        signing_key=signing_key, uas_id=uas_id_of(a))
            out.append(Companion(a, link, plan.params, sc, schedule, start[a], plan.start_time_s(),
                                 end_s=end_s, speed=speed, connect_timeout_s=connect_timeout_s,
                                 land_at_end=land_at_end, give_up_s=give_up_s,
                                 fail_at_s=(faults or {}).get(a)))
    except Exception:
        for c in out:
            c.link.close()
        raise
    return out


class Runner:
    """Drives companions until all are done/failed or :meth:`stop` is called."""

    def __init__(self, companions: list[Companion]) -> None:
        self.companions = companions
        self.sel = selectors.DefaultSelector()
        for c in companions:
            self.sel.register(c.link.sock, selectors.EVENT_READ, c)
            c.link.on_socket_change = self._swapper(c)
        self._stopped = False
        self._unregistered: set[int] = set()
        self.wall_s = 0.0
        self.on_fail: Callable[[Companion], None] | None = None

    def _swapper(self, c: Companion) -> Callable:
        """A TCP link reconnected on a new socket: watch that one instead."""
        def swap(old, new) -> None:
            if id(c) in self._unregistered:
                return
            try:
                self.sel.unregister(old)
            except (KeyError, ValueError, OSError):
                pass
            self.sel.register(new, selectors.EVENT_READ, c)
        return swap

    def stop(self, *_: object) -> None:
        self._stopped = True

    def run(self, timeout_s: float = math.inf) -> None:
        t0 = time.monotonic()
        next_service = 0.0
        sel = self.sel
        reported: set[int] = set()
        while not self._stopped:
            now = time.monotonic()
            wait = max(0.0, next_service - now)
            events = sel.select(wait)
            for key, _ in events:
                try:
                    key.data.link.on_readable()
                except OSError:
                    pass
            now = time.monotonic()
            for key, _ in events:               # setup steps of the woken, at round-trip speed
                c = key.data                    # (time-outs: the service pass below)
                if c.busy:
                    c.step(now)
            if now < next_service:
                continue
            next_service = now + SERVICE_PERIOD_S
            alive = 0
            for c in self.companions:
                c.service(now)
                if c.phase == FAILED and c.agent not in reported:
                    reported.add(c.agent)
                    self._drop(c)
                    if self.on_fail is not None:
                        self.on_fail(c)
                alive += c.phase not in (DONE, FAILED)
            if not alive or now - t0 > timeout_s:
                break
        self.wall_s = time.monotonic() - t0

    def _drop(self, c: Companion) -> None:
        if id(c) in self._unregistered:
            return
        self._unregistered.add(id(c))
        try:
            self.sel.unregister(c.link.sock)
        except (KeyError, ValueError, OSError):
            pass

    def close(self) -> None:
        for c in self.companions:
            self._drop(c)
            c.link.close()
        self.sel.close()

    def summary(self) -> dict:
        """Totals over the companions plus the failures (agent, error)."""
        per = [c.summary() for c in self.companions]
        return {"companions": len(per), **merge_summaries(per),
                "wall_s": round(self.wall_s, 3),
                "cpu_s": round(time.process_time(), 3),     # this process, start-up included
                "phases": {ph: sum(p["phase"] == ph for p in per) for ph in {p["phase"] for p in per}},
                "failed": [{"agent": p["agent"], "error": p["error"]} for p in per
                           if p["phase"] == FAILED]}


SUMMED = ("ticks", "late", "late_scenario", "missed", "frames_in", "frames_out", "utm_in",
          "targets_reached", "rejected_signature", "reconnects")


def merge_summaries(parts: list[dict]) -> dict:
    """Tick/frame totals, late fraction, worst lateness and the first 50 late ticks of
    companion (or per-process runner) summaries."""
    tot = {k: sum(p.get(k, 0) for p in parts) for k in SUMMED}
    return {**tot, "late_fraction": tot["late"] / tot["ticks"] if tot["ticks"] else 0.0,
            "max_late_s": max((p["max_late_s"] for p in parts), default=0.0),
            "late_ticks_ms": sorted({t for p in parts for t in p.get("late_ticks_ms", ())})[:50]}


def install_signal_handlers(runner: Runner) -> None:
    """SIGINT/SIGTERM end the run loop cleanly (the summary is still written)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, runner.stop)


def report_failure(c: Companion, stream=sys.stderr) -> None:
    stream.write(f"uavtraffic companions: agent {c.agent}: {c.error}\n")
    stream.flush()

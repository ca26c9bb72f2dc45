"""Adverse roles in a fast-path fleet: lost companions, non-cooperative traffic, extra loss.

Pre-flight validation flies a parameter set against conditions the nominal runs never
show.  :class:`FleetFaults` names them per agent; :class:`~traffic_algos.sim.fastpath.FleetSim`
turns them into per-agent arrays for its tick loop:

* **lost companion** (agent, t): from the tick at t on the companion is dead and sends no
  setpoints; the autopilot keeps the last setpoint until its offboard loss timeout (PX4
  ``COM_OF_LOSS_T``, 1 s) and then holds where a zero-velocity command stops (PX4 Hold, as
  the SITL's autopilot does: hold point p̂ + v̂·τ, P-control at 0.5 1/s, at most 3 m/s
  horizontally).  With ``lost_visible`` its position keeps reaching the others (as the
  autopilot's own Remote ID / ADS-B-out broadcast would), so they can fly around it;
  without, the vehicle falls silent with its companion (what the MAVLink loop does, where
  the companion sends the UTM frames).
* **non-cooperative** agents broadcast their estimate like everyone else but fly
  straight lines across the arena at v0, back and forth between the two points where a
  line through their start point in a random direction meets the arena's boundary, and
  react to nobody.
* **extra loss**: every received packet is additionally dropped with this probability,
  whatever the distance (on top of the radio's distance-dependent loss).

With no faults (``SimConfig.faults = None``) none of this runs and no random number is
drawn for it: default runs are bit-for-bit those of a fleet without this module.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from sitl.hold import OFFBOARD_LOSS_S, hold_point, hold_velocity
from traffic_algos.sim.scenarios import Scenario, one_by_one

NEVER = np.iinfo(np.int64).max // 4   # a tick no run reaches


@dataclass(frozen=True)
class FleetFaults:
    """Which agents lose their companion (and when, in scenario seconds), which fly as
    non-cooperative traffic, and the extra packet loss."""

    lost_at_s: tuple[tuple[int, float], ...] = ()
    non_cooperative: tuple[int, ...] = ()
    extra_loss: float = 0.0
    offboard_loss_s: float = OFFBOARD_LOSS_S
    lost_visible: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "lost_at_s", tuple((int(a), float(t)) for a, t in self.lost_at_s))
        object.__setattr__(self, "non_cooperative", tuple(int(a) for a in self.non_cooperative))
        for a, t in self.lost_at_s:
            if not math.isfinite(t) or t < 0:
                raise ValueError(f"companion loss time must be >= 0 s, got {t!r}")
        agents = [a for a, _ in self.lost_at_s] + list(self.non_cooperative)
        if len(set(agents)) != len(agents):
            raise ValueError("an agent can have only one fault role")
        if any(a < 0 for a in agents):
            raise ValueError("fault agents must be >= 0")
        if not (math.isfinite(self.extra_loss) and 0.0 <= self.extra_loss <= 1.0):
            raise ValueError(f"extra_loss must be in [0, 1], got {self.extra_loss!r}")
        if not (math.isfinite(self.offboard_loss_s) and self.offboard_loss_s > 0):
            raise ValueError(f"offboard_loss_s must be > 0, got {self.offboard_loss_s!r}")

    def special(self) -> set[int]:
        """Agents that do not fly the traffic algorithm (left out of v_eff and jams)."""
        return {a for a, _ in self.lost_at_s} | set(self.non_cooperative)

    def arrays(self, n: int, f_s_hz: float) -> tuple[np.ndarray, ...]:
        """Per agent: the tick its companion dies, the tick its autopilot starts holding,
        the tick it falls silent, and whether it is non-cooperative."""
        bad = [a for a in self.special() if a >= n]
        if bad:
            raise ValueError(f"fault agent {bad[0]} out of range 0..{n - 1}")
        fail = np.full(n, NEVER, dtype=np.int64)
        hold = np.full(n, NEVER, dtype=np.int64)
        silent = np.full(n, NEVER, dtype=np.int64)
        for a, t in self.lost_at_s:
            fail[a] = int(math.ceil(t * f_s_hz - 1e-9))
            # the autopilot holds at the first check after COM_OF_LOSS_T without a setpoint
            # (the last came a tick before the kill): 1.2 s after it, as the loop's log shows
            hold[a] = fail[a] + int(math.floor(self.offboard_loss_s * f_s_hz + 1e-9)) + 1
            if not self.lost_visible:
                silent[a] = fail[a]
        straight = np.zeros(n, dtype=np.bool_)
        straight[list(self.non_cooperative)] = True
        return fail, hold, silent, straight

    def to_dict(self) -> dict:
        return {"lost_at_s": [list(x) for x in self.lost_at_s],
                "non_cooperative": list(self.non_cooperative), "extra_loss": self.extra_loss,
                "offboard_loss_s": self.offboard_loss_s, "lost_visible": self.lost_visible}


def crossing_ends(sc: Scenario, start: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The two points where a line through ``start`` in a random direction leaves the
    arena (2D: in the flight plane; 3D: the cube)."""
    if sc.dim == 2:
        a = rng.uniform(0.0, 2.0 * math.pi)
        u = np.array([math.cos(a), math.sin(a), 0.0])
    else:
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
    lo = sc.centre_ned_m() - sc.arena_m / 2
    hi = sc.centre_ned_m() + sc.arena_m / 2

    def reach(d: np.ndarray) -> float:
        ts = [((hi[c] if d[c] > 0 else lo[c]) - start[c]) / d[c] for c in range(sc.dim) if abs(d[c]) > 1e-12]
        return max(0.0, min(ts))

    return start + reach(u) * u, start - reach(-u) * u


class StraightLineSchedule:
    """A target schedule in which the non-cooperative agents shuttle along their crossing
    line; every other agent keeps the scenario's own schedule (and its draws)."""

    def __init__(self, inner, sc: Scenario, seed: int, agents: tuple[int, ...], start: np.ndarray) -> None:
        self.inner = inner
        self.ends = {a: crossing_ends(sc, start[a], np.random.default_rng([int(seed), 0x5C, a]))
                     for a in agents}
        self._k = {a: 0 for a in agents}

    def first(self, agent: int) -> np.ndarray:
        if agent not in self.ends:
            return self.inner.first(agent)
        self._k[agent] = 0
        return self.ends[agent][0].copy()

    def after(self, agent: int) -> np.ndarray:
        if agent not in self.ends:
            return self.inner.after(agent)
        self._k[agent] += 1
        return self.ends[agent][self._k[agent] % 2].copy()

    def after_many(self, agent: int, count: int) -> np.ndarray:
        if agent not in self.ends:
            return self.inner.after_many(agent, count)
        return one_by_one(self.after, agent, count)


@numba.njit(cache=True, error_model="numpy")
def filter_receptions(k, silent_tick, extra_loss, rng, ptr, idx) -> None:
    """Drop, in place, the receptions of tick k's broadcast from silent vehicles
    (k ≥ their silent tick) and, with probability ``extra_loss``, any other."""
    n = ptr.shape[0] - 1
    m = 0
    for i in range(n):
        lo, hi = ptr[i], ptr[i + 1]
        ptr[i] = m
        for q in range(lo, hi):
            j = idx[q]
            if k >= silent_tick[j]:
                continue
            if extra_loss > 0.0 and rng.random() < extra_loss:
                continue
            idx[m] = j
            m += 1
    ptr[n] = m


@numba.njit(cache=True, error_model="numpy")
def fault_setpoint(i, k, fail_tick, hold_tick, straight, hold_pt, est_p, est_v, target,
                   v0, tau, out) -> int:
    """The setpoint of an agent with a fault role at tick k: returns 0 (no role now: run
    the controller), 1 (``out`` written) or 2 (keep the previous setpoint)."""
    if k >= hold_tick[i]:                  # the SITL autopilot's own hold kernels
        if k == hold_tick[i]:
            hold_point(est_p, est_v, tau, hold_pt[i])
        hold_velocity(hold_pt[i], est_p, out)
        return 1
    if k >= fail_tick[i]:
        return 2
    if straight[i]:
        d2 = 0.0
        for c in range(3):
            out[c] = target[c] - est_p[c]
            d2 += out[c] * out[c]
        d = math.sqrt(d2)
        for c in range(3):
            out[c] = v0 * out[c] / d if d > 0.0 else 0.0
        return 1
    return 0

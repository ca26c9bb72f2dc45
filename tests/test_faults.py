"""Fault roles of the fast path (traffic_algos.sim.faults): lost companion → PX4 Hold,
non-cooperative straight-line traffic, silent vehicles and extra packet loss."""
import numpy as np
import pytest

from traffic_algos.algorithms.params import default_params
from traffic_algos.sim.fastpath import FleetSim, SimConfig
from traffic_algos.sim.faults import NEVER, FleetFaults, filter_receptions
from traffic_algos.sim.scenarios import Scenario


def _cfg(faults=None, n=12, duration=60.0, seed=3) -> SimConfig:
    return SimConfig(scenario=Scenario(n=n, mfp_m=25.0), params=default_params("cv"),
                     duration_s=duration, seed=seed, faults=faults)


def _fly(cfg: SimConfig):
    sim = FleetSim(cfg)
    return sim, sim.advance(10_000)


def test_empty_roles_leave_the_run_bit_for_bit_unchanged():
    _, a = _fly(_cfg())
    _, b = _fly(_cfg(FleetFaults()))                 # the role machinery on, no roles
    _, c = _fly(_cfg(FleetFaults(lost_at_s=((0, 1e4),))))   # a loss after the end
    for other in (b, c):
        np.testing.assert_array_equal(a.pos_ned_m, other.pos_ned_m)
        np.testing.assert_array_equal(a.vel_ned_m_s, other.vel_ned_m_s)


def test_lost_companion_flies_on_then_holds():
    _, s = _fly(_cfg(FleetFaults(lost_at_s=((0, 20.0),))))
    t = s.times_s
    speed = np.linalg.norm(s.vel_ned_m_s[:, 0, :2], axis=1)
    assert speed[(t > 15) & (t < 20)].mean() > 2.5            # flying before
    assert speed[(t > 20) & (t < 21)].mean() > 2.0            # last setpoint kept ~1 s
    late = (t > 30)
    assert speed[late].mean() < 1.0                          # held (wind noise only)
    p = s.pos_ned_m[late, 0, :2]
    assert np.max(np.linalg.norm(p - p.mean(axis=0), axis=1)) < 5.0
    others = np.linalg.norm(s.vel_ned_m_s[late, 1:, :2], axis=2).mean()
    assert others > 2.0                                       # the rest fly on


def test_non_cooperative_vehicles_fly_straight_lines_and_ignore_the_fleet():
    cfg = _cfg(FleetFaults(non_cooperative=(10, 11)))
    sim, s = _fly(cfg)
    half = cfg.scenario.arena_m / 2
    for a in (10, 11):
        ends = sim.schedule.ends[a]
        assert all(abs(abs(e[:2]).max() - half) < 1e-6 for e in ends)   # on the boundary
        u = (ends[1] - ends[0])[:2] / np.linalg.norm((ends[1] - ends[0])[:2])
        p = s.pos_ned_m[:, a, :2] - ends[0][:2]
        off = np.abs(p[:, 0] * u[1] - p[:, 1] * u[0])              # distance from the line
        assert off[s.times_s > 10].max() < 6.0     # no evasion: wind noise only


def test_filter_receptions_drops_silent_senders_and_extra_loss():
    rng = np.random.default_rng(0)
    n = 50
    ptr = np.arange(0, n * (n - 1) + 1, n - 1, dtype=np.int64)
    idx = np.array([j for i in range(n) for j in range(n) if j != i], dtype=np.int64)
    silent = np.full(n, NEVER, dtype=np.int64)
    silent[7] = 5
    p1, i1 = ptr.copy(), idx.copy()
    filter_receptions(4, silent, 0.0, rng, p1, i1)             # before the silence: all kept
    assert p1[-1] == idx.size
    filter_receptions(5, silent, 0.0, rng, p1, i1)
    assert p1[-1] == idx.size - (n - 1) and 7 not in set(i1[:p1[-1]].tolist())
    p2, i2 = ptr.copy(), idx.copy()
    filter_receptions(0, np.full(n, NEVER, dtype=np.int64), 0.2, rng, p2, i2)
    kept = p2[-1] / idx.size
    assert 0.75 < kept < 0.85


def test_silent_lost_vehicle_is_not_heard():
    visible = FleetSim(_cfg(FleetFaults(lost_at_s=((0, 10.0),))))
    silent = FleetSim(_cfg(FleetFaults(lost_at_s=((0, 10.0),), lost_visible=False)))
    for sim in (visible, silent):
        sim.advance(100)                                    # 20 s
    s = 99 % silent.ring.slots
    heard = lambda sim: 0 in set(sim.ring.idx[s, :sim.ring.ptr[s, -1]].tolist())
    assert heard(visible) and not heard(silent)


def test_bad_fault_roles_are_refused():
    with pytest.raises(ValueError, match="extra_loss"):
        FleetFaults(extra_loss=1.5)
    with pytest.raises(ValueError, match="one fault role"):
        FleetFaults(lost_at_s=((1, 5.0),), non_cooperative=(1,))
    with pytest.raises(ValueError, match="out of range"):
        FleetSim(_cfg(FleetFaults(non_cooperative=(40,))))

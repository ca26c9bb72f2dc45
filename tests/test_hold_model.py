"""One hold model (sitl.hold): the SITL's autopilot and the fast path's lost-companion
fault command the same velocity, bit for bit, from the same hold point."""
from __future__ import annotations

import numpy as np

from sitl import flavours as fl
from sitl.autopilot import Vehicle
from sitl.hold import V_HOLD_MAX_M_S, hold_point, hold_velocity
from traffic_algos.sim.faults import fault_setpoint

LIMITS = {"SIM_V_MAX": 12.0, "SIM_A_MAX": 5.0, "SIM_TAU": 1.0, "home_amsl_m": 488.0}


def test_sitl_hold_and_fast_path_fault_fly_the_same_kernels() -> None:
    rng = np.random.default_rng(7)
    capped = 0
    for _ in range(500):
        p, v = rng.normal(size=3) * 20.0, rng.normal(size=3) * 5.0
        veh = Vehicle(0, fl.FLAVOURS["px4"], np.zeros(3), LIMITS)
        veh.behaviour = fl.B_HOLD                 # flying, so _hold_here keeps HOLD
        veh._hold_here(p, v)
        want_pt, want_v = np.empty(3), np.empty(3)
        hold_point(p, v, LIMITS["SIM_TAU"], want_pt)
        hold_velocity(want_pt, p, want_v)
        assert np.array_equal(veh.hold_ned_m, want_pt)
        assert np.array_equal(veh.velocity_setpoint(p), want_v)
        hold_pt, out = np.zeros((1, 3)), np.zeros(3)
        role = fault_setpoint(0, 5, np.array([0]), np.array([5]), np.zeros(1, np.bool_),
                              hold_pt, p, v, np.zeros(3), 5.0, LIMITS["SIM_TAU"], out)
        assert role == 1 and np.array_equal(hold_pt[0], want_pt) and np.array_equal(out, want_v)
        capped += np.hypot(*want_v[:2]) > V_HOLD_MAX_M_S - 1e-9
    assert capped > 100                           # the speed cap was exercised

"""The simulated autopilot's hold model, in one place: the SITL's autopilot
(:mod:`sitl.autopilot`) flies it, and the fast path's lost-companion fault
(:mod:`traffic_algos.sim.faults`) should fly the same kernels (:func:`hold_point`,
:func:`hold_velocity`) and constants.

Hold: the hold point is where a zero-velocity command stops (p̂ + v̂·τ); the velocity
command is P-control towards it at ``KP_POS_1_S``, horizontally capped at
``V_HOLD_MAX_M_S``.  Hold starts once no offboard setpoint came for PX4's
``COM_OF_LOSS_T`` (default ``OFFBOARD_LOSS_S``).  Only numba and math are imported: the
fast path calls these kernels from its own and must not pull in pymavlink.  The cap's
norm is ``sqrt(x² + y²)`` (not ``hypot``), the fast path's formula, so that its runs
stay bit for bit what they were.
"""
from __future__ import annotations

import math

import numba
import numpy as np

KP_POS_1_S = 0.5         # position-loop gain: with tau = 1 s gives damping 0.71
V_HOLD_MAX_M_S = 3.0     # speed cap while holding / landing horizontally
OFFBOARD_LOSS_S = 1.0    # PX4 COM_OF_LOSS_T default: offboard loss timeout (s)


@numba.njit(cache=True)
def hold_point(p_est: np.ndarray, v_est: np.ndarray, tau_s: float, out: np.ndarray) -> None:
    """Where a zero-velocity command stops (first-order velocity loop, time constant
    ``tau_s``): ``out = p̂ + v̂·τ`` (NED m)."""
    for c in range(3):
        out[c] = p_est[c] + v_est[c] * tau_s


@numba.njit(cache=True)
def hold_velocity(hold_ned_m: np.ndarray, p_est: np.ndarray, out: np.ndarray) -> None:
    """The velocity command (NED m/s) that holds at ``hold_ned_m``: P-control at
    ``KP_POS_1_S``, horizontally at most ``V_HOLD_MAX_M_S``."""
    for c in range(3):
        out[c] = KP_POS_1_S * (hold_ned_m[c] - p_est[c])
    h = math.sqrt(out[0] * out[0] + out[1] * out[1])
    if h > V_HOLD_MAX_M_S:
        out[0] *= V_HOLD_MAX_M_S / h
        out[1] *= V_HOLD_MAX_M_S / h


def warm_up() -> None:
    """Load/compile both kernels for the SITL's argument types (1-D float64 arrays)."""
    z = np.zeros(3)
    hold_point(z, z, 1.0, np.empty(3))
    hold_velocity(z, z, np.empty(3))

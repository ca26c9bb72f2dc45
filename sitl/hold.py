"""The simulated autopilot's hold model, in one place: the SITL's autopilot
(:mod:`sitl.autopilot`) and the fast path's lost-companion fault
(:mod:`traffic_algos.sim.faults`) both fly it.

Hold: the hold point is where a zero-velocity command stops (p̂ + v̂·τ); the velocity
command is P-control towards it at ``KP_POS_1_S``, horizontally capped at
``V_HOLD_MAX_M_S``.  Hold starts once no offboard setpoint came for PX4's
``COM_OF_LOSS_T`` (default ``OFFBOARD_LOSS_S``).  No imports: the numba kernels read these
at compile time, and the fast path must not pull in pymavlink.
"""
from __future__ import annotations

KP_POS_1_S = 0.5         # position-loop gain: with tau = 1 s gives damping 0.71
V_HOLD_MAX_M_S = 3.0     # speed cap while holding / landing horizontally
OFFBOARD_LOSS_S = 1.0    # PX4 COM_OF_LOSS_T default: offboard loss timeout (s)

"""MVP — the Modified Voltage Potential conflict resolution of air-traffic management
(Hoekstra et al., "Designing for safety: the free flight air traffic management concept",
2002; Eby, 1994), BlueSky's default resolver — as a controller with our signature.

Conflict detection is state based on the neighbour table (as received: delayed, noisy):
each neighbour's report is first brought forward by ``t_extrap`` along its velocity (an
ATM detector extrapolates each report from its time of applicability; our table carries
no time stamps, so the assumed report age is a parameter — the radio delay plus some of
the vehicle's response lag), then its trajectory and the agent's own are extrapolated
linearly; a neighbour is in conflict when the closest point of approach (CPA) lies inside
the protected radius ``r_pz`` and the protected zone is entered within the look-ahead
time ``t_look`` (and not yet left).  For each conflict the MVP resolution moves the agent's predicted position at
CPA straight out of the zone: Δv = −(reso_fac·r_pz − |d_cpa|)·d̂_cpa / |t_cpa|, with
BlueSky's correction when the agent is still outside the zone (so the new relative track
is tangent to it, not just touching at CPA) and its rule for (nearly) head-on geometry
(|d_cpa| → 0: the displacement is taken perpendicular to the line of sight, to the right
in NED, so both agents turn right).  The resolutions of all conflicts are summed.

As in BlueSky, detection uses the agent's current velocity (its own GPS estimate) and the
new setpoint is that velocity plus the summed resolutions.  When no conflict is left, the
agent flies v0 towards its target again ("back to the target") if that direct course is
conflict-free too, and otherwise holds its current heading at v0: BlueSky keeps a
resolution until CPA is passed with stored state, this is the stateless equivalent (the
controller stays a pure function of its inputs).  Holding the heading, not the velocity:
the velocity is the agent's own noisy estimate, and a setpoint equal to it integrates the
noise every tick, so the speed random-walked (15 % of the time above 1.5·v0 in 2D RANDOM);
the direction of the estimate carries the resolution, its magnitude is reset to v0.  The
vehicle clamps the setpoint to v_max.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba

from traffic_algos.algorithms.paramset import ParamSet, param
from traffic_algos.algorithms.registry import Algorithm
from traffic_algos.algorithms.terms import target_direction


@dataclass(frozen=True)
class MVPParams(ParamSet):
    """MVP's parameters; defaults hand-tuned on 2D RANDOM, N = 100, MFP 25 m, t_del 1 s."""

    v0_m_s: float = param(4.0, 0.1, 20.0, "m/s", evolve=False)
    r_pz_m: float = param(10.0, 3.0, 80.0, "m")       # protected radius, from r_coll up
    t_look_s: float = param(7.0, 1.0, 60.0, "s")     # look-ahead time
    reso_fac: float = param(1.5, 1.0, 3.0, "1")       # resolve to reso_fac·r_pz (margin)
    t_extrap_s: float = param(1.0, 0.0, 3.0, "s")     # assumed age of a neighbour's report


IDX_V0 = MVPParams.index("v0_m_s")
IDX_R_PZ = MVPParams.index("r_pz_m")
IDX_T_LOOK = MVPParams.index("t_look_s")
IDX_RESO = MVPParams.index("reso_fac")
IDX_T_EXTRAP = MVPParams.index("t_extrap_s")
T_CPA_MIN_S = 0.5        # |t_cpa| floor: inside the zone at CPA the push is finite
HEAD_ON_FRAC = 0.05      # |d_cpa| below this fraction of r_pz counts as head-on
V_REL_MIN2 = 1e-6        # (m/s)²: BlueSky's floor on the squared relative speed
V_HEADING_MIN_M_S = 0.1  # below this speed the velocity estimate gives no heading


@numba.njit(cache=True, error_model="numpy", inline="always")
def _mvp_push(dx, dy, dz, wx, wy, wz, r2, rr, r_pz, t_look) -> tuple:
    """One intruder at d with relative velocity w: (conflict?, the velocity change to
    subtract).  A function of scalars, so that the loop over neighbours needs no
    ``continue``: inlined per agent, a loop with one kept numba from pruning the array
    arguments' reference counts (:func:`sitl.radio.gather_neighbours`)."""
    w2 = max(wx * wx + wy * wy + wz * wz, V_REL_MIN2)
    tcpa = -(dx * wx + dy * wy + dz * wz) / w2
    cx = dx + wx * tcpa                     # intruder relative to own at CPA
    cy = dy + wy * tcpa
    cz = dz + wz * tcpa
    c2 = cx * cx + cy * cy + cz * cz
    if c2 >= r2:
        return False, 0.0, 0.0, 0.0
    half = math.sqrt((r2 - c2) / w2)        # time spent inside the zone, halved
    if tcpa + half <= 0.0 or tcpa - half >= t_look:
        return False, 0.0, 0.0, 0.0
    dist = math.sqrt(dx * dx + dy * dy + dz * dz)
    dabs = math.sqrt(c2)
    if dabs < HEAD_ON_FRAC * r_pz:         # head-on: perpendicular, both turn right
        dh = math.sqrt(dx * dx + dy * dy)
        dabs = HEAD_ON_FRAC * r_pz
        if dh > 0.0:
            cx, cy, cz = dy / dh * dabs, -dx / dh * dabs, 0.0
        else:
            cx, cy, cz = 0.0, 0.0, dabs
    t = max(abs(tcpa), T_CPA_MIN_S)
    if rr < dist and dabs < dist:          # outside the zone: tangent, not grazing
        err = math.cos(math.asin(rr / dist) - math.asin(dabs / dist))
        k = (rr / err - dabs) / (t * dabs)
    else:
        k = (rr - dabs) / (t * dabs)
    return True, k * cx, k * cy, k * cz


@numba.njit(cache=True, error_model="numpy", inline="always")
def mvp_resolution(px, py, pz, ux, uy, uz, nb_pos, nb_vel, n_nb, r_pz, t_look, reso, t_extrap):
    """Summed MVP velocity change (x, y, z) and the number of conflicts of an agent at p
    with velocity u; scalars in, scalars out (this runs for every neighbour of every agent)."""
    rr = r_pz * reso
    r2 = r_pz * r_pz
    ax = ay = az = 0.0
    nc = 0
    for j in range(n_nb):
        dx = nb_pos[j, 0] + nb_vel[j, 0] * t_extrap - px    # intruder relative to own,
        dy = nb_pos[j, 1] + nb_vel[j, 1] * t_extrap - py    # its report brought forward
        dz = nb_pos[j, 2] + nb_vel[j, 2] * t_extrap - pz
        wx = nb_vel[j, 0] - ux                  # relative velocity
        wy = nb_vel[j, 1] - uy
        wz = nb_vel[j, 2] - uz
        hit, kx, ky, kz = _mvp_push(dx, dy, dz, wx, wy, wz, r2, rr, r_pz, t_look)
        if hit:                                 # no `continue` here: see _mvp_push
            nc += 1
            ax -= kx
            ay -= ky
            az -= kz
    return ax, ay, az, nc


@numba.njit(cache=True, error_model="numpy", inline="always")
def mvp_control(prm, pos, vel, target, nb_pos, nb_vel, n_nb, out) -> None:
    """In conflict: own velocity + the summed MVP resolution.  Clear: v0 towards the target
    if that course is conflict-free too, else v0 along the current heading (the resolution
    holds until the way to the target is free, without integrating the velocity noise)."""
    v0 = prm[IDX_V0]
    r_pz, t_look, reso, t_ex = prm[IDX_R_PZ], prm[IDX_T_LOOK], prm[IDX_RESO], prm[IDX_T_EXTRAP]
    ax, ay, az, n_conf = mvp_resolution(pos[0], pos[1], pos[2], vel[0], vel[1], vel[2], nb_pos,
                                        nb_vel, n_nb, r_pz, t_look, reso, t_ex)
    _, t0, t1, t2 = target_direction(pos[0], pos[1], pos[2], target[0], target[1], target[2])
    ux, uy, uz = v0 * t0, v0 * t1, v0 * t2
    # Whether the straight course is clear matters only without a conflict; in one it
    # looks at no neighbour.  Called either way: inside an `if`, or after an early return,
    # the inlined call kept numba from pruning the neighbour arrays' reference counts.
    _, _, _, n_direct = mvp_resolution(pos[0], pos[1], pos[2], ux, uy, uz, nb_pos, nb_vel,
                                       n_nb if n_conf == 0 else 0, r_pz, t_look, reso, t_ex)
    speed = math.sqrt(vel[0] * vel[0] + vel[1] * vel[1] + vel[2] * vel[2])
    w0, w1, w2 = vel[0], vel[1], vel[2]
    if n_conf > 0:
        ox, oy, oz = w0 + ax, w1 + ay, w2 + az
    elif n_direct > 0 and speed > V_HEADING_MIN_M_S:
        k = v0 / speed
        ox, oy, oz = w0 * k, w1 * k, w2 * k
    else:                          # clear, or too slow for a heading: back to the target
        ox, oy, oz = ux, uy, uz
    out[0], out[1], out[2] = ox, oy, oz      # one write, after the branches (same reason)


MVP = Algorithm("mvp", MVPParams, mvp_control,
                "Modified Voltage Potential (air-traffic conflict resolution, BlueSky's "
                "default): state-based look-ahead detection, CPA displacement out of the "
                "protected zone, back to the target when clear")

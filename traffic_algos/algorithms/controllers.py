"""CV and FIFO controllers (paper §II-C, §II-D) behind one signature.

``controller(prm, pos, vel, target, nb_pos, nb_vel, n_nb, out)``: ``prm`` is the float
vector of :mod:`traffic_algos.algorithms.params`, ``pos``/``vel`` the agent's own GPS estimate,
``nb_pos[:n_nb]``/``nb_vel[:n_nb]`` its neighbour table (as received: delayed, noisy),
``target`` its current target; the desired velocity is written to ``out``.  The fast path
calls these from numba, companions directly; :func:`desired_velocity` is the Python entry
for any registered algorithm (:mod:`traffic_algos.registry`).
"""
from __future__ import annotations

import math

import numba
import numpy as np

from traffic_algos.algorithms.params import (
    IDX_A_PREF, IDX_ALPHA_FIFO, IDX_ALPHA_FRICT, IDX_C_FRICT, IDX_D_FRICT, IDX_GAMMA_FRICT,
    IDX_GAMMA_REP, IDX_P_BRAKE, IDX_R0, IDX_R_FIFO, IDX_TAU_FIFO, IDX_V0, IDX_V_FRICT_MAX,
    IDX_V_REF, IDX_V_REP, IDX_V_REP_MAX)
from traffic_algos.algorithms.paramset import ParamSet
from traffic_algos.algorithms.terms import braking, repulsion_friction, target_direction
from traffic_algos.algorithms.registry import algorithm_of

# "Parallel" under the model's noise.  The outer (wind-like) noise keeps every true
# velocity fluctuating by ≈ 0.45 m/s per axis around its setpoint, and a neighbour's
# broadcast carries that fluctuation: at v0 = 4 m/s one heading is uncertain by
# ≈ 0.45/4 ≈ 0.11 rad and the angle between two headings by ≈ 0.16 rad (9°).  A head-on or
# same-direction pair therefore shows sin α up to ~0.3 by noise alone, and with the old
# threshold sin α < 1e-6 some 8–12 % of noisy head-on pairs entered FIFO with impact zones
# hundreds of metres long.  25° is 2.7 standard deviations of that noise (≈ 0.7 % of noisy
# head-on pairs pass), and it caps the zone at r_zone ≤ r_fifo/sin 25° ≈ 2.4·r_fifo.  Pairs
# closer to parallel than this are left to repulsion and friction, as the paper says.
PARALLEL_DEG = 25.0
PARALLEL_SIN = math.sin(math.radians(PARALLEL_DEG))
# For the same reason a neighbour slower than the noise (the 2D velocity noise has a
# magnitude of ≈ 0.6 m/s) has no trajectory to extrapolate: its heading is noise, and as
# r_zone/|v| its impact zone would last for minutes, so every crossing agent would yield to
# a vehicle hovering or queueing anywhere near its path (a jam that spreads).  Such
# neighbours are left to repulsion too.
V_MIN_M_S = 1.0


@numba.njit(cache=True, error_model="numpy", inline="always")
def _interaction(prm, pos, vel, nb_pos, nb_vel, n_nb) -> tuple:
    """v_rep + v_frict (each capped), as (x, y, z)."""
    return repulsion_friction(pos, vel, nb_pos, nb_vel, n_nb, prm[IDX_V_REP], prm[IDX_R0],
                              prm[IDX_GAMMA_REP], prm[IDX_V_REP_MAX], prm[IDX_C_FRICT],
                              prm[IDX_R0] + prm[IDX_D_FRICT], prm[IDX_GAMMA_FRICT],
                              prm[IDX_ALPHA_FRICT], prm[IDX_V_REF], prm[IDX_V_FRICT_MAX])


@numba.njit(cache=True, error_model="numpy", inline="always")
def cv_control(prm, pos, vel, target, nb_pos, nb_vel, n_nb, out) -> None:
    """CV (eq. 7): v0 · unit(v_rep + v_frict + v0·unit(x_t − x)); zero if they cancel."""
    v0 = prm[IDX_V0]
    x, y, z = _interaction(prm, pos, vel, nb_pos, nb_vel, n_nb)
    _, t0, t1, t2 = target_direction(pos[0], pos[1], pos[2], target[0], target[1], target[2])
    x += v0 * t0
    y += v0 * t1
    z += v0 * t2
    n = math.sqrt(x * x + y * y + z * z)
    s = v0 / n if n > 0.0 else 0.0
    out[0] = x * s
    out[1] = y * s
    out[2] = z * s


@numba.njit(cache=True, error_model="numpy", inline="always")
def _pair(x0, x1, x2, v0, v1, v2, a, y0, y1, y2, u0, u1, u2) -> tuple:
    """What FIFO's tests of agent i (x, v; a = |v|²) against j (y, u) share: c = |u|²,
    b = v·u, denom = |v × u|², w = x − y and the numerators of the closest points' times
    (i reaches its closest point at s = s_num/denom, j at t = t_num/denom)."""
    c = u0 * u0 + u1 * u1 + u2 * u2
    b = v0 * u0 + v1 * u1 + v2 * u2
    denom = a * c - b * b
    w0 = x0 - y0
    w1 = x1 - y1
    w2 = x2 - y2
    dd = v0 * w0 + v1 * w1 + v2 * w2
    e = u0 * w0 + u1 * w1 + u2 * w2
    return c, denom, w0, w1, w2, b * e - c * dd, a * e - b * dd


@numba.njit(cache=True, error_model="numpy", inline="always")
def _crossing(a, c, denom) -> bool:
    """Both move (i at all, j faster than V_MIN_M_S) and not closer to parallel than
    PARALLEL_DEG."""
    return (a > 0.0) & (c >= V_MIN_M_S * V_MIN_M_S) & (denom >= PARALLEL_SIN * PARALLEL_SIN * a * c)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _zone(w0, w1, w2, v0, v1, v2, a, u0, u1, u2, c, s_num, t_num, denom, r_fifo) -> tuple:
    """(s, t, d², hi, hj): the closest points' times, their squared distance, and the
    half-widths in time of the impact zone.  Along each path the zone is r_zone =
    sqrt(r² − d²)/sin α long, sin² α = denom/(a·c), so i crosses half of it in
    hi = r_zone/|v| = sqrt((r² − d²)·c/denom) and j in hj = sqrt((r² − d²)·a/denom): one
    division and two square roots per pair."""
    inv = 1.0 / denom
    s = s_num * inv
    t = t_num * inv
    g0 = w0 + s * v0 - t * u0
    g1 = w1 + s * v1 - t * u1
    g2 = w2 + s * v2 - t * u2
    d2 = g0 * g0 + g1 * g1 + g2 * g2
    q = max(r_fifo * r_fifo - d2, 0.0) * inv
    return s, t, d2, math.sqrt(q * c), math.sqrt(q * a)


@numba.njit(cache=True, error_model="numpy", inline="always")
def _encounter(x0, x1, x2, v0, v1, v2, y0, y1, y2, u0, u1, u2, r_fifo, tau_fifo):
    """FIFO geometry of agent i (x, v) against j (y, u); see :func:`fifo_encounter`.

    Scalars only (array arguments would cost reference counting per call)."""
    nothing = (False, 0.0, 0.0, 0.0, 0.0, 0.0)
    a = v0 * v0 + v1 * v1 + v2 * v2
    c, denom, w0, w1, w2, s_num, t_num = _pair(x0, x1, x2, v0, v1, v2, a, y0, y1, y2, u0, u1, u2)
    if not _crossing(a, c, denom):
        return nothing
    s, t, d2, hi, hj = _zone(w0, w1, w2, v0, v1, v2, a, u0, u1, u2, c, s_num, t_num, denom, r_fifo)
    if d2 > r_fifo * r_fifo:
        return (False, 0.0, 0.0, 0.0, 0.0, math.sqrt(d2))
    # The pair counts while both are still before their exit (an agent inside the zone
    # keeps its claim until it leaves) and both reach the zone within τ_fifo.
    ok = not (s + hi < 0.0 or t + hj < 0.0 or s - hi > tau_fifo or t - hj > tau_fifo)
    return (ok, s - hi, s + hi, t - hj, t + hj, math.sqrt(d2))


@numba.njit(cache=True, error_model="numpy", inline="always")
def _yields_to(x0, x1, x2, v0, v1, v2, a, y0, y1, y2, u0, u1, u2, r_fifo, tau_fifo) -> bool:
    """:func:`_encounter`'s verdict for one neighbour and whether i yields to it (τ_in_i ∈
    [τ_in_j, τ_out_j]), without branching: the same operations, every test evaluated and
    joined with &.  A neighbour that fails a test gets NaN or infinite values further on,
    whose comparisons are discarded with it.  FIFO's rejections are unpredictable branches:
    evaluated branch-free the whole run is 3–4 % faster."""
    c, denom, w0, w1, w2, s_num, t_num = _pair(x0, x1, x2, v0, v1, v2, a, y0, y1, y2, u0, u1, u2)
    ok = _crossing(a, c, denom)
    s, t, d2, hi, hj = _zone(w0, w1, w2, v0, v1, v2, a, u0, u1, u2, c, s_num, t_num, denom, r_fifo)
    ok &= d2 <= r_fifo * r_fifo
    ok &= not ((s + hi < 0.0) | (t + hj < 0.0) | (s - hi > tau_fifo) | (t - hj > tau_fifo))
    return ok & (t - hj <= s - hi) & (s - hi <= t + hj)


def fifo_encounter(xi, vi, xj, vj, r_fifo: float, tau_fifo: float) -> tuple:
    """FIFO geometry of one pair: (valid, τ_in_i, τ_out_i, τ_in_j, τ_out_j, d_ij).

    Closest points of the two extrapolated lines (the intersection in 2D), reached at
    times s (by i) and t (by j); the impact zone has radius r_zone = sqrt(r_fifo² − d²)/sin α
    along each trajectory, so τ_in/out = s ∓ r_zone/|v_i| (and t ∓ r_zone/|v_j|).  Valid
    only if the lines are not parallel (angle ≥ PARALLEL_DEG), d ≤ r_fifo, neither agent
    has left the zone yet (τ_out ≥ 0) and both enter it within τ_fifo.
    """
    args = [float(x) for vec in (xi, vi, xj, vj) for x in vec]
    return _encounter(*args, float(r_fifo), float(tau_fifo))


@numba.njit(cache=True, error_model="numpy", inline="always")
def fifo_yields(prm, pos, vel, nb_pos, nb_vel, n_nb) -> bool:
    """True if some neighbour j is in the impact zone first: τ_in_i ∈ [τ_in_j, τ_out_j]
    (:func:`_encounter`'s rule, evaluated branch-free by :func:`_yields_to`)."""
    r_fifo = prm[IDX_R_FIFO]
    tau = prm[IDX_TAU_FIFO]
    a = vel[0] * vel[0] + vel[1] * vel[1] + vel[2] * vel[2]
    yields = False
    for j in range(n_nb):
        yields |= _yields_to(pos[0], pos[1], pos[2], vel[0], vel[1], vel[2], a, nb_pos[j, 0],
                             nb_pos[j, 1], nb_pos[j, 2], nb_vel[j, 0], nb_vel[j, 1],
                             nb_vel[j, 2], r_fifo, tau)
    return yields


@numba.njit(cache=True, error_model="numpy", inline="always")
def fifo_control(prm, pos, vel, target, nb_pos, nb_vel, n_nb, out) -> None:
    """FIFO (eq. 10): v_rep + v_frict + v̂_target, the braked target term scaled by α_fifo
    when yielding.  The braked term is D(|x_t − x|, a, p, v0)·unit(x_t − x) (eq. 6 as printed
    multiplies by v0 twice)."""
    x, y, z = _interaction(prm, pos, vel, nb_pos, nb_vel, n_nb)
    dist, t0, t1, t2 = target_direction(pos[0], pos[1], pos[2], target[0], target[1],
                                        target[2])
    speed = braking(dist, prm[IDX_A_PREF], prm[IDX_P_BRAKE], prm[IDX_V0])
    yields = fifo_yields(prm, pos, vel, nb_pos, nb_vel, n_nb)   # not in an `if`: numba
    speed *= prm[IDX_ALPHA_FIFO] if yields else 1.0   # then kept five reference-count pairs
    out[0] = x + speed * t0
    out[1] = y + speed * t1
    out[2] = z + speed * t2


FLOOR_GAIN_1_S = 0.5   # descent limit per metre above the 3D arena's floor


@numba.njit(cache=True, error_model="numpy", inline="always")
def floor_limit(vz, pz, floor_z_ned_m) -> float:
    """3D arenas have a floor: the vertical setpoint ``vz`` (NED) of a vehicle at ``pz``
    descends no faster than FLOOR_GAIN·(height above it) and climbs back when below."""
    lim = FLOOR_GAIN_1_S * (floor_z_ned_m - pz)
    return lim if vz > lim else vz


@numba.njit(cache=True, error_model="numpy", inline="always")
def vertical_setpoint(vz, pz, hold_alt, vz_hold, floor_z_ned_m) -> float:
    """The vertical part of a setpoint: in 2D ``vz_hold`` (the fast path's model keeps
    its altitude with 0, a real vehicle needs the companion's altitude hold), in 3D
    :func:`floor_limit`.  Scalars: the tick loop calls it per agent, and every array
    argument of an inlined function costs an atomic incref/decref pair."""
    return vz_hold if hold_alt else floor_limit(vz, pz, floor_z_ned_m)


@numba.njit(cache=True, error_model="numpy", inline="always")
def floor_guard(out, pos, floor_z_ned_m) -> None:
    """:func:`floor_limit` applied to the setpoint ``out`` in place (the array form of
    what :func:`vertical_setpoint` does in 3D)."""
    out[2] = floor_limit(out[2], pos[2], floor_z_ned_m)


@numba.njit(cache=True, error_model="numpy", inline="always")
def altitude_rule(out, pos, hold_alt, vz_hold, floor_z_ned_m) -> None:
    """:func:`vertical_setpoint` applied to the setpoint ``out`` in place."""
    out[2] = vertical_setpoint(out[2], pos[2], hold_alt, vz_hold, floor_z_ned_m)


@numba.njit(error_model="numpy", inline="always")
def agent_setpoint(ctrl, prm, pos, vel, target, nb_pos, nb_vel, n_nb, hold_alt, vz_hold,
                   floor_z_ned_m, out) -> bool:
    """One agent's control step, the same in the fast path's tick loop and in a companion:
    the controller's velocity into ``out``, then :func:`vertical_setpoint`; False (and ``out``
    as the controller left it) if the velocity is not finite.  A controller's exception
    propagates (the caller names it).  Compiled inline into the tick loop; a companion
    calls ``agent_setpoint.py_func``."""
    ctrl(prm, pos, vel, target, nb_pos, nb_vel, n_nb, out)
    if not (math.isfinite(out[0]) and math.isfinite(out[1]) and math.isfinite(out[2])):
        return False
    out[2] = vertical_setpoint(out[2], pos[2], hold_alt, vz_hold, floor_z_ned_m)
    return True


def desired_velocity(params: ParamSet, pos_ned_m: np.ndarray, vel_ned_m_s: np.ndarray,
                     target_ned_m: np.ndarray, nb_pos_ned_m: np.ndarray,
                     nb_vel_ned_m_s: np.ndarray) -> np.ndarray:
    """Python entry to the controller of any algorithm's set: the desired velocity (m/s, NED)."""
    nb_pos = np.ascontiguousarray(nb_pos_ned_m, dtype=np.float64).reshape(-1, 3)
    nb_vel = np.ascontiguousarray(nb_vel_ned_m_s, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(3)

    algorithm_of(params).controller(params.to_vector(), np.asarray(pos_ned_m, dtype=np.float64),
                                    np.asarray(vel_ned_m_s, dtype=np.float64),
                                    np.asarray(target_ned_m, dtype=np.float64),
                                    nb_pos, nb_vel, nb_pos.shape[0], out)
    return out

"""CV and FIFO controllers (paper §II-C, §II-D) behind one signature.

``controller(prm, pos, vel, target, nb_pos, nb_vel, n_nb, out)``: ``prm`` is the float
vector of :mod:`traffic_algos.params`, ``pos``/``vel`` the agent's own GPS estimate,
``nb_pos[:n_nb]``/``nb_vel[:n_nb]`` its neighbour table (as received: delayed, noisy),
``target`` its current target; the desired velocity is written to ``out``.  The fast path
calls these from numba, companions through :func:`desired_velocity`.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from traffic_algos.params import (
    IDX_A_PREF, IDX_ALPHA_FIFO, IDX_ALPHA_FRICT, IDX_C_FRICT, IDX_D_FRICT, IDX_GAMMA_FRICT,
    IDX_GAMMA_REP, IDX_P_BRAKE, IDX_R0, IDX_R_FIFO, IDX_TAU_FIFO, IDX_V0, IDX_V_FRICT_MAX,
    IDX_V_REF, IDX_V_REP, IDX_V_REP_MAX, AlgoParams)
from traffic_algos.terms import braking, friction, repulsion, target_direction

PARALLEL_SIN = 1e-6  # sin α below this counts as parallel (excluded from FIFO)


@numba.njit(cache=True)
def _interaction(prm, pos, vel, nb_pos, nb_vel, n_nb, out) -> None:
    """v_rep + v_frict (both capped) into ``out``."""
    rep = np.empty(3)
    fr = np.empty(3)
    repulsion(pos, nb_pos, n_nb, prm[IDX_V_REP], prm[IDX_R0], prm[IDX_GAMMA_REP],
              prm[IDX_V_REP_MAX], rep)
    friction(pos, vel, nb_pos, nb_vel, n_nb, prm[IDX_C_FRICT], prm[IDX_R0] + prm[IDX_D_FRICT],
             prm[IDX_GAMMA_FRICT], prm[IDX_ALPHA_FRICT], prm[IDX_V_REF], prm[IDX_V_FRICT_MAX], fr)
    for k in range(3):
        out[k] = rep[k] + fr[k]


@numba.njit(cache=True)
def cv_control(prm, pos, vel, target, nb_pos, nb_vel, n_nb, out) -> None:
    """CV (eq. 7): v0 · unit(v_rep + v_frict + v0·unit(x_t − x)); zero if they cancel."""
    v0 = prm[IDX_V0]
    _interaction(prm, pos, vel, nb_pos, nb_vel, n_nb, out)
    tdir = np.empty(3)
    target_direction(pos, target, tdir)
    for k in range(3):
        out[k] += v0 * tdir[k]
    n = math.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
    if n > 0.0:
        for k in range(3):
            out[k] *= v0 / n


@numba.njit(cache=True)
def fifo_encounter(xi, vi, xj, vj, r_fifo, tau_fifo):
    """FIFO geometry of one pair: (valid, τ_in_i, τ_out_i, τ_in_j, τ_out_j, d_ij).

    Closest points of the two extrapolated lines (the intersection in 2D), reached at
    times s (by i) and t (by j); valid only if the lines are not parallel, d ≤ r_fifo and
    both closest points lie ahead within τ_fifo.  The impact zone has radius
    r_zone = sqrt(r_fifo² − d²)/sin α along each trajectory.
    """
    a = vi[0] * vi[0] + vi[1] * vi[1] + vi[2] * vi[2]
    c = vj[0] * vj[0] + vj[1] * vj[1] + vj[2] * vj[2]
    b = vi[0] * vj[0] + vi[1] * vj[1] + vi[2] * vj[2]
    denom = a * c - b * b                     # = |v_i × v_j|²
    if a <= 0.0 or c <= 0.0 or denom < PARALLEL_SIN * PARALLEL_SIN * a * c:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    w0 = xi[0] - xj[0]
    w1 = xi[1] - xj[1]
    w2 = xi[2] - xj[2]
    dd = vi[0] * w0 + vi[1] * w1 + vi[2] * w2
    e = vj[0] * w0 + vj[1] * w1 + vj[2] * w2
    s = (b * e - c * dd) / denom
    t = (a * e - b * dd) / denom
    if s < 0.0 or t < 0.0 or s > tau_fifo or t > tau_fifo:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0
    sin_a = math.sqrt(denom / (a * c))
    g0 = w0 + s * vi[0] - t * vj[0]
    g1 = w1 + s * vi[1] - t * vj[1]
    g2 = w2 + s * vi[2] - t * vj[2]
    d = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
    if d > r_fifo:
        return False, 0.0, 0.0, 0.0, 0.0, d
    r_zone = math.sqrt(r_fifo * r_fifo - d * d) / sin_a
    hi = r_zone / math.sqrt(a)
    hj = r_zone / math.sqrt(c)
    return True, s - hi, s + hi, t - hj, t + hj, d


@numba.njit(cache=True)
def fifo_yields(prm, pos, vel, nb_pos, nb_vel, n_nb) -> bool:
    """True if some neighbour j is in the impact zone first: τ_in_i ∈ [τ_in_j, τ_out_j]."""
    for j in range(n_nb):
        ok, tin_i, tout_i, tin_j, tout_j, d = fifo_encounter(
            pos, vel, nb_pos[j], nb_vel[j], prm[IDX_R_FIFO], prm[IDX_TAU_FIFO])
        if ok and tin_j <= tin_i <= tout_j:
            return True
    return False


@numba.njit(cache=True)
def fifo_control(prm, pos, vel, target, nb_pos, nb_vel, n_nb, out) -> None:
    """FIFO (eq. 10): v_rep + v_frict + v̂_target, the braked target term scaled by α_fifo
    when yielding.  The braked term is D(|x_t − x|, a, p, v0)·unit(x_t − x) (SPEC §3)."""
    _interaction(prm, pos, vel, nb_pos, nb_vel, n_nb, out)
    tdir = np.empty(3)
    dist = target_direction(pos, target, tdir)
    speed = braking(dist, prm[IDX_A_PREF], prm[IDX_P_BRAKE], prm[IDX_V0])
    if fifo_yields(prm, pos, vel, nb_pos, nb_vel, n_nb):
        speed *= prm[IDX_ALPHA_FIFO]
    for k in range(3):
        out[k] += speed * tdir[k]


CONTROLLERS = {"cv": cv_control, "fifo": fifo_control}


def controller_for(algo: str):
    """The numba controller registered under ``algo``."""
    try:
        return CONTROLLERS[algo]
    except KeyError:
        raise ValueError(f"unknown algorithm {algo!r}; choose one of {', '.join(CONTROLLERS)}") from None


def desired_velocity(params: AlgoParams, pos_ned_m: np.ndarray, vel_ned_m_s: np.ndarray,
                     target_ned_m: np.ndarray, nb_pos_ned_m: np.ndarray,
                     nb_vel_ned_m_s: np.ndarray) -> np.ndarray:
    """Python entry to the same controller: the desired velocity (m/s, NED)."""
    nb_pos = np.ascontiguousarray(nb_pos_ned_m, dtype=np.float64).reshape(-1, 3)
    nb_vel = np.ascontiguousarray(nb_vel_ned_m_s, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(3)
    controller_for(params.algo)(params.to_vector(), np.asarray(pos_ned_m, dtype=np.float64),
                                np.asarray(vel_ned_m_s, dtype=np.float64),
                                np.asarray(target_ned_m, dtype=np.float64),
                                nb_pos, nb_vel, nb_pos.shape[0], out)
    return out

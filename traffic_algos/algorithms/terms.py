"""Interaction terms of the paper (§II-B): sigmoid S, braking curve D, repulsion,
friction, target velocity, and the magnitude cap.  Scalar numba kernels, shared by every
controller, so one implementation serves the fast path and the MAVLink companions.
"""
from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, error_model="numpy", inline="always")
def sigmoid(dx: float, r: float, gamma: float) -> float:
    """S(Δx, r, γ) (eq. 2): 1 below r−γ, a half-cosine decay to 0 at r, 0 beyond."""
    if dx >= r:
        return 0.0
    if dx <= r - gamma:
        return 1.0
    return 0.5 * (1.0 - math.cos(math.pi / gamma * (dx - r)))


@numba.njit(cache=True, error_model="numpy", inline="always")
def braking(x: float, a: float, p: float, v0: float) -> float:
    """D(x, a, p, v0): linear (x·p) near the target, constant deceleration a further out."""
    if x * p < a / p:
        return min(x * p, v0)
    return min(math.sqrt(2.0 * a * x - a * a / (p * p)), v0)


@numba.njit(cache=True, error_model="numpy", inline="always")
def cap_norm(v: np.ndarray, limit: float) -> None:
    """Eq. 4: scale v in place to magnitude ``limit`` if it is longer."""
    x, y, z = cap3(v[0], v[1], v[2], limit)
    v[0] = x
    v[1] = y
    v[2] = z


@numba.njit(cache=True, error_model="numpy", inline="always")
def cap3(x: float, y: float, z: float, limit: float) -> tuple:
    """Eq. 4 on a vector given as scalars."""
    n2 = x * x + y * y + z * z
    if n2 > limit * limit and n2 > 0.0:
        s = limit / math.sqrt(n2)
        return x * s, y * s, z * s
    return x, y, z


@numba.njit(cache=True, error_model="numpy", inline="always")
def repulsion_weight(q, dist, v_rep, r0, gamma_rep):
    """Eq. 1 for one neighbour at squared distance q (dist = sqrt(q)): the factor w of
    w·(x_i − x_j)."""
    if q <= 0.0 or q >= r0 * r0:
        return 0.0
    return v_rep * sigmoid(dist, r0, gamma_rep) / dist


@numba.njit(cache=True, error_model="numpy", inline="always")
def friction_weight(q, dist, u0, u1, u2, c_frict, r_frict, gamma_frict, alpha_frict, v_ref):
    """Eq. 3 for one neighbour at squared distance q (dist = sqrt(q)) with velocity
    difference u: the factor w of w·u."""
    if q >= r_frict * r_frict:
        return 0.0
    w = c_frict * sigmoid(dist, r_frict, gamma_frict)
    if alpha_frict != 0.0:
        w *= (math.sqrt(u0 * u0 + u1 * u1 + u2 * u2) / v_ref) ** alpha_frict
    return w


@numba.njit(cache=True, error_model="numpy")
def repulsion(pos, nb_pos, n_nb, v_rep, r0, gamma_rep, v_rep_max) -> tuple:
    """Eq. 1 + cap: v_rep·Σ S(|x_j − x_i|, r0, γ_rep)·unit(x_i − x_j), as (x, y, z)."""
    o0 = o1 = o2 = 0.0
    for j in range(n_nb):
        d0 = pos[0] - nb_pos[j, 0]
        d1 = pos[1] - nb_pos[j, 1]
        d2 = pos[2] - nb_pos[j, 2]
        q = d0 * d0 + d1 * d1 + d2 * d2
        w = repulsion_weight(q, math.sqrt(q), v_rep, r0, gamma_rep)
        if w != 0.0:
            o0 += w * d0
            o1 += w * d1
            o2 += w * d2
    return cap3(o0, o1, o2, v_rep_max)


@numba.njit(cache=True, error_model="numpy")
def friction(pos, vel, nb_pos, nb_vel, n_nb, c_frict, r_frict, gamma_frict, alpha_frict,
             v_ref, v_frict_max) -> tuple:
    """Eq. 3 + cap: C·Σ S(|x_j − x_i|, r0+d, γ_f)·(|v_j − v_i|/v_ref)^α·(v_j − v_i)."""
    o0 = o1 = o2 = 0.0
    if c_frict == 0.0:
        return o0, o1, o2
    for j in range(n_nb):
        d0 = pos[0] - nb_pos[j, 0]
        d1 = pos[1] - nb_pos[j, 1]
        d2 = pos[2] - nb_pos[j, 2]
        u0 = nb_vel[j, 0] - vel[0]
        u1 = nb_vel[j, 1] - vel[1]
        u2 = nb_vel[j, 2] - vel[2]
        q = d0 * d0 + d1 * d1 + d2 * d2
        w = friction_weight(q, math.sqrt(q), u0, u1, u2, c_frict, r_frict, gamma_frict,
                            alpha_frict, v_ref)
        if w != 0.0:
            o0 += w * u0
            o1 += w * u1
            o2 += w * u2
    return cap3(o0, o1, o2, v_frict_max)


@numba.njit(cache=True, error_model="numpy", inline="always")
def repulsion_friction(pos, vel, nb_pos, nb_vel, n_nb, v_rep, r0, gamma_rep, v_rep_max,
                       c_frict, r_frict, gamma_frict, alpha_frict, v_ref, v_frict_max) -> tuple:
    """:func:`repulsion` + :func:`friction` (each capped) in one pass over the neighbours,
    as (x, y, z): the same sums in the same order, one distance per neighbour, and
    neighbours beyond both ranges skipped at once (most of a radio neighbourhood).  The
    loop is written without ``continue``, as the other per-agent loops are
    (:func:`sitl.radio.gather_neighbours`); here numba pruned the array arguments' reference
    counts either way (tests/test_refcounts.py), so this is for uniformity, not speed."""
    r0_2 = r0 * r0
    rf_2 = r_frict * r_frict if c_frict != 0.0 else 0.0
    reach2 = max(r0_2, rf_2)
    a0 = a1 = a2 = 0.0
    b0 = b1 = b2 = 0.0
    for j in range(n_nb):
        d0 = pos[0] - nb_pos[j, 0]
        d1 = pos[1] - nb_pos[j, 1]
        d2 = pos[2] - nb_pos[j, 2]
        q = d0 * d0 + d1 * d1 + d2 * d2
        if q < reach2:                      # beyond both ranges: nothing to add
            dist = math.sqrt(q)             # once for both terms
            w = repulsion_weight(q, dist, v_rep, r0, gamma_rep)
            if w != 0.0:
                a0 += w * d0
                a1 += w * d1
                a2 += w * d2
            if q < rf_2:
                u0 = nb_vel[j, 0] - vel[0]
                u1 = nb_vel[j, 1] - vel[1]
                u2 = nb_vel[j, 2] - vel[2]
                w = friction_weight(q, dist, u0, u1, u2, c_frict, r_frict, gamma_frict,
                                    alpha_frict, v_ref)
                b0 += w * u0
                b1 += w * u1
                b2 += w * u2
    r0_, r1_, r2_ = cap3(a0, a1, a2, v_rep_max)
    f0 = f1 = f2 = 0.0
    if c_frict != 0.0:
        f0, f1, f2 = cap3(b0, b1, b2, v_frict_max)
    return r0_ + f0, r1_ + f1, r2_ + f2


@numba.njit(cache=True, error_model="numpy", inline="always")
def target_direction(px, py, pz, tx, ty, tz) -> tuple:
    """(distance, unit vector x, y, z) from p to the target t; a zero vector at the target.
    Scalars: an array argument of an inlined function costs an atomic incref/decref pair
    per call, and the controllers call this per agent and tick."""
    t0 = tx - px
    t1 = ty - py
    t2 = tz - pz
    dist = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    if dist > 0.0:
        return dist, t0 / dist, t1 / dist, t2 / dist
    return 0.0, 0.0, 0.0, 0.0

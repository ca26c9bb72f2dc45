"""Interaction terms of the paper (§II-B): sigmoid S, braking curve D, repulsion,
friction, target velocity, and the magnitude cap.  Scalar numba kernels, shared by every
controller, so one implementation serves the fast path and the MAVLink companions.
"""
from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def sigmoid(dx: float, r: float, gamma: float) -> float:
    """S(Δx, r, γ) (eq. 2): 1 below r−γ, a half-cosine decay to 0 at r, 0 beyond."""
    if dx >= r:
        return 0.0
    if dx <= r - gamma:
        return 1.0
    return 0.5 * (1.0 - math.cos(math.pi / gamma * (dx - r)))


@numba.njit(cache=True, inline="always")
def braking(x: float, a: float, p: float, v0: float) -> float:
    """D(x, a, p, v0): linear (x·p) near the target, constant deceleration a further out."""
    if x * p < a / p:
        return min(x * p, v0)
    return min(math.sqrt(2.0 * a * x - a * a / (p * p)), v0)


@numba.njit(cache=True, inline="always")
def cap_norm(v: np.ndarray, limit: float) -> None:
    """Eq. 4: scale v in place to magnitude ``limit`` if it is longer."""
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if n > limit and n > 0.0:
        s = limit / n
        v[0] *= s
        v[1] *= s
        v[2] *= s


@numba.njit(cache=True)
def repulsion(pos, nb_pos, n_nb, v_rep, r0, gamma_rep, v_rep_max, out) -> None:
    """Eq. 1 + cap: v_rep·Σ S(|x_j − x_i|, r0, γ_rep)·unit(x_i − x_j), written to ``out``."""
    out[:] = 0.0
    for j in range(n_nb):
        d0 = pos[0] - nb_pos[j, 0]
        d1 = pos[1] - nb_pos[j, 1]
        d2 = pos[2] - nb_pos[j, 2]
        dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if dist <= 0.0 or dist >= r0:
            continue
        w = v_rep * sigmoid(dist, r0, gamma_rep) / dist
        out[0] += w * d0
        out[1] += w * d1
        out[2] += w * d2
    cap_norm(out, v_rep_max)


@numba.njit(cache=True)
def friction(pos, vel, nb_pos, nb_vel, n_nb, c_frict, r_frict, gamma_frict, alpha_frict,
             v_ref, v_frict_max, out) -> None:
    """Eq. 3 + cap: C·Σ S(|x_j − x_i|, r0+d, γ_f)·(|v_j − v_i|/v_ref)^α·(v_j − v_i)."""
    out[:] = 0.0
    for j in range(n_nb):
        d0 = pos[0] - nb_pos[j, 0]
        d1 = pos[1] - nb_pos[j, 1]
        d2 = pos[2] - nb_pos[j, 2]
        dist = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if dist >= r_frict:
            continue
        s = sigmoid(dist, r_frict, gamma_frict)
        u0 = nb_vel[j, 0] - vel[0]
        u1 = nb_vel[j, 1] - vel[1]
        u2 = nb_vel[j, 2] - vel[2]
        du = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        w = c_frict * s * (du / v_ref) ** alpha_frict
        out[0] += w * u0
        out[1] += w * u1
        out[2] += w * u2
    cap_norm(out, v_frict_max)


@numba.njit(cache=True)
def target_direction(pos, target, out) -> float:
    """Unit vector from pos to target in ``out``; returns the distance (0 → out = 0)."""
    t0 = target[0] - pos[0]
    t1 = target[1] - pos[1]
    t2 = target[2] - pos[2]
    dist = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    if dist > 0.0:
        out[0] = t0 / dist
        out[1] = t1 / dist
        out[2] = t2 / dist
    else:
        out[:] = 0.0
    return dist

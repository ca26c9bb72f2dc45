"""The simulated world: multirotor vehicle model and GPS noise, vectorised over a fleet.

Robotsim order: x += v·dt; the autopilot tracks the setpoint with
v += (dt/tau)·(v_sp − v̂) capped at a_max·dt, where v̂ is the vehicle's own GPS
velocity estimate; then outer noise v += sqrt(2·sigma_outer·dt)·ξ.  The GPS error is a
damped oscillator per axis stepped every 1/f_s.  All arrays are NED, SI units.

The numba kernels (``*_inplace``) are what the fast path and the SITL server call on
their hot paths; :func:`step_vehicles` and :func:`step_gps` are pure wrappers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numba
import numpy as np

from sitl.normal import normal

GPS_LAMBDA_1_S = 0.1  # damping of the GPS noise oscillator (robotsim)


@dataclass(frozen=True)
class VehicleParams:
    """Vehicle and sensor limits: the paper's Table I plus robotsim's noise model."""

    v_max_m_s: float = 8.0
    a_max_m_s2: float = 6.0
    tau_s: float = 1.0
    dt_s: float = 0.01
    f_s_hz: float = 5.0
    sigma_gps_xy_m2_s2: float = 0.005
    sigma_gps_z_m2_s2: float = 0.0
    sigma_outer_xy_m2_s3: float = 0.2
    sigma_outer_z_m2_s3: float = 0.0

    def __post_init__(self) -> None:
        for name in ("v_max_m_s", "a_max_m_s2", "tau_s", "dt_s", "f_s_hz"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        for name in ("sigma_gps_xy_m2_s2", "sigma_gps_z_m2_s2",
                     "sigma_outer_xy_m2_s3", "sigma_outer_z_m2_s3"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be >= 0, got {value!r}")
        if self.dt_s > self.tau_s:
            raise ValueError(f"dt_s ({self.dt_s}) must not exceed tau_s ({self.tau_s})")

    def sigma_gps(self) -> np.ndarray:
        """Per-axis GPS noise strength Σ (m²/s²)."""
        g = self.sigma_gps_xy_m2_s2
        return np.array([g, g, self.sigma_gps_z_m2_s2])

    def sigma_outer(self) -> np.ndarray:
        """Per-axis outer-noise strength (m²/s³)."""
        o = self.sigma_outer_xy_m2_s3
        return np.array([o, o, self.sigma_outer_z_m2_s3])

    def gps_period_steps(self) -> int:
        """Integration steps per GPS/broadcast period (1/f_s)."""
        steps = int(round(1.0 / (self.f_s_hz * self.dt_s)))
        if steps < 1 or abs(steps * self.dt_s * self.f_s_hz - 1.0) > 1e-6:
            raise ValueError(f"1/f_s ({1.0 / self.f_s_hz} s) must be a multiple of dt_s ({self.dt_s} s)")
        return steps


@dataclass
class FleetState:
    """True state and GPS error of every vehicle; rows are vehicles, columns N, E, D."""

    pos_ned_m: np.ndarray          # (N, 3) true position
    vel_ned_m_s: np.ndarray        # (N, 3) true velocity
    gps_err_pos_m: np.ndarray = field(default=None)     # (N, 3) oscillator n
    gps_err_vel_m_s: np.ndarray = field(default=None)   # (N, 3) oscillator u

    def __post_init__(self) -> None:
        self.pos_ned_m = np.ascontiguousarray(self.pos_ned_m, dtype=np.float64)
        self.vel_ned_m_s = np.ascontiguousarray(self.vel_ned_m_s, dtype=np.float64)
        if self.pos_ned_m.ndim != 2 or self.pos_ned_m.shape[1] != 3:
            raise ValueError(f"pos_ned_m must have shape (N, 3), got {self.pos_ned_m.shape}")
        if self.vel_ned_m_s.shape != self.pos_ned_m.shape:
            raise ValueError("vel_ned_m_s must have the same shape as pos_ned_m")
        zeros = np.zeros_like(self.pos_ned_m)
        self.gps_err_pos_m = zeros.copy() if self.gps_err_pos_m is None else np.ascontiguousarray(self.gps_err_pos_m, dtype=np.float64)
        self.gps_err_vel_m_s = zeros.copy() if self.gps_err_vel_m_s is None else np.ascontiguousarray(self.gps_err_vel_m_s, dtype=np.float64)

    @property
    def n(self) -> int:
        return self.pos_ned_m.shape[0]

    def copy(self) -> "FleetState":
        return replace(self, pos_ned_m=self.pos_ned_m.copy(), vel_ned_m_s=self.vel_ned_m_s.copy(),
                       gps_err_pos_m=self.gps_err_pos_m.copy(), gps_err_vel_m_s=self.gps_err_vel_m_s.copy())

    def est_pos_ned_m(self) -> np.ndarray:
        """The vehicles' own GPS position estimates."""
        return self.pos_ned_m + self.gps_err_pos_m

    def est_vel_ned_m_s(self) -> np.ndarray:
        """The vehicles' own GPS velocity estimates."""
        return self.vel_ned_m_s + self.gps_err_vel_m_s


@numba.njit(cache=True, error_model="numpy", inline="always")
def draw_outer_kicks(kick, active, outer_std, rng) -> None:
    """One step's outer-noise velocity kicks, kick[i, c] = outer_std[c]·ξ, drawn for the
    active vehicles and noisy axes in the order (vehicle, axis) :func:`vehicle_step_inplace`
    always used.  Drawing them in a loop of their own keeps the random generator's calls
    out of the kinematics loop (its opaque calls stopped the compiler from keeping the
    fleet's state in registers)."""
    o0, o1, o2 = outer_std[0], outer_std[1], outer_std[2]
    for i in range(kick.shape[0]):
        if not active[i]:
            continue
        if o0 > 0.0:
            kick[i, 0] = o0 * rng.standard_normal()
        if o1 > 0.0:
            kick[i, 1] = o1 * rng.standard_normal()
        if o2 > 0.0:
            kick[i, 2] = o2 * rng.standard_normal()


@numba.njit(cache=True, error_model="numpy", inline="always")
def clamped_setpoint(vel_sp, i, v_max) -> tuple:
    """Vehicle i's velocity setpoint, scaled to v_max if it is longer."""
    s0, s1, s2 = vel_sp[i, 0], vel_sp[i, 1], vel_sp[i, 2]
    n2 = s0 * s0 + s1 * s1 + s2 * s2
    if n2 > v_max * v_max:
        k = v_max / np.sqrt(n2)
        return s0 * k, s1 * k, s2 * k
    return s0, s1, s2


@numba.njit(cache=True, error_model="numpy", inline="always")
def euler_step(pos, vel, gps_err_vel, i, s0, s1, s2, gain, dv_max2, dt, k0, k1, k2) -> None:
    """One Euler step of vehicle i (robotsim order) towards the clamped setpoint (s0, s1,
    s2) with outer-noise kicks (k0, k1, k2): x += v·dt, then the tracking change
    gain·(v_sp − v̂) capped at a_max·dt (``dv_max2`` = (a_max·dt)²), then the kick."""
    v0, v1, v2 = vel[i, 0], vel[i, 1], vel[i, 2]
    pos[i, 0] += v0 * dt
    pos[i, 1] += v1 * dt
    pos[i, 2] += v2 * dt
    d0 = gain * (s0 - (v0 + gps_err_vel[i, 0]))
    d1 = gain * (s1 - (v1 + gps_err_vel[i, 1]))
    d2 = gain * (s2 - (v2 + gps_err_vel[i, 2]))
    n2 = d0 * d0 + d1 * d1 + d2 * d2
    if n2 > dv_max2:
        k = np.sqrt(dv_max2 / n2)
        d0, d1, d2 = d0 * k, d1 * k, d2 * k
    vel[i, 0] = v0 + d0 + k0
    vel[i, 1] = v1 + d1 + k1
    vel[i, 2] = v2 + d2 + k2


@numba.njit(cache=True, error_model="numpy", inline="always")
def vehicle_kinematics(pos, vel, gps_err_vel, vel_sp, active, v_max, a_max, tau, dt,
                       outer_std, kick) -> None:
    """One Euler step of every active vehicle (robotsim order), in place, with the outer
    noise ``kick`` of :func:`draw_outer_kicks` (read only on axes with outer_std > 0).

    ``vel_sp`` is clamped to v_max before use; the tracking change is capped at a_max·dt.
    Inactive vehicles do not move.  Scalar code, no allocation: this is the innermost loop
    of the SITL's simulation.
    """
    dv_max2 = (a_max * dt) ** 2
    gain = dt / tau
    n0, n1, n2_ = outer_std[0] > 0.0, outer_std[1] > 0.0, outer_std[2] > 0.0
    for i in range(pos.shape[0]):
        if not active[i]:
            continue
        s0, s1, s2 = clamped_setpoint(vel_sp, i, v_max)
        euler_step(pos, vel, gps_err_vel, i, s0, s1, s2, gain, dv_max2, dt,
                   kick[i, 0] if n0 else 0.0, kick[i, 1] if n1 else 0.0,
                   kick[i, 2] if n2_ else 0.0)


@numba.njit(cache=True, error_model="numpy")
def vehicle_step_inplace(pos, vel, gps_err_vel, vel_sp, active, v_max, a_max, tau, dt,
                         outer_std, rng) -> None:
    """One Euler step of every active vehicle with fresh outer noise (``outer_std`` is
    sqrt(2·sigma_outer·dt) per axis): :func:`draw_outer_kicks` then
    :func:`vehicle_kinematics`."""
    kick = np.zeros((pos.shape[0], 3))
    draw_outer_kicks(kick, active, outer_std, rng)
    vehicle_kinematics(pos, vel, gps_err_vel, vel_sp, active, v_max, a_max, tau, dt,
                       outer_std, kick)


@numba.njit(cache=True, error_model="numpy")
def gps_step_inplace(gps_err_pos, gps_err_vel, sigma, period, rng) -> None:
    """Advance the GPS noise oscillator of every vehicle by one sensor period, in place.

    u ← u + sqrt(2λΔtΣ)ξ − kΔt·n − λΔt·u;  n ← n + u·Δt;  k = sqrt(2λΣ)/3.
    """
    lam = GPS_LAMBDA_1_S
    for k in range(3):
        if sigma[k] <= 0.0:
            continue
        kick = np.sqrt(2.0 * lam * period * sigma[k])
        spring = np.sqrt(2.0 * lam * sigma[k]) / 3.0
        for i in range(gps_err_pos.shape[0]):
            u = gps_err_vel[i, k]
            n = gps_err_pos[i, k]
            u = u + kick * rng.standard_normal() - spring * period * n - lam * period * u
            gps_err_vel[i, k] = u
            gps_err_pos[i, k] = n + u * period


# A segment of m Euler steps under one setpoint is integrated in closed form when the
# tracking change cannot reach its a_max cap: the fast path's vehicles (fleet_segment).
SEGMENT_MARGIN_SD = 10.0     # noise allowance, in standard deviations of the velocity noise
SEG_RHO, SEG_SUM, SEG_L11, SEG_L21, SEG_L22 = range(5)


def segment_coefficients(tau_s: float, dt_s: float, outer_std: np.ndarray,
                         max_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients of m Euler steps under a constant setpoint, m = 0 … max_steps.

    Per axis, with u = v̂ − v_sp (velocity error), ρ = 1 − dt/τ and kicks σ·ξ_k, m
    uncapped steps give exactly u_m = ρ^m·u_0 + U and x_m = x_0 + m·dt·(v_sp − e_v) +
    dt·Σ_{k<m} ρ^k·u_0 + X, where (U, X) is a Gaussian pair: U = σ·Σ ρ^(m−1−k)·ξ_k, X =
    σ·dt·Σ (1 − ρ^(m−1−k))/(1 − ρ)·ξ_k.  Returns ``coef[m, axis]`` = (ρ^m, Σ ρ^k, and
    the Cholesky factor L11, L21, L22 of (U, X)'s covariance) and ``margin[m]``, the
    allowance for U: SEGMENT_MARGIN_SD standard deviations of |U_m|."""
    rho = 1.0 - dt_s / tau_s
    coef = np.zeros((max_steps + 1, 3, 5))
    margin = np.zeros(max_steps + 1)
    for m in range(max_steps + 1):
        j = np.arange(m)[::-1]                       # m − 1 − k for k = 0 … m − 1
        # The same bits on every CPU: libm's pow per element (on AVX-512 numpy's array
        # power is its own vectorised code) and exactly rounded sums (math.fsum; a dot
        # product is BLAS's, whose kernel and summation order depend on the CPU).
        a = np.array([rho ** float(e) for e in j])
        b = (1.0 - a) / (1.0 - rho) * dt_s if rho < 1.0 else j * dt_s
        var_u = 0.0
        for c in range(3):
            sd = float(outer_std[c])
            sd2 = sd * sd
            vu, vx, cv = (sd2 * math.fsum(a * a), sd2 * math.fsum(b * b),
                          sd2 * math.fsum(a * b))
            l11 = math.sqrt(vu)
            l21 = cv / l11 if l11 > 0.0 else 0.0
            l22 = math.sqrt(max(vx - l21 * l21, 0.0))
            coef[m, c] = (rho ** m, math.fsum(a), l11, l21, l22)
            var_u += vu
        margin[m] = SEGMENT_MARGIN_SD * math.sqrt(var_u)
    return coef, margin


@numba.njit(cache=True, error_model="numpy", inline="always")
def _segment_axis(x, u, v_track, m, dt, k_sum, k_rho, l11, l21, l22, noisy,
                  w0, w1, w2, w3) -> tuple:
    """One axis of an uncapped segment (:func:`segment_coefficients`, this axis's row
    k_sum, k_rho, l11, l21, l22): position x, velocity error u, tracked velocity
    v_track = v_sp − e_v; two normals if the axis is noisy, from the generator state
    (w0 … w3, :func:`sitl.normal.normal`).  Returns (x, v) at the segment's end and the
    state.  Scalars only: an array argument of an inlined function costs two atomic
    reference-count updates per call, here three per vehicle and segment."""
    big_u = big_x = 0.0
    if noisy:
        z1, w0, w1, w2, w3 = normal(w0, w1, w2, w3)
        z2, w0, w1, w2, w3 = normal(w0, w1, w2, w3)
        big_u = l11 * z1
        big_x = l21 * z1 + l22 * z2
    return (x + (m * dt * v_track + dt * k_sum * u + big_x), v_track + k_rho * u + big_u,
            w0, w1, w2, w3)


@numba.njit(cache=True, error_model="numpy")
def fleet_segment(pos, vel, gps_err_vel, vel_sp, active, v_max, a_max, tau, dt, outer_std,
                  m, coef, margin, noise) -> None:
    """Advance every active vehicle by m Euler steps under its (held) setpoint, in place,
    with standard normals from the generator state ``noise`` (:mod:`sitl.normal`).

    A vehicle whose velocity error |v̂ − v_sp| is below a_max·τ by more than ``margin[m]``
    cannot reach the a_max cap within the segment (unless the wind noise alone moves its
    velocity by SEGMENT_MARGIN_SD standard deviations in m steps: probability < 1e-20),
    so its m steps are linear and are taken at once (:func:`segment_coefficients`: the
    same distribution at the segment's end, two normals per noisy axis instead of m).
    The others take the m Euler steps one by one (:func:`euler_step`, one normal per noisy
    axis and step).  Used by the fast path, whose samples are taken at segment ends."""
    dv_max2 = (a_max * dt) ** 2
    gain = dt / tau
    lim = a_max * tau - margin[m]
    n0, n1, n2_ = outer_std[0] > 0.0, outer_std[1] > 0.0, outer_std[2] > 0.0
    w0, w1, w2, w3 = noise[0], noise[1], noise[2], noise[3]    # in registers (see normal)
    for i in range(pos.shape[0]):
        if not active[i]:
            continue
        s0, s1, s2 = clamped_setpoint(vel_sp, i, v_max)
        u0 = vel[i, 0] + gps_err_vel[i, 0] - s0
        u1 = vel[i, 1] + gps_err_vel[i, 1] - s1
        u2 = vel[i, 2] + gps_err_vel[i, 2] - s2
        if lim > 0.0 and u0 * u0 + u1 * u1 + u2 * u2 < lim * lim:
            for c, u, s, noisy in ((0, u0, s0, n0), (1, u1, s1, n1), (2, u2, s2, n2_)):
                pos[i, c], vel[i, c], w0, w1, w2, w3 = _segment_axis(
                    pos[i, c], u, s - gps_err_vel[i, c], m, dt, coef[m, c, SEG_SUM],
                    coef[m, c, SEG_RHO], coef[m, c, SEG_L11], coef[m, c, SEG_L21],
                    coef[m, c, SEG_L22], noisy, w0, w1, w2, w3)
            continue
        for _ in range(m):
            k0 = k1 = k2 = 0.0
            if n0:
                k0, w0, w1, w2, w3 = normal(w0, w1, w2, w3)
                k0 *= outer_std[0]
            if n1:
                k1, w0, w1, w2, w3 = normal(w0, w1, w2, w3)
                k1 *= outer_std[1]
            if n2_:
                k2, w0, w1, w2, w3 = normal(w0, w1, w2, w3)
                k2 *= outer_std[2]
            euler_step(pos, vel, gps_err_vel, i, s0, s1, s2, gain, dv_max2, dt, k0, k1, k2)
    noise[0], noise[1], noise[2], noise[3] = w0, w1, w2, w3


def step_vehicles(state: FleetState, vel_sp_ned_m_s: np.ndarray, prm: VehicleParams,
                  rng: np.random.Generator, active: np.ndarray | None = None) -> FleetState:
    """Pure wrapper: the fleet one integration step later."""
    out = state.copy()
    sp = np.ascontiguousarray(vel_sp_ned_m_s, dtype=np.float64).reshape(out.n, 3)
    act = np.ones(out.n, dtype=np.bool_) if active is None else np.asarray(active, dtype=np.bool_)
    outer_std = np.sqrt(2.0 * prm.sigma_outer() * prm.dt_s)
    vehicle_step_inplace(out.pos_ned_m, out.vel_ned_m_s, out.gps_err_vel_m_s, sp, act,
                         prm.v_max_m_s, prm.a_max_m_s2, prm.tau_s, prm.dt_s, outer_std, rng)
    return out


def step_gps(state: FleetState, prm: VehicleParams, rng: np.random.Generator) -> FleetState:
    """Pure wrapper: the GPS error one sensor period (1/f_s) later."""
    out = state.copy()
    gps_step_inplace(out.gps_err_pos_m, out.gps_err_vel_m_s, prm.sigma_gps(), 1.0 / prm.f_s_hz, rng)
    return out

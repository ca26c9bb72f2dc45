"""The fast path's vehicles: closed-form segments of Euler steps and their normal draws.

``sitl.world.fleet_segment`` takes m Euler steps under a held setpoint at once when the
a_max cap cannot bind; these tests hold it to the step-by-step model it replaces: exactly
(to rounding) without noise, in distribution (means and covariances of position and
velocity) with it, and step by step where the cap binds.  ``sitl.normal`` is checked
against the normal distribution it claims to draw from.
"""
from __future__ import annotations

import numba
import numpy as np
import pytest
from scipy import stats

from sitl.normal import ZIG_R, normal_state, standard_normal
from sitl.world import VehicleParams, fleet_segment, segment_coefficients, vehicle_step_inplace

VP = VehicleParams()


@numba.njit(cache=True)
def _draws(state, n):
    out = np.empty(n)
    for i in range(n):
        out[i] = standard_normal(state)
    return out


def test_normal_draws_are_standard_normal_and_seeded():
    x = _draws(normal_state(np.random.default_rng(11)), 400_000)
    assert abs(x.mean()) < 5 / np.sqrt(x.size)
    assert abs(x.var() - 1.0) < 5 * np.sqrt(2 / x.size)
    assert stats.kstest(x, "norm").pvalue > 1e-3
    assert abs(stats.skew(x)) < 0.02 and abs(stats.kurtosis(x)) < 0.05
    tail = np.mean(np.abs(x) > ZIG_R)                       # the ziggurat's own tail branch
    assert tail == pytest.approx(2 * stats.norm.sf(ZIG_R), rel=0.25)
    again = _draws(normal_state(np.random.default_rng(11)), 1000)
    assert np.array_equal(again, x[:1000])
    assert not np.array_equal(_draws(normal_state(np.random.default_rng(12)), 1000), x[:1000])


def _fleet(n, err_m_s, rng):
    """n vehicles at the origin flying north at 4 m/s, setpoint off by err_m_s east."""
    pos = np.zeros((n, 3))
    vel = np.tile([4.0, 0.0, 0.0], (n, 1))
    gerr_v = rng.normal(0.0, 0.05, (n, 3))
    vsp = np.tile([4.0, err_m_s, 0.0], (n, 1))
    return pos, vel, gerr_v, vsp, np.ones(n, dtype=np.bool_)


def _segment(fleet, outer_std, m, state):
    pos, vel, gerr_v, vsp, active = (a.copy() for a in fleet)
    coef, margin = segment_coefficients(VP.tau_s, VP.dt_s, outer_std, 20)
    fleet_segment(pos, vel, gerr_v, vsp, active, VP.v_max_m_s, VP.a_max_m_s2, VP.tau_s,
                  VP.dt_s, outer_std, m, coef, margin, state)
    return pos, vel


def _euler(fleet, outer_std, m, rng):
    pos, vel, gerr_v, vsp, active = (a.copy() for a in fleet)
    for _ in range(m):
        vehicle_step_inplace(pos, vel, gerr_v, vsp, active, VP.v_max_m_s, VP.a_max_m_s2,
                             VP.tau_s, VP.dt_s, outer_std, rng)
    return pos, vel


@pytest.mark.parametrize("err_m_s", [1.5, 9.0])        # uncapped (closed form), capped (steps)
@pytest.mark.parametrize("m", [1, 7, 10, 20])
def test_without_noise_a_segment_is_its_euler_steps(err_m_s, m):
    fleet = _fleet(50, err_m_s, np.random.default_rng(1))
    quiet = np.zeros(3)
    p1, v1 = _segment(fleet, quiet, m, normal_state(np.random.default_rng(2)))
    p2, v2 = _euler(fleet, quiet, m, np.random.default_rng(3))
    assert np.allclose(p1, p2, rtol=0, atol=1e-9) and np.allclose(v1, v2, rtol=0, atol=1e-12)


@pytest.mark.parametrize("err_m_s", [1.5, 9.0])
def test_with_noise_a_segment_has_the_distribution_of_its_euler_steps(err_m_s):
    """Means, variances and the position–velocity covariance after 10 steps agree within
    5 standard errors (40 000 vehicles each way)."""
    n, m = 40_000, 10
    fleet = _fleet(n, err_m_s, np.random.default_rng(4))
    outer_std = np.sqrt(2.0 * VP.sigma_outer() * VP.dt_s)
    pa, va = _segment(fleet, outer_std, m, normal_state(np.random.default_rng(5)))
    pb, vb = _euler(fleet, outer_std, m, np.random.default_rng(6))
    for c in (0, 1):
        for a, b in ((pa[:, c], pb[:, c]), (va[:, c], vb[:, c])):
            se = np.sqrt((a.var() + b.var()) / n)
            assert abs(a.mean() - b.mean()) < 5 * se
            assert abs(a.var() / b.var() - 1.0) < 5 * np.sqrt(4 / n)
        ca, cb = np.cov(pa[:, c], va[:, c])[0, 1], np.cov(pb[:, c], vb[:, c])[0, 1]
        scale = np.sqrt(pb[:, c].var() * vb[:, c].var())
        assert abs(ca - cb) < 5 * scale * np.sqrt(2 / n)
    if err_m_s < VP.a_max_m_s2 * VP.tau_s:       # uncapped: the quiet axis is deterministic
        assert np.allclose(pa[:, 2], pb[:, 2], rtol=0, atol=1e-9)


def test_margin_keeps_capped_vehicles_stepwise():
    """The closed form is used only well inside the uncapped region: its margin is ten
    standard deviations of the segment's velocity noise."""
    outer_std = np.sqrt(2.0 * VP.sigma_outer() * VP.dt_s)
    coef, margin = segment_coefficients(VP.tau_s, VP.dt_s, outer_std, 20)
    sd_u = np.sqrt(np.sum(coef[10, :, 2] ** 2))
    assert margin[10] == pytest.approx(10 * sd_u)
    assert 0.0 < margin[10] < VP.a_max_m_s2 * VP.tau_s / 2
    assert margin[0] == 0.0 and np.all(np.diff(margin) > 0)

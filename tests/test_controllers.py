"""CV and FIFO controllers: CV speed, FIFO impact-zone geometry and who yields."""
import math

import numpy as np
import pytest

from sitl.world import VehicleParams, gps_step_inplace, vehicle_step_inplace
from traffic_algos.algorithms.controllers import (PARALLEL_DEG, desired_velocity, fifo_encounter,
                                                  floor_guard)
from traffic_algos.algorithms.params import CVParams, FIFOParams


def test_cv_keeps_preferred_speed():
    rng = np.random.default_rng(3)
    p = CVParams()
    for _ in range(200):
        nb_pos = rng.uniform(-40, 40, (5, 3))
        nb_vel = rng.uniform(-4, 4, (5, 3))
        v = desired_velocity(p, rng.uniform(-5, 5, 3), rng.uniform(-4, 4, 3),
                             rng.uniform(-100, 100, 3), nb_pos, nb_vel)
        assert np.linalg.norm(v) == pytest.approx(p.v0_m_s)


def test_cv_without_neighbours_heads_to_target():
    v = desired_velocity(CVParams(), [0, 0, -20], [0, 0, 0], [30, 40, -20], np.zeros((0, 3)), np.zeros((0, 3)))
    np.testing.assert_allclose(v, [2.4, 3.2, 0.0])


def test_fifo_target_term_is_braked():
    p = FIFOParams()
    far = desired_velocity(p, [0, 0, 0], [0, 0, 0], [100, 0, 0], np.zeros((0, 3)), np.zeros((0, 3)))
    near = desired_velocity(p, [0, 0, 0], [0, 0, 0], [2, 0, 0], np.zeros((0, 3)), np.zeros((0, 3)))
    np.testing.assert_allclose(far, [p.v0_m_s, 0, 0])
    np.testing.assert_allclose(near, [2 * p.p_brake_1_s, 0, 0])   # D = x·p below crossover


def test_crossing_2d_geometry():
    # i heads east from (-20, 0); j heads north from (0, -10): lines meet at the origin.
    ok, tin_i, tout_i, tin_j, tout_j, d = fifo_encounter(
        np.array([0.0, -20.0, 0.0]), np.array([0.0, 4.0, 0.0]),
        np.array([-10.0, 0.0, 0.0]), np.array([4.0, 0.0, 0.0]), 8.0, 30.0)
    assert ok and d == pytest.approx(0.0)
    # sin α = 1 → r_zone = 8 m → ±2 s around the arrival times 5 s and 2.5 s
    assert (tin_i, tout_i, tin_j, tout_j) == pytest.approx((3.0, 7.0, 0.5, 4.5))


def test_later_agent_yields_earlier_does_not():
    p = FIFOParams(r_fifo_m=8.0, tau_fifo_s=30.0, alpha_fifo=0.25, v_rep_m_s=0.0, c_frict=0.0)
    i_pos, i_vel = np.array([0.0, -20.0, 0.0]), np.array([0.0, 4.0, 0.0])
    j_pos, j_vel = np.array([-10.0, 0.0, 0.0]), np.array([4.0, 0.0, 0.0])
    vi = desired_velocity(p, i_pos, i_vel, [0, 100, 0], [j_pos], [j_vel])
    vj = desired_velocity(p, j_pos, j_vel, [100, 0, 0], [i_pos], [i_vel])
    assert np.linalg.norm(vi) == pytest.approx(0.25 * p.v0_m_s)   # i arrives second: yields
    assert np.linalg.norm(vj) == pytest.approx(p.v0_m_s)          # j arrives first


def test_head_on_and_parallel_are_excluded():
    x = np.array([0.0, 0.0, 0.0])
    for vj in ([-4.0, 0.0, 0.0], [4.0, 0.0, 0.0], [8.0, 0.0, 0.0]):   # head-on, parallel
        ok = fifo_encounter(x, np.array([4.0, 0.0, 0.0]), np.array([50.0, 0.0, 0.0]),
                            np.array(vj), 8.0, 30.0)[0]
        assert not ok


def test_yield_lasts_while_the_other_is_inside_the_zone():
    # j has passed the crossing point (t = −0.5 s) but is still inside the 8 m zone
    # (it leaves at t + r_zone/|v| = 1.5 s); i would enter at 1 s: i must keep yielding.
    p = FIFOParams(r_fifo_m=8.0, tau_fifo_s=30.0, alpha_fifo=0.25, v_rep_m_s=0.0, c_frict=0.0)
    i_pos, i_vel = np.array([0.0, -12.0, 0.0]), np.array([0.0, 4.0, 0.0])
    j_pos, j_vel = np.array([2.0, 0.0, 0.0]), np.array([4.0, 0.0, 0.0])
    ok, tin_i, _, tin_j, tout_j, _ = fifo_encounter(i_pos, i_vel, j_pos, j_vel, 8.0, 30.0)
    assert ok and tin_j < 0.0 < tin_i < tout_j
    vi = desired_velocity(p, i_pos, i_vel, [0, 100, 0], [j_pos], [j_vel])
    assert np.linalg.norm(vi) == pytest.approx(0.25 * p.v0_m_s)
    gone = np.array([10.0, 0.0, 0.0])                       # j has left the zone: go
    assert not fifo_encounter(i_pos, i_vel, gone, j_vel, 8.0, 30.0)[0]
    vi = desired_velocity(p, i_pos, i_vel, [0, 100, 0], [gone], [j_vel])
    assert np.linalg.norm(vi) == pytest.approx(p.v0_m_s)


def _noisy_velocities(setpoint, n: int, seed: int) -> np.ndarray:
    """Broadcast velocities (truth + GPS error) of n vehicles flying ``setpoint`` through
    the vehicle model's outer and GPS noise for 20 s."""
    veh = VehicleParams()
    rng = np.random.default_rng(seed)
    pos, vel = np.zeros((n, 3)), np.tile(np.asarray(setpoint, float), (n, 1))
    gp, gv = np.zeros((n, 3)), np.zeros((n, 3))
    sp, act = vel.copy(), np.ones(n, dtype=np.bool_)
    outer = np.sqrt(2.0 * veh.sigma_outer() * veh.dt_s)
    for k in range(2000):
        vehicle_step_inplace(pos, vel, gv, sp, act, veh.v_max_m_s, veh.a_max_m_s2, veh.tau_s,
                             veh.dt_s, outer, rng)
        if k % veh.gps_period_steps() == 0:
            gps_step_inplace(gp, gv, veh.sigma_gps(), 1.0 / veh.f_s_hz, rng)
    return vel + gv


def test_noisy_head_on_pairs_are_left_to_repulsion():
    """Head-on pairs under the model's wind and GPS noise are "parallel": fewer than 2 %
    enter FIFO (with a sin α < 1e-6 threshold 12 % did here, median zone radius 112 m)."""
    p = FIFOParams()
    vi = _noisy_velocities([4.0, 0.0, 0.0], 2000, seed=1)
    vj = _noisy_velocities([-4.0, 0.0, 0.0], 2000, seed=2)
    angle = np.degrees(np.arccos(np.sum(vi * vj, 1) / np.linalg.norm(vi, axis=1)
                                 / np.linalg.norm(vj, axis=1)))
    assert 4.0 < np.std(180.0 - angle) < 15.0        # the noise is really there
    entered = [fifo_encounter(np.zeros(3), a, np.array([40.0, 1.0, 0.0]), b,
                              p.r_fifo_m, p.tau_fifo_s)[0] for a, b in zip(vi, vj)]
    assert np.mean(entered) < 0.02


def test_neighbour_slower_than_the_noise_is_left_to_repulsion():
    # j creeps across i's path at 0.5 m/s: its heading is noise, no impact zone is built
    i_pos, i_vel = np.array([0.0, -20.0, 0.0]), np.array([0.0, 4.0, 0.0])
    for speed, expect in ((0.5, False), (2.0, True)):
        ok = fifo_encounter(i_pos, i_vel, np.array([-2.0, 0.0, 0.0]), np.array([speed, 0.0, 0.0]),
                            8.0, 30.0)[0]
        assert ok is expect, speed


def test_closest_points_beyond_horizon_are_ignored():
    ok = fifo_encounter(np.array([0.0, -200.0, 0.0]), np.array([0.0, 4.0, 0.0]),
                        np.array([-200.0, 0.0, 0.0]), np.array([4.0, 0.0, 0.0]), 8.0, 10.0)[0]
    assert not ok


@pytest.mark.parametrize("dz, inside", [(5.0, True), (12.0, False)])
def test_skew_lines_3d(dz, inside):
    # i along +y at z=0, j along +x at altitude offset dz: skew lines, distance dz.
    ok, tin_i, tout_i, tin_j, tout_j, d = fifo_encounter(
        np.array([0.0, -20.0, 0.0]), np.array([0.0, 4.0, 0.0]),
        np.array([-10.0, 0.0, dz]), np.array([4.0, 0.0, 0.0]), 8.0, 30.0)
    assert d == pytest.approx(dz)
    assert ok is inside
    if inside:
        half = math.sqrt(64.0 - dz * dz) / 4.0   # r_zone / |v|, sin α = 1
        assert (tin_i, tout_i) == pytest.approx((5.0 - half, 5.0 + half))
        assert (tin_j, tout_j) == pytest.approx((2.5 - half, 2.5 + half))


def test_oblique_crossing_zone_grows_with_small_angle():
    # 30° crossing: r_zone = r_fifo / sin 30° = 2·r_fifo
    a = math.radians(30)
    assert math.degrees(a) > PARALLEL_DEG
    ok, tin_i, tout_i, *_ = fifo_encounter(
        np.array([-40.0, 0.0, 0.0]), np.array([4.0, 0.0, 0.0]),
        np.array([-40 * math.cos(a), -40 * math.sin(a), 0.0]),
        np.array([4 * math.cos(a), 4 * math.sin(a), 0.0]), 5.0, 30.0)
    assert ok
    assert (tout_i - tin_i) * 4.0 == pytest.approx(2 * 2 * 5.0)


def test_floor_guard_limits_descent_and_lifts_from_below():
    floor = -10.0                                   # NED z of a 10 m floor
    out = np.array([1.0, 2.0, 3.0])
    floor_guard(out, np.array([0.0, 0.0, -14.0]), floor)   # 4 m above: descend ≤ 2 m/s
    np.testing.assert_allclose(out, [1.0, 2.0, 2.0])
    out = np.array([0.0, 0.0, 1.0])
    floor_guard(out, np.array([0.0, 0.0, -8.0]), floor)    # 2 m below: climb at 1 m/s
    np.testing.assert_allclose(out, [0.0, 0.0, -1.0])
    out = np.array([0.0, 0.0, -3.0])
    floor_guard(out, np.array([0.0, 0.0, -30.0]), floor)   # climbing is never limited
    np.testing.assert_allclose(out, [0.0, 0.0, -3.0])


def test_branch_free_yield_rule_is_the_encounter_rule():
    """fifo_yields evaluates the pair tests branch-free; on random neighbourhoods (head-on,
    crossing, near-parallel, slow and hovering neighbours) it decides as fifo_encounter."""
    from traffic_algos.algorithms.controllers import fifo_yields
    from traffic_algos.algorithms.params import IDX_R_FIFO, IDX_TAU_FIFO, default_params

    prm = default_params("fifo").to_vector()
    r_fifo, tau = prm[IDX_R_FIFO], prm[IDX_TAU_FIFO]
    rng = np.random.default_rng(12)
    decided = []
    for _ in range(400):
        pos, vel = rng.uniform(-60, 60, 3) * [1, 1, 0], rng.normal(0, 3, 3) * [1, 1, 0]
        k = int(rng.integers(1, 30))
        nb_pos = rng.uniform(-80, 80, (k, 3)) * [1, 1, 0]
        nb_vel = rng.normal(0, 3, (k, 3)) * [1, 1, 0] * rng.choice([0.0, 0.2, 1.0], (k, 1))
        nb_vel[: k // 4] = vel * rng.uniform(0.5, 1.5)           # parallel to i
        want = False
        for j in range(k):
            ok, tin_i, _, tin_j, tout_j, _ = fifo_encounter(pos, vel, nb_pos[j], nb_vel[j], r_fifo, tau)
            want |= bool(ok and tin_j <= tin_i <= tout_j)
        assert bool(fifo_yields(prm, pos, vel, nb_pos, nb_vel, k)) == want
        decided.append(want)
    assert 20 < sum(decided) < 380        # both outcomes are exercised

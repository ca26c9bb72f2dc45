"""Vehicle model limits and GPS noise statistics."""
import numpy as np
import pytest

from sitl.world import FleetState, VehicleParams, step_gps, step_vehicles


def quiet(**kw) -> VehicleParams:
    return VehicleParams(sigma_gps_xy_m2_s2=0.0, sigma_outer_xy_m2_s3=0.0, **kw)


def test_velocity_change_capped_by_a_max():
    prm = quiet(tau_s=0.05)   # aggressive tracking so the cap binds
    s = FleetState(np.zeros((3, 3)), np.zeros((3, 3)))
    sp = np.array([[8.0, 0, 0], [0, -6.0, 0], [0.1, 0, 0]])
    s2 = step_vehicles(s, sp, prm, np.random.default_rng(0))
    dv = np.linalg.norm(s2.vel_ned_m_s - s.vel_ned_m_s, axis=1)
    assert dv[0] == pytest.approx(prm.a_max_m_s2 * prm.dt_s)
    assert dv[1] == pytest.approx(prm.a_max_m_s2 * prm.dt_s)
    assert dv[2] == pytest.approx(0.1 * prm.dt_s / prm.tau_s)   # under the cap: tau law


def test_setpoints_clamped_to_v_max():
    prm = quiet()
    s = FleetState(np.zeros((1, 3)), np.zeros((1, 3)))
    rng = np.random.default_rng(0)
    for _ in range(3000):
        s = step_vehicles(s, np.array([[30.0, 40.0, 0.0]]), prm, rng)
    v = s.vel_ned_m_s[0]
    assert np.linalg.norm(v) == pytest.approx(prm.v_max_m_s, rel=1e-3)
    np.testing.assert_allclose(v / np.linalg.norm(v), [0.6, 0.8, 0.0], atol=1e-6)


def test_position_integrates_velocity_first():
    prm = quiet()
    s = FleetState(np.zeros((1, 3)), np.array([[1.0, 0, 0]]))
    s2 = step_vehicles(s, np.array([[1.0, 0, 0]]), prm, np.random.default_rng(0))
    assert s2.pos_ned_m[0, 0] == pytest.approx(0.01)
    assert s.pos_ned_m[0, 0] == 0.0          # pure: the input is untouched


def test_outer_noise_strength():
    prm = VehicleParams(sigma_gps_xy_m2_s2=0.0)
    s = FleetState(np.zeros((20000, 3)), np.zeros((20000, 3)))
    s2 = step_vehicles(s, np.zeros((20000, 3)), prm, np.random.default_rng(1))
    dv = s2.vel_ned_m_s
    assert dv[:, :2].std() == pytest.approx(np.sqrt(2 * 0.2 * 0.01), rel=0.03)
    assert np.all(dv[:, 2] == 0.0)


def test_gps_noise_stationary_statistics():
    prm = VehicleParams()
    n = 4000
    s = FleetState(np.zeros((n, 3)), np.zeros((n, 3)))
    rng = np.random.default_rng(7)
    pos_err, vel_err = [], []
    for k in range(1500):                     # 300 s at f_s = 5 Hz
        s = step_gps(s, prm, rng)
        if k >= 500 and k % 10 == 0:          # after ~10 relaxation times
            pos_err.append(s.gps_err_pos_m[:, :2].copy())
            vel_err.append(s.gps_err_vel_m_s[:, :2].copy())
    assert np.std(pos_err) == pytest.approx(0.69, rel=0.1)
    assert np.std(vel_err) == pytest.approx(0.07, rel=0.15)
    assert np.all(s.gps_err_pos_m[:, 2] == 0.0)


def test_same_seed_same_world():
    prm = VehicleParams()
    runs = []
    for _ in range(2):
        s = FleetState(np.zeros((5, 3)), np.zeros((5, 3)))
        rng = np.random.default_rng(42)
        for _ in range(50):
            s = step_gps(step_vehicles(s, np.ones((5, 3)), prm, rng), prm, rng)
        runs.append(s.pos_ned_m)
    np.testing.assert_array_equal(runs[0], runs[1])


@pytest.mark.parametrize("bad", [{"v_max_m_s": 0.0}, {"tau_s": -1.0}, {"dt_s": float("nan")},
                                 {"sigma_gps_xy_m2_s2": -0.1}])
def test_bad_vehicle_params_rejected(bad):
    with pytest.raises(ValueError):
        VehicleParams(**bad)

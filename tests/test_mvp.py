"""MVP, the third built-in: its geometry against the published formulas, its behaviour in
the fast path (it avoids; same seed, same result) and over MAVLink."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from traffic_algos.algorithms.controllers import desired_velocity
from traffic_algos.algorithms.mvp import MVPParams
from traffic_algos.sim.fastpath import FleetSim, SimConfig, run_sim
from traffic_algos.sim.scenarios import Scenario
from test_sitl_util import free_base

NONE = np.zeros((0, 3))


def v_des(p, pos, vel, target, nb_pos=NONE, nb_vel=NONE):
    return desired_velocity(p, pos, vel, target, np.atleast_2d(nb_pos), np.atleast_2d(nb_vel))


def test_clear_sky_flies_to_the_target_at_v0():
    p = MVPParams()
    v = v_des(p, [0, 0, -20], [1, 1, 0], [30, 40, -20])
    np.testing.assert_allclose(v, [2.4, 3.2, 0.0])
    # a neighbour far away, or whose conflict lies beyond the look-ahead, changes nothing
    far = v_des(p, [0, 0, -20], [4, 0, 0], [300, 0, -20], [[300, 0, -20]], [[-4, 0, 0]])
    np.testing.assert_allclose(far, [4, 0, 0])


def test_resolution_is_the_published_mvp_vector():
    """Own at the origin at 4 m/s north, intruder 40 m ahead and 5 m east, southbound: CPA
    in 5 s at 5 m (inside r_pz = 10); Δv moves the CPA out to reso·r_pz with BlueSky's
    tangent correction, away from the intruder (west)."""
    p = MVPParams(r_pz_m=10.0, t_look_s=7.0, reso_fac=1.5, t_extrap_s=0.0)
    v = v_des(p, [0, 0, 0], [4, 0, 0], [100, 0, 0], [[40, 5, 0]], [[-4, 0, 0]])
    rr, dabs, dist, tcpa = 15.0, 5.0, math.hypot(40, 5), 5.0
    err = math.cos(math.asin(rr / dist) - math.asin(dabs / dist))
    k = (rr / err - dabs) / (tcpa * dabs)
    np.testing.assert_allclose(v, [4.0, -k * 5.0, 0.0], rtol=1e-12)


def test_head_on_both_turn_right():
    p = MVPParams(t_extrap_s=0.0)
    a = v_des(p, [0, 0, -20], [4, 0, 0], [200, 0, -20], [[60, 0, -20]], [[-4, 0, 0]])
    b = v_des(p, [60, 0, -20], [-4, 0, 0], [-200, 0, -20], [[0, 0, -20]], [[4, 0, 0]])
    assert a[1] > 0.5 and b[1] < -0.5       # NED: northbound goes east, southbound west


def test_report_extrapolation_sees_a_stale_neighbour_where_it_is_now():
    """A crossing neighbour whose report is 2 s old: brought forward by the report age it
    meets the agent at the crossing in 3 s (conflict); taken as is it misses by 5.7 m."""
    stale = dict(nb_pos=[[12, -20, 0]], nb_vel=[[0, 4, 0]])
    base = v_des(MVPParams(t_extrap_s=0.0, r_pz_m=5.0, t_look_s=3.0), [0, 0, 0], [4, 0, 0],
                 [100, 0, 0], **stale)
    moved = v_des(MVPParams(t_extrap_s=2.0, r_pz_m=5.0, t_look_s=3.0), [0, 0, 0], [4, 0, 0],
                  [100, 0, 0], **stale)
    np.testing.assert_allclose(base, [4, 0, 0])
    assert not np.allclose(moved, [4, 0, 0])


def _cfg(params, seed=1, n=60, duration=200.0, dim=2):
    return SimConfig(scenario=Scenario(n=n, mfp_m=25.0, dim=dim), params=params,
                     duration_s=duration, seed=seed)


def test_mvp_avoids_in_the_fast_path_under_delay_and_noise():
    """Default MVP against the same fleet with avoidance all but off (smallest zone,
    shortest look-ahead): far fewer collisions over three seeds."""
    off = MVPParams(r_pz_m=3.0, t_look_s=1.0, reso_fac=1.0, t_extrap_s=0.0)
    on = [run_sim(_cfg(MVPParams(), s)).metrics.collisions for s in (1, 2, 3)]
    blind = [run_sim(_cfg(off, s)).metrics.collisions for s in (1, 2, 3)]
    assert sum(on) < 0.5 * sum(blind), (on, blind)


def test_clear_but_blocked_holds_the_heading_at_v0_not_the_noisy_velocity():
    """No conflict on the current course, one on the direct course to the target: the agent
    keeps its heading at v0.  Setting the (noisy) velocity estimate itself as the setpoint
    integrated the wind noise into the speed."""
    p = MVPParams(r_pz_m=10.0, t_look_s=20.0, reso_fac=1.5, t_extrap_s=0.0)
    # target north, a hovering neighbour 40 m north on the way; flying east at 5.5 m/s
    v = v_des(p, [0, 0, -20], [0.3, 5.5, 0], [300, 0, -20], [[40, 0, -20]], [[0, 0, 0]])
    assert np.linalg.norm(v) == pytest.approx(p.v0_m_s)
    np.testing.assert_allclose(v / np.linalg.norm(v), np.array([0.3, 5.5, 0]) / math.hypot(0.3, 5.5))


def test_mvp_speed_does_not_random_walk_in_the_fast_path():
    """Share of agent-time above 1.5·v0 (2D RANDOM, N = 60, 300 s, after a 50 s transient,
    three seeds): 15 % when the setpoint was the agent's own velocity estimate, 9 % with the
    heading held at v0 (what is left comes from the conflict branch, own velocity + Δv)."""
    shares = []
    for seed in (1, 2, 3):
        s = FleetSim(_cfg(MVPParams(), seed=seed, duration=300.0)).advance(10**9)
        speed = np.linalg.norm(s.vel_ned_m_s[s.times_s > 50.0], axis=-1)
        shares.append(float((speed > 1.5 * MVPParams().v0_m_s).mean()))
    assert np.mean(shares) < 0.12, shares


@pytest.mark.parametrize("dim", [2, 3])
def test_mvp_same_seed_same_result(dim):
    a, b = (FleetSim(_cfg(MVPParams(), n=20, dim=dim)) for _ in range(2))
    np.testing.assert_array_equal(a.advance(150).pos_ned_m, b.advance(150).pos_ned_m)


def test_mvp_flies_over_mavlink(tmp_path):
    port = free_base(3)
    p = subprocess.run([sys.executable, "-m", "uavtraffic", "run", "--algo", "mvp", "--n", "3",
                        "--mfp", "30", "--duration", "40", "--json", "--base-port", str(port),
                        "--log", str(tmp_path / "mvp.mcap")],
                       capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["algo"] == "mvp" and out["losses"]["companions"] == [] and out["v_eff"] > 1.0


def test_mvp_is_validated_like_cv_and_fifo():
    """Every case of the default profile (a small fleet) flies MVP on the fast path and is
    judged; the fleet flies and the verdicts come from the measured flights."""
    from dataclasses import replace

    from traffic_algos.experiments.evaluate import LocalEvaluator
    from traffic_algos.validation.profile import load_profile
    from traffic_algos.validation.validate import CASES, run_fast_cases, seeds_of

    prof = replace(load_profile("default"), n=10, flight_s=60.0, seeds=3, companion_lost_at_s=40.0)
    results = run_fast_cases(prof, MVPParams(), LocalEvaluator(1), seeds_of(prof))
    assert {r.spec.case for r in results} == {c[0] for c in CASES}
    for r in results:
        assert r.verdict in ("PASS", "FAIL", "INCONCLUSIVE") and len(r.flights) == 3
        assert all(f.cooperative > 0 and f.vehicle_hours > 0 for f in r.flights)
    nominal = next(r for r in results if r.spec.case == "nominal")
    assert np.mean([f.v_eff_m_s for f in nominal.flights]) > 1.0

"""Interaction terms against hand-computed values (paper eqs. 1–6)."""
import math

import numpy as np
import pytest

from traffic_algos.algorithms.terms import braking, cap_norm, friction, repulsion, sigmoid


@pytest.mark.parametrize("dx, expected", [(5.0, 1.0), (6.0, 1.0), (7.0, 0.5 * (1 + math.cos(math.pi / 4))),
                                          (8.0, 0.5), (10.0, 0.0), (12.0, 0.0)])
def test_sigmoid_values(dx, expected):
    assert sigmoid(dx, 10.0, 4.0) == pytest.approx(expected)


@pytest.mark.parametrize("x, v0, expected", [(2.0, 4.0, 1.0), (7.9, 4.0, 3.95), (20.0, 4.0, 4.0),
                                             (10.0, 10.0, math.sqrt(24.0)), (8.0, 10.0, 4.0)])
def test_braking_curve(x, v0, expected):
    # a = 2, p = 0.5: crossover a/p = 4 m/s at x = 8 m; beyond, sqrt(2ax - a²/p²)
    assert braking(x, 2.0, 0.5, v0) == pytest.approx(expected)


def test_braking_is_continuous_at_crossover():
    a, p = 3.0, 0.7
    x = a / p ** 2
    assert braking(x - 1e-9, a, p, 99.0) == pytest.approx(braking(x + 1e-9, a, p, 99.0), abs=1e-6)


def test_cap_norm_scales_long_vectors_only():
    v = np.array([3.0, 4.0, 0.0])
    cap_norm(v, 2.5)
    np.testing.assert_allclose(v, [1.5, 2.0, 0.0])
    w = np.array([0.3, 0.4, 0.0])
    cap_norm(w, 2.5)
    np.testing.assert_allclose(w, [0.3, 0.4, 0.0])


def test_repulsion_two_neighbours_and_cap():
    pos = np.zeros(3)
    nb = np.array([[5.0, 0.0, 0.0], [0.0, 8.0, 0.0], [50.0, 0.0, 0.0]])
    out = repulsion(pos, nb, 3, 2.0, 10.0, 4.0, 100.0)   # S(5)=1, S(8)=0.5, S(50)=0
    np.testing.assert_allclose(out, [-2.0, -1.0, 0.0])
    out = repulsion(pos, nb, 3, 2.0, 10.0, 4.0, 1.0)
    np.testing.assert_allclose(out, np.array([-2.0, -1.0, 0.0]) / math.sqrt(5.0))


def test_friction_aligns_with_velocity_difference():
    pos = np.zeros(3)
    vel = np.array([1.0, 0.0, 0.0])
    nb_pos = np.array([[3.0, 0.0, 0.0]])
    nb_vel = np.array([[1.0, 2.0, 0.0]])
    # range r0+d = 10, gamma 4: S(3)=1; alpha=1, v_ref=1: |dv|=2 → 0.5·1·2·(0,2,0)
    out = friction(pos, vel, nb_pos, nb_vel, 1, 0.5, 10.0, 4.0, 1.0, 1.0, 100.0)
    np.testing.assert_allclose(out, [0.0, 2.0, 0.0])
    out = friction(pos, vel, nb_pos, nb_vel, 1, 0.5, 10.0, 4.0, 0.0, 1.0, 100.0)  # viscous
    np.testing.assert_allclose(out, [0.0, 1.0, 0.0])

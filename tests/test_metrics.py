"""Metrics on hand-made trajectories with known answers."""
import numpy as np
import pytest

from logs.metrics import FITNESS_A, MetricsAccumulator, compute_metrics, effective_velocity, fitness


def _two_agents(gap_of_t, times):
    pos = np.zeros((len(times), 2, 3))
    pos[:, 1, 0] = [gap_of_t(t) for t in times]
    vel = np.zeros_like(pos)
    last = np.zeros_like(pos)
    nxt = np.zeros_like(pos)
    nxt[:, :, 0] = 100.0
    return pos, vel, last, nxt


def test_collision_risk_and_events():
    times = np.arange(0, 100, 1.0)
    # inside r_coll (gap 2 m) during t ∈ [40, 50) and [70, 75): two events, 15 samples
    gap = lambda t: 2.0 if 40 <= t < 50 or 70 <= t < 75 else 10.0
    m = compute_metrics(times, *_two_agents(gap, times), v0_m_s=4.0, mfp_m=25.0, transient_s=30.0)
    assert m.collisions == 2
    assert m.samples == 70
    assert m.collision_risk == pytest.approx(15 / 70)      # ψ = 1 for one pair of two
    assert m.min_separation == pytest.approx(2.0)


def test_pair_already_inside_when_window_opens_is_not_an_event():
    times = np.arange(0, 60, 1.0)
    gap = lambda t: 1.0 if 25 <= t < 35 else 20.0
    m = compute_metrics(times, *_two_agents(gap, times), v0_m_s=4.0, mfp_m=25.0, transient_s=30.0)
    assert m.collisions == 0
    assert m.collision_risk == pytest.approx(5 / 30)


def test_effective_velocity_sign_rule():
    last = np.array([[0.0, 0, 0]])
    nxt = np.array([[10.0, 0, 0]])
    vel = np.array([[3.0, 4.0, 0.0]])
    assert effective_velocity(np.array([[5.0, 0, 0]]), vel, last, nxt)[0] == pytest.approx(3.0)
    # overshot the target along the line: the projection counts negative
    assert effective_velocity(np.array([[12.0, 0, 0]]), vel, last, nxt)[0] == pytest.approx(-3.0)
    back = np.array([[-2.0, 0, 0]])
    assert effective_velocity(np.array([[5.0, 0, 0]]), back, last, nxt)[0] == pytest.approx(-2.0)


def test_v_eff_flux_fitness_on_straight_flight():
    times = np.arange(0, 50, 0.1)
    n = 3
    pos = np.zeros((len(times), n, 3))
    pos[:, :, 1] = [0.0, 50.0, 100.0]
    pos[:, :, 0] = 2.0 * times[:, None]
    vel = np.zeros_like(pos)
    vel[:, :, 0] = 2.0
    last = np.zeros_like(pos)
    last[:, :, 1] = pos[0, :, 1]
    nxt = last.copy()
    nxt[:, :, 0] = 1000.0
    m = compute_metrics(times, pos, vel, last, nxt, v0_m_s=4.0, mfp_m=20.0, transient_s=10.0)
    assert m.v_eff == pytest.approx(2.0)
    assert m.flux == pytest.approx(0.1)
    assert m.collisions == 0 and m.collision_risk == 0.0
    assert m.fitness == pytest.approx(0.5)
    assert m.min_separation == float("inf")          # 50 m apart: beyond the exact range
    assert m.to_dict()["min_separation"] is None     # reported as n/a
    pos[:, 1, 1] = 7.5                                 # a pair 7.5 m apart: exact
    m = compute_metrics(times, pos, vel, last, nxt, v0_m_s=4.0, mfp_m=20.0, transient_s=10.0)
    assert m.min_separation == pytest.approx(7.5)


def test_fitness_formula():
    assert fitness(0.0, 2.0, 4.0) == pytest.approx(0.5)
    assert fitness(FITNESS_A, 4.0, 4.0) == pytest.approx(0.25)
    assert fitness(0.0, -1.0, 4.0) == 0.0


def test_streaming_equals_batch():
    rng = np.random.default_rng(0)
    t_n, n = 400, 30
    times = np.arange(t_n) * 0.1
    pos = np.cumsum(rng.normal(0, 1.0, (t_n, n, 3)), axis=0) + rng.uniform(0, 30, (1, n, 3))
    vel = rng.normal(0, 1, (t_n, n, 3))
    last = np.zeros((t_n, n, 3))
    nxt = np.ones((t_n, n, 3)) * 50
    batch = compute_metrics(times, pos, vel, last, nxt, v0_m_s=4, mfp_m=10, transient_s=5)
    acc = MetricsAccumulator(n, v0_m_s=4, mfp_m=10, transient_s=5)
    for a in range(0, t_n, 37):
        sl = slice(a, a + 37)
        acc.add(times[sl], pos[sl], vel[sl], last[sl], nxt[sl])
    assert acc.result() == batch
    assert batch.collisions > 0


def test_grid_pairs_match_brute_force():
    rng = np.random.default_rng(4)
    t_n, n = 60, 200
    times = np.arange(t_n, dtype=float)
    pos = rng.uniform(0, 60, (t_n, n, 3))
    pos[..., 2] = 0
    z = np.zeros_like(pos)
    m = compute_metrics(times, pos, z, z, z + 1, v0_m_s=4, mfp_m=5, transient_s=0)
    d = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)
    iu = np.triu_indices(n, 1)
    close = (d[:, iu[0], iu[1]] < 3.0)
    assert m.collision_risk == pytest.approx(close.mean())
    assert m.min_separation == pytest.approx(d[:, iu[0], iu[1]].min())
    entered = close[0].sum() + (close[1:] & ~close[:-1]).sum()
    assert m.collisions == entered


def test_sweep_and_grid_find_the_same_close_pairs():
    """Small fleets take the sweep along x, large ones the grid: on spread, clustered and
    stacked fleets both give the same sorted keys, count and minimum distance (inf when
    no pair is within the cell), and the sweep leaves its order sorted by x."""
    from logs.metrics import SWEEP_MAX_N, close_pairs, close_pairs_sweep
    rng = np.random.default_rng(12)
    for trial in range(200):
        n = int(rng.integers(2, 260))
        pos = rng.uniform(0, float(rng.choice([4.0, 30.0, 250.0, 3000.0])), (n, 3))
        pos[:, 2] *= float(rng.choice([0.0, 0.1, 1.0]))
        if trial % 3 == 0:                                  # half the fleet in one cluster
            pos[: n // 2] = pos[0] + rng.normal(0, 1.0, (n // 2, 3))
        side = int(2 * np.sqrt(n) + 3)
        k_grid, k_sweep = np.empty(n * n, np.int64), np.empty(n * n, np.int64)
        m_g, d_g = close_pairs(pos, 3.0, 12.0, k_grid, np.empty(side * side, np.int64),
                               np.empty(n, np.int64), np.empty(n, np.int64))
        order = rng.permutation(n)
        m_s, d_s = close_pairs_sweep(pos, 3.0, 12.0, k_sweep, order)
        assert (m_s, d_s) == (m_g, d_g), trial
        assert (k_sweep[:m_s] == k_grid[:m_g]).all(), trial
        assert (np.diff(pos[order, 0]) >= 0).all() and sorted(order) == list(range(n))
    assert 100 <= SWEEP_MAX_N < 1000


def test_non_finite_positions_are_refused():
    z = np.zeros((3, 4, 3))
    bad = z.copy()
    bad[1, 2, 0] = np.nan
    acc = MetricsAccumulator(4, v0_m_s=4, mfp_m=10, transient_s=0)
    with pytest.raises(ValueError, match="finite"):
        acc.add(np.arange(3.0), bad, z, z, z + 1)
    bad[1, 2, 0] = np.inf
    from logs.metrics import separation_series
    with pytest.raises(ValueError, match="finite"):
        separation_series(bad)


@pytest.mark.parametrize("n", [60, 300])
def test_collision_series_is_brute_force_on_both_sides_of_the_sweep_bound(n):
    """The series (close pairs, entering pairs, minimum distance) of a dense random walk,
    with more close pairs than the first key buffer holds, against all pairs by numpy."""
    from logs.metrics import SWEEP_MAX_N, _collision_series
    assert 60 <= SWEEP_MAX_N < 300                     # one case on each side
    rng = np.random.default_rng(n)
    t_n = 40
    pos = np.cumsum(rng.normal(0, 0.5, (t_n, n, 3)), axis=0) + rng.uniform(0, 1.2 * np.sqrt(n), (1, n, 3))
    pos[..., 2] = 0
    close, new, dmin, _, _ = _collision_series(pos, 3.0, 12.0, np.empty(0, np.int64))
    iu = np.triu_indices(n, 1)
    d = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)[:, iu[0], iu[1]]
    near = d < 3.0
    assert close.tolist() == near.sum(axis=1).tolist() and close.max() > 4 * n + 16
    assert new.tolist() == [int(near[0].sum())] + (near[1:] & ~near[:-1]).sum(axis=1).tolist()
    want = np.where(d.min(axis=1) < 12.0, d.min(axis=1), np.inf)
    assert np.allclose(dmin, want, rtol=0, atol=1e-12)

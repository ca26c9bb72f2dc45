"""The fast path end to end: determinism, limits in flight, and the paper's headline."""
import numpy as np
import pytest
from scipy.stats import mannwhitneyu

from sitl.radio import RadioParams
from traffic_algos.algorithms.params import default_params
from traffic_algos.sim.fastpath import FleetSim, SimConfig, run_sim
from traffic_algos.sim.scenarios import SCENARIOS, Scenario


def _cfg(algo="cv", name="random", dim=2, n=12, seed=3, duration=40.0, **kw) -> SimConfig:
    mfp = 40.0 if name in ("line", "cross") else 25.0
    return SimConfig(scenario=Scenario(name, dim=dim, n=n, mfp_m=mfp), params=default_params(algo),
                     duration_s=duration, seed=seed, transient_s=10.0, **kw)


@pytest.mark.parametrize("algo", ["cv", "fifo"])
@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("dim", [2, 3])
def test_same_seed_same_result(algo, name, dim):
    a, b = (FleetSim(_cfg(algo, name, dim)) for _ in range(2))
    sa, sb = a.advance(200), b.advance(200)
    np.testing.assert_array_equal(sa.pos_ned_m, sb.pos_ned_m)
    np.testing.assert_array_equal(sa.tgt_next_ned_m, sb.tgt_next_ned_m)
    c = FleetSim(_cfg(algo, name, dim, seed=4)).advance(200)
    assert not np.array_equal(sa.pos_ned_m, c.pos_ned_m)
    if dim == 2:
        assert np.all(sa.pos_ned_m[..., 2] == sa.pos_ned_m[0, 0, 2])   # altitude held
    else:
        assert np.ptp(sa.pos_ned_m[..., 2]) > 1.0


def test_run_metrics_are_reproducible_and_chunk_independent():
    r1 = run_sim(_cfg(duration=60.0), chunk_s=7.0)
    r2 = run_sim(_cfg(duration=60.0), chunk_s=13.0)
    assert r1.metrics == r2.metrics
    assert r1.sim_s == pytest.approx(60.0)


def test_agents_reach_targets_and_respect_v_max():
    sim = FleetSim(_cfg(n=10, duration=120.0))
    s = sim.advance(600)
    assert sim.tgt_idx.min() >= 2                      # everyone reached a target
    assert np.linalg.norm(s.vel_ned_m_s, axis=-1).max() < sim.cfg.vehicle.v_max_m_s + 1.0
    # flew, not drifted: a path of v0·t at least in part (hovering in the noise covers
    # ≈ 0.45 m/s·t at most), and a net displacement that is not wind alone
    path = np.linalg.norm(np.diff(s.pos_ned_m, axis=0), axis=-1).sum(axis=0)
    assert path.min() > 0.5 * sim.cfg.params.v0_m_s * 120.0
    moved = np.linalg.norm(s.pos_ned_m - s.pos_ned_m[0], axis=-1).max(axis=0)
    assert moved.min() > 30.0


def test_radio_capacity_never_changes_the_result():
    """Growing the reception lists mid-run (dense fleet, lossy radio) must not alter a
    single packet or random draw: a run that starts tiny equals one that starts big."""
    cfg = SimConfig(scenario=Scenario(n=500, mfp_m=10.0), duration_s=2.0, seed=1,
                    radio=RadioParams(loss_ratio=0.5, t_del_s=0.0))
    big, small = FleetSim(cfg), FleetSim(cfg)
    small.ring.idx = np.zeros((small.ring.slots, 10), dtype=np.int64)
    a, b = big.advance(10), small.advance(10)
    assert small.ring.idx.shape[1] > 10
    np.testing.assert_array_equal(a.pos_ned_m, b.pos_ned_m)
    s = 9 % big.ring.slots
    n_rx = big.ring.ptr[s, -1]
    np.testing.assert_array_equal(big.ring.idx[s, :n_rx], small.ring.idx[s, :n_rx])


def test_t_del_must_be_whole_periods():
    with pytest.raises(ValueError, match="multiple of the broadcast period"):
        SimConfig(radio=RadioParams(t_del_s=0.5))


def _runs(algo: str, t_del: float, seeds) -> list:
    """Table II's conditions: N = 100, 2D RANDOM, MFP 25 m, the full 10·L/v0."""
    out = []
    for seed in seeds:
        cfg = SimConfig(scenario=Scenario(n=100, mfp_m=25.0), params=default_params(algo),
                        seed=seed, radio=RadioParams(t_del_s=t_del))
        out.append(run_sim(cfg).metrics)
    return out


def test_removing_delay_lowers_collisions_and_raises_v_eff():
    """The paper's delay study (Table II) at its conditions: taking the 1 s delay away
    raises v_eff of each algorithm and cuts collisions (pooled over CV and FIFO: the
    hand-tuned CV set collides rarely even with the delay), 10 seeds each."""
    seeds = range(1, 11)
    c1_all, c0_all = [], []
    for algo in ("cv", "fifo"):
        d1, d0 = _runs(algo, 1.0, seeds), _runs(algo, 0.0, seeds)
        c1, c0 = [m.collisions for m in d1], [m.collisions for m in d0]
        v1, v0 = [m.v_eff for m in d1], [m.v_eff for m in d0]
        assert np.mean(c0) < np.mean(c1), (algo, c1, c0)
        assert mannwhitneyu(v0, v1, alternative="greater").pvalue < 0.01, (algo, v1, v0)
        assert np.mean(v0) > 1.1 * np.mean(v1), algo
        c1_all += c1
        c0_all += c0
    assert mannwhitneyu(c1_all, c0_all, alternative="greater").pvalue < 0.05, (c1_all, c0_all)


@pytest.mark.parametrize("name", ["random", "edge"])
def test_3d_flight_stays_above_the_floor(name):
    sc = Scenario(name, dim=3, n=60, mfp_m=20.0)
    sim = FleetSim(SimConfig(scenario=sc, duration_s=200.0, seed=2))
    alt = []
    while not sim.done:
        alt.append(float((-sim.advance(100).pos_ned_m[..., 2]).min()))
    assert min(alt) > -sc.floor_z_ned_m - 1.5


def test_an_error_before_any_tick_is_not_blamed_on_a_controller():
    """A controller that raises mid-tick ends the run with a ControllerError naming the
    agent (tests/test_plugins.py); an exception from the loop before it began a tick (a
    compile error, say) is raised as itself."""
    sim = FleetSim(_cfg(n=6, duration=10.0))
    sim.advance(3)

    def broken(*args):
        raise RuntimeError("no such kernel")

    sim.loop = broken
    with pytest.raises(RuntimeError, match="no such kernel"):
        sim.advance(3)
    assert sim.failure is None and sim.tick == 3

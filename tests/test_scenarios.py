"""Scenario geometry and target rules."""
import numpy as np
import pytest

from traffic_algos.sim.scenarios import (LANE_HALF_WIDTH_M, SCENARIOS, Scenario, TargetSchedule,
                                         initial_positions)


def _inside(sc: Scenario, p: np.ndarray) -> bool:
    d = np.abs(p - sc.centre_ned_m())
    return bool(np.all(d[: sc.dim] <= sc.arena_m / 2 + 1e-9) and (sc.dim == 3 or d[2] == 0))


def test_arena_and_length():
    assert Scenario(n=100, mfp_m=25, dim=2).arena_m == pytest.approx(250.0)
    assert Scenario(n=1000, mfp_m=10, dim=3).arena_m == pytest.approx(100.0)
    assert Scenario(n=100, mfp_m=25).duration_s(4.0) == pytest.approx(625.0)


@pytest.mark.parametrize("dim", [2, 3])
def test_random_targets_fill_arena(dim):
    sc = Scenario("random", dim=dim, n=10)
    s = TargetSchedule(sc, 1)
    pts = np.array([s.first(0)] + [s.after(0) for _ in range(300)])
    assert all(_inside(sc, p) for p in pts)
    spread = pts.std(axis=0)[:dim]
    assert np.all(spread == pytest.approx(sc.arena_m / np.sqrt(12), rel=0.2))


@pytest.mark.parametrize("dim", [2, 3])
def test_line_alternates_endpoints(dim):
    sc = Scenario("line", dim=dim, n=10)
    a, b = sc.line_ends(0)
    s = TargetSchedule(sc, 3)
    seq = [s.first(4)] + [s.after(4) for _ in range(5)]
    for k in range(len(seq) - 1):
        assert {tuple(seq[k]), tuple(seq[k + 1])} == {tuple(a), tuple(b)}
    assert np.linalg.norm(b - a) == pytest.approx(sc.arena_m)


def test_cross_agents_stay_on_their_line():
    sc = Scenario("cross", n=10)
    s = TargetSchedule(sc, 0)
    for agent in range(4):
        ends = {tuple(e) for e in sc.line_ends(agent % 2)}
        seq = [s.first(agent)] + [s.after(agent) for _ in range(4)]
        assert {tuple(p) for p in seq} == ends
    a0, b0 = sc.line_ends(0)
    a1, b1 = sc.line_ends(1)
    assert abs(np.dot(b0 - a0, b1 - a1)) < 1e-9          # perpendicular, same centre
    np.testing.assert_allclose((a0 + b0) / 2, (a1 + b1) / 2)


@pytest.mark.parametrize("dim", [2, 3])
def test_star_alternates_centre_and_random(dim):
    sc = Scenario("star", dim=dim, n=10)
    s = TargetSchedule(sc, 5)
    seq = [s.first(1)] + [s.after(1) for _ in range(9)]
    is_c = [bool(np.allclose(p, sc.centre_ned_m())) for p in seq]
    assert all(is_c[k] != is_c[k + 1] for k in range(len(seq) - 1))
    assert all(_inside(sc, p) for p in seq)


@pytest.mark.parametrize("dim", [2, 3])
def test_edge_changes_edge_or_face(dim):
    sc = Scenario("edge", dim=dim, n=10)
    s = TargetSchedule(sc, 9)
    seq = [s.first(2)] + [s.after(2) for _ in range(200)]
    half = sc.arena_m / 2
    sides = []
    for p in seq:
        d = np.abs(p - sc.centre_ned_m())[:dim]
        assert np.isclose(d.max(), half) and _inside(sc, p)   # on the boundary
        sides.append(sc.side_of(p))
    assert all(sides[k] != sides[k + 1] for k in range(len(sides) - 1))
    assert set(sides) == set(range(2 * dim))


def test_schedules_are_per_agent_and_reproducible():
    sc = Scenario("random", n=6)
    full = TargetSchedule(sc, 21)
    one = TargetSchedule(sc, 21, agents=[3])
    np.testing.assert_array_equal(full.first(3), one.first(3))
    np.testing.assert_array_equal(full.after(3), one.after(3))


@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("dim", [2, 3])
def test_initial_placement(name, dim):
    sc = Scenario(name, dim=dim, n=100, mfp_m=25.0 if name not in ("line", "cross") else 55.0)
    pos = initial_positions(sc, np.random.default_rng(2))
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    assert d.min() >= 6.0
    assert all(_inside(sc, p) for p in pos)
    if name in ("line", "cross"):
        sched = TargetSchedule(sc, 0, agents=[])
        for i, p in enumerate(pos):
            axis = sched.line_of(i)
            off = np.delete(p - sc.centre_ned_m(), axis)
            assert np.linalg.norm(off) <= LANE_HALF_WIDTH_M + 1e-9


@pytest.mark.parametrize("kw", [{"name": "spiral"}, {"dim": 4}, {"n": 1}, {"n": -3}, {"mfp_m": 0.0}])
def test_bad_scenarios(kw):
    with pytest.raises(ValueError):
        Scenario(**kw)


@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("dim", [2, 3])
def test_targets_drawn_in_blocks_are_the_targets_drawn_one_by_one(name, dim):
    """The fast path draws 16 targets at a time (one uniform array in RANDOM): the same
    numbers, bit for bit, as the companions' one-at-a-time draws."""
    sc = Scenario(name=name, dim=dim, n=6, mfp_m=30.0)
    one, block = TargetSchedule(sc, 9), TargetSchedule(sc, 9)
    for i in range(sc.n):
        assert np.array_equal(one.first(i), block.first(i))
        singles = np.array([one.after(i) for _ in range(21)])
        many = np.concatenate([block.after_many(i, 16), block.after_many(i, 5)])
        assert np.array_equal(singles, many)
        assert np.array_equal(one.after(i), block.after(i))


@pytest.mark.parametrize("name", ["random", "cross", "star"])
def test_large_fleets_are_numbered_in_spatial_order(name):
    """From LOCALITY_MIN_AGENTS on, agents near in space are near in index (radio
    neighbours' rows close in memory); CROSS agents stay on their own line; it is a
    renumbering of the same placement, and smaller fleets keep theirs."""
    from traffic_algos.sim.scenarios import LOCALITY_MIN_AGENTS, spatial_order

    sc = Scenario(name, dim=2, n=LOCALITY_MIN_AGENTS, mfp_m=110.0 if name == "cross" else 25.0)
    pos = initial_positions(sc, np.random.default_rng(4))
    order = spatial_order(sc, pos)
    assert sorted(order.tolist()) == list(range(sc.n))
    small = Scenario(name, dim=2, n=200, mfp_m=25.0)
    assert spatial_order(small, initial_positions(small, np.random.default_rng(4))).tolist() == list(range(200))

    def index_gap(p):           # median |i - j| over pairs within 80 m (radio range)
        i, j = np.triu_indices(len(p), 1)
        near = np.sum((p[i, :2] - p[j, :2]) ** 2, axis=1) < 80.0 ** 2
        return float(np.median(np.abs(i[near] - j[near])))

    sub = slice(0, None, 4)     # every fourth agent: 1250² pairs, quick
    assert index_gap(pos[sub]) > sc.n / 20
    assert index_gap(pos[order][sub]) < sc.n / 50
    if name == "cross":
        sched = TargetSchedule(sc, 0, agents=[])
        placed = pos[order]
        for i in range(sc.n):   # within the lane of its own line (line 0 runs north)
            off = placed[i, 1] if sched.line_of(i) == 0 else placed[i, 0]
            assert abs(off) <= LANE_HALF_WIDTH_M + 1e-9


def _placement_oracle(sc: Scenario, rng: np.random.Generator) -> np.ndarray:
    """The placement rule in plain Python, every placed agent checked (no grid)."""
    half, centre = sc.arena_m / 2, sc.centre_ned_m()
    sched = TargetSchedule(sc, 0, agents=[])
    pos = np.empty((0, 3))
    for i in range(sc.n):
        while True:
            p = centre.copy()
            if sc.name in ("line", "cross"):
                line = sched.line_of(i)
                p[line] += -half + 2 * half * rng.uniform()
                while True:
                    off = rng.uniform(-LANE_HALF_WIDTH_M, LANE_HALF_WIDTH_M, 2)
                    off[1] = off[1] if sc.dim == 3 else 0.0
                    if off[0] ** 2 + off[1] ** 2 <= LANE_HALF_WIDTH_M ** 2:
                        break
                across = [ax for ax in range(sc.dim if sc.dim == 3 else 2) if ax != line]
                p[across] += off[: len(across)]
            else:
                p[: sc.dim] += rng.uniform(-half, half, sc.dim)
            if not len(pos) or np.min(np.sum((pos - p) ** 2, axis=1)) >= 36.0:
                pos = np.vstack([pos, p])
                break
    return pos


@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("dim", [2, 3])
def test_compiled_placement_is_the_placement_rule(name, dim):
    """The compiled placement draws and accepts exactly as the rule says (same draws in
    the same order, ≥ 6 m from every agent placed before): positions equal to 1e-9 m."""
    for n, mfp in ((60, 25.0), (150, 12.0)):
        sc = Scenario(name, dim=dim, n=n, mfp_m=mfp if name not in ("line", "cross") else 4 * mfp)
        got = initial_positions(sc, np.random.default_rng(n))
        want = _placement_oracle(sc, np.random.default_rng(n))
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def test_the_fast_path_flies_large_fleets_renumbered_and_faulty_ones_as_placed():
    """FleetSim starts a large fleet in spatial order; with faults (which name agents) the
    placement keeps its numbering."""
    from traffic_algos.sim.fastpath import FleetSim, SimConfig
    from traffic_algos.sim.faults import FleetFaults
    from traffic_algos.sim.scenarios import LOCALITY_MIN_AGENTS, spatial_order

    sc = Scenario("random", dim=2, n=LOCALITY_MIN_AGENTS, mfp_m=25.0)
    placed = initial_positions(sc, np.random.default_rng(3))
    sim = FleetSim(SimConfig(scenario=sc, seed=3, duration_s=40.0))
    assert not np.array_equal(sim.pos, placed)
    np.testing.assert_array_equal(sim.pos, placed[spatial_order(sc, placed)])
    faulty = FleetSim(SimConfig(scenario=sc, seed=3, duration_s=40.0,
                                faults=FleetFaults(non_cooperative=(7,))))
    np.testing.assert_array_equal(faulty.pos, placed)

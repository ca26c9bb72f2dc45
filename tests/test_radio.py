"""Radio model: delay, range, loss probability, neighbour timeout."""
import numpy as np
import pytest

from sitl.radio import RadioParams, RadioRing, gather_neighbours, receivers_of


def _table(ring: RadioRing, i: int, tick: int, n: int):
    prm = ring.prm
    out = [np.zeros((n, 3)) for _ in range(2)]
    m = gather_neighbours(i, tick, prm.delay_periods(), prm.timeout_periods, ring.snap,
                          ring.ptr, ring.idx, ring.valid, np.zeros(n, dtype=np.int64),
                          tick * n + i + 1, *out)
    return m, out[0][:m]


def _fly(ring: RadioRing, ticks: int, pos_of):
    rng = np.random.default_rng(0)
    for k in range(ticks):
        pos = pos_of(k)
        snap = np.zeros((pos.shape[0], 9))
        snap[:, :3] = pos
        ring.broadcast(k, snap, pos, rng)


def test_neighbour_seen_where_it_was_t_del_ago():
    prm = RadioParams(t_del_s=1.0, f_s_hz=5.0)
    ring = RadioRing(2, prm)
    pos_of = lambda k: np.array([[0.0, 0, 0], [10.0 + k, 0, 0]])   # j moves 1 m per tick
    _fly(ring, 12, pos_of)
    m, seen = _table(ring, 0, 11, 2)
    assert m == 1
    assert seen[0, 0] == pytest.approx(10.0 + 11 - 5)   # 5 ticks = 1 s earlier


def test_zero_delay_sees_current_broadcast():
    ring = RadioRing(2, RadioParams(t_del_s=0.0))
    _fly(ring, 3, lambda k: np.array([[0.0, 0, 0], [5.0 * k, 1, 0]]))
    assert _table(ring, 0, 2, 2)[1][0, 0] == pytest.approx(10.0)


def test_nobody_beyond_range_and_timeout_forgets():
    prm = RadioParams(t_del_s=0.4, r_c_m=80.0)   # 2 ticks delay, timeout 3 ticks
    # j in range until tick 4, then beyond 80 m; k always beyond range
    pos_of = lambda k: np.array([[0.0, 0, 0], [50.0 if k <= 4 else 90.0, 0, 0], [81.0, 0, 0]])
    counts = {}
    for tick in (6, 8, 9):
        ring = RadioRing(3, prm)
        _fly(ring, tick + 1, pos_of)
        counts[tick] = _table(ring, 0, tick, 3)[0]
    assert counts == {6: 1, 8: 1, 9: 0}   # delivered at 6, kept 2 periods, then dropped
    assert receivers_of(0, pos_of(10), prm, np.random.default_rng(0)).size == 0
    np.testing.assert_array_equal(receivers_of(0, pos_of(0), prm, np.random.default_rng(0)), [1])


@pytest.mark.parametrize("d", [40.0, 70.0])
def test_loss_rate_matches_formula(d):
    prm = RadioParams(t_del_s=0.0, loss_ratio=0.8, loss_distance_m=80.0, r_c_m=100.0)
    ring = RadioRing(2, prm)
    rng = np.random.default_rng(11)
    pos = np.array([[0.0, 0, 0], [d, 0, 0]])
    got = 0
    trials = 20000
    for k in range(trials):
        ring.broadcast(k, np.zeros((2, 9)), pos, rng)
        s = k % ring.slots
        got += ring.ptr[s, 1] - ring.ptr[s, 0]    # did vehicle 0 hear vehicle 1?
    p = 0.8 * d * d / 80.0 ** 2
    assert 1 - got / trials == pytest.approx(p, abs=4 * np.sqrt(p * (1 - p) / trials))
    lost = sum(receivers_of(0, pos, prm, rng).size == 0 for _ in range(trials))
    assert lost / trials == pytest.approx(p, abs=4 * np.sqrt(p * (1 - p) / trials))


def test_grid_matches_all_pairs_for_a_big_fleet():
    rng = np.random.default_rng(5)
    pos = np.zeros((600, 3))
    pos[:, :2] = rng.uniform(0, 600, (600, 2))
    ring = RadioRing(600, RadioParams(t_del_s=0.0))
    ring.broadcast(0, np.zeros((600, 9)), pos, rng)
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    for i in (0, 17, 599):
        got = sorted(ring.idx[0, ring.ptr[0, i]:ring.ptr[0, i + 1]].tolist())
        want = [j for j in np.flatnonzero(d[i] <= 80.0) if j != i]
        assert got == want


@pytest.mark.parametrize("bad", [{"t_del_s": -1.0}, {"r_c_m": 0.0}, {"loss_ratio": -0.1}])
def test_bad_radio_params(bad):
    with pytest.raises(ValueError):
        RadioParams(**bad)


@pytest.mark.parametrize("loss", [0.0, 0.3])
def test_lists_too_small_are_grown_with_the_same_result(loss):
    """A dense fleet overflows the reception lists: build_rx_lists asks for room without
    drawing a random number, and after growing gives what a big enough array gives."""
    from sitl.radio import build_rx_lists

    rng = np.random.default_rng(9)
    pos = np.zeros((500, 3))
    pos[:, :2] = rng.uniform(0, 150, (500, 2))       # ~ 400 neighbours each
    ptr = np.zeros(501, dtype=np.int64)
    big = np.zeros(500 * 499, dtype=np.int64)
    m_big = build_rx_lists(pos, 80.0, loss, 80.0, np.random.default_rng(1), ptr, big)
    want = [big[ptr[i]:ptr[i + 1]].tolist() for i in range(500)]
    small = np.zeros(64 * 500, dtype=np.int64)
    draws = np.random.default_rng(1)
    need = build_rx_lists(pos, 80.0, loss, 80.0, draws, ptr, small)
    assert need < 0 and -need >= m_big
    small = np.zeros(-need, dtype=np.int64)
    assert build_rx_lists(pos, 80.0, loss, 80.0, draws, ptr, small) == m_big   # no draw lost
    assert [small[ptr[i]:ptr[i + 1]].tolist() for i in range(500)] == want


@pytest.mark.parametrize("dim", [2, 3])
def test_small_fleets_test_every_pair_and_agree_with_the_grid(dim):
    """Up to RX_ALL_PAIRS_MAX vehicles every pair is tested; each receiver hears the same
    senders as through the grid, in ascending order."""
    from sitl.radio import RX_ALL_PAIRS_MAX, _rx_scan, build_rx_lists

    n = RX_ALL_PAIRS_MAX
    rng = np.random.default_rng(dim)
    pos = np.zeros((n, 3))
    pos[:, :dim] = rng.uniform(0, 300, (n, dim))
    ptr, idx = np.zeros(n + 1, dtype=np.int64), np.zeros(n * (n - 1) + 1, dtype=np.int64)
    gptr, gidx = ptr.copy(), idx.copy()
    m = build_rx_lists(pos, 80.0, 0.0, 80.0, rng, ptr, idx)
    assert m == _rx_scan(pos, 80.0, 0.0, 80.0, rng, gptr, gidx, True) > 0
    for i in range(n):
        mine = idx[ptr[i]:ptr[i + 1]].tolist()
        assert mine == sorted(gidx[gptr[i]:gptr[i + 1]].tolist())
        assert i not in mine


@pytest.mark.parametrize("n", [60, 450])
def test_neighbour_table_takes_each_sender_from_its_newest_delivered_packet(n):
    """Per sender heard within the timeout, the packet of the newest slot that delivered
    it (with loss, older slots fill in), for every-pair and grid lists alike."""
    prm = RadioParams(t_del_s=0.4, loss_ratio=0.6, timeout_periods=3)
    ring = RadioRing(n, prm)
    rng = np.random.default_rng(n)
    for k in range(9):
        pos = np.zeros((n, 3))
        pos[:, :2] = rng.uniform(0, 250, (n, 2))
        ring.broadcast(k, rng.normal(size=(n, 9)), pos, rng)
    tick, d, slots = 8, prm.delay_periods(), ring.slots
    stamp = np.zeros(n, dtype=np.int64)
    for i in (0, n // 2, n - 1):
        nb_pos, nb_vel = np.zeros((n, 3)), np.zeros((n, 3))
        m = gather_neighbours(i, tick, d, 3, ring.snap, ring.ptr, ring.idx, ring.valid, stamp,
                              i + 1, nb_pos, nb_vel)
        want = {}
        for age in range(3):                          # newest first: keep the first seen
            s = (tick - d - age) % slots
            for j in ring.idx[s, ring.ptr[s, i]:ring.ptr[s, i + 1]]:
                want.setdefault(int(j), tuple(ring.snap[s, j, :6]))
        got = sorted(tuple(np.r_[nb_pos[q], nb_vel[q]]) for q in range(m))
        assert m == len(want) > 0
        assert got == sorted(want.values())

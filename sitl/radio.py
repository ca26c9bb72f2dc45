"""The inter-vehicle radio model: broadcast at f_s, delay, range, loss, timeout.

A packet sent at time t by vehicle j reaches vehicle i at t + t_del if the true distance
|x_i − x_j| at send time is ≤ r_c and a loss draw with probability
p = loss_ratio·d²/loss_distance² does not drop it.  A receiver forgets a neighbour it has
not heard from for ``timeout_periods``/f_s.

Two users: the fast path keeps a ring of broadcast snapshots and per-receiver CSR lists
(:class:`RadioRing`), and the MAVLink server asks :func:`receivers_of` which vehicles a
relayed frame reaches.  Both share :func:`build_rx_lists` / :func:`loss_probability`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from logs.grid import grid_layout

SNAP_WIDTH = 9  # broadcast content: est pos (3), est vel (3), next target (3)


@dataclass(frozen=True)
class RadioParams:
    """Radio conditions; defaults are the paper's."""

    t_del_s: float = 1.0
    r_c_m: float = 80.0
    loss_ratio: float = 0.0
    loss_distance_m: float = 80.0
    f_s_hz: float = 5.0
    timeout_periods: int = 3

    def __post_init__(self) -> None:
        if not math.isfinite(self.t_del_s) or self.t_del_s < 0:
            raise ValueError(f"t_del_s must be >= 0, got {self.t_del_s!r}")
        if not math.isfinite(self.r_c_m) or self.r_c_m <= 0:
            raise ValueError(f"r_c_m must be > 0, got {self.r_c_m!r}")
        if not math.isfinite(self.loss_ratio) or self.loss_ratio < 0:
            raise ValueError(f"loss_ratio must be >= 0, got {self.loss_ratio!r}")
        if not math.isfinite(self.loss_distance_m) or self.loss_distance_m <= 0:
            raise ValueError(f"loss_distance_m must be > 0, got {self.loss_distance_m!r}")
        if not math.isfinite(self.f_s_hz) or self.f_s_hz <= 0:
            raise ValueError(f"f_s_hz must be > 0, got {self.f_s_hz!r}")
        if not isinstance(self.timeout_periods, int) or self.timeout_periods < 1:
            raise ValueError(f"timeout_periods must be >= 1, got {self.timeout_periods!r}")

    def delay_periods(self) -> int:
        """Delay in whole broadcast periods (rounded up): the fast path's quantisation."""
        return int(math.ceil(self.t_del_s * self.f_s_hz - 1e-9))

    def ring_slots(self) -> int:
        return self.delay_periods() + self.timeout_periods


@numba.njit(cache=True, error_model="numpy", inline="always")
def loss_probability(d2, loss_ratio: float, loss_distance: float):
    """p = loss_ratio·d²/loss_distance², for squared distance d2 (a float or an array)."""
    return loss_ratio * d2 / (loss_distance * loss_distance)


@numba.njit(cache=True, error_model="numpy")
def _cell_sort(pos, cell):
    """Counting-sort vehicles into an xy grid of side ≥ ``cell`` (see grid_layout)."""
    n = pos.shape[0]
    x0, y0, cell, nx, ny = grid_layout(pos, cell)
    cid = np.empty(n, dtype=np.int64)
    start = np.zeros(nx * ny + 1, dtype=np.int64)
    for i in range(n):
        c = int((pos[i, 0] - x0) / cell) * ny + int((pos[i, 1] - y0) / cell)
        cid[i] = c
        start[c + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        order[fill[cid[i]]] = i
        fill[cid[i]] += 1
    return order, start, cid, nx, ny, cell, x0, y0


RX_CELLS_PER_RANGE = 2     # grid cells per r_c: a finer grid scans less area than 3×3 r_c cells


@numba.njit(cache=True, error_model="numpy")
def _rx_scan(pos, r_c, loss_ratio, loss_distance, rng, ptr, idx, fill) -> int:
    """Pairs within r_c on an xy grid of side r_c/RX_CELLS_PER_RANGE (O(N·neighbours)):
    per receiver, the cells of the block around its own whose rectangle comes within r_c
    of it (≈ 1.7 π r_c² of area instead of the 9 r_c² of a 3×3 block of r_c cells).  With
    ``fill``, draw the losses and write the CSR lists; without, only count the in-range
    pairs."""
    n = pos.shape[0]
    order, start, cid, nx, ny, cell, x0, y0 = _cell_sort(pos, r_c / RX_CELLS_PER_RANGE)
    reach = int(math.ceil(r_c / cell))
    spos = np.empty((n, 3))                  # positions in cell order: a cell block's
    for s in range(n):                       # candidates are read in sequence (large fleets
        for k in range(3):                   # missed the cache on every candidate)
            spos[s, k] = pos[order[s], k]
    r2 = r_c * r_c
    r2_prune = r2 * (1.0 + 1e-9) + 1e-9
    m = 0
    cap = idx.shape[0] if fill else 0
    lossless = not loss_ratio > 0.0
    for i in range(n):
        if fill:
            ptr[i] = m
        cx = cid[i] // ny
        cy = cid[i] % ny
        p0, p1, p2 = pos[i, 0], pos[i, 1], pos[i, 2]
        for gx in range(max(cx - reach, 0), min(cx + reach + 1, nx)):
            lo = x0 + gx * cell                  # the cell's x-distance from the receiver
            ex = lo - p0 if p0 < lo else (p0 - lo - cell if p0 > lo + cell else 0.0)
            for gy in range(max(cy - reach, 0), min(cy + reach + 1, ny)):
                lo_y = y0 + gy * cell
                ey = lo_y - p1 if p1 < lo_y else (p1 - lo_y - cell if p1 > lo_y + cell else 0.0)
                if ex * ex + ey * ey > r2_prune:     # with a hair of slack: the cell's
                    continue                         # bounds and cid round differently
                c = gx * ny + gy
                for s in range(start[c], start[c + 1]):
                    j = order[s]
                    if j == i:
                        continue
                    d2 = 0.0
                    dd = p0 - spos[s, 0]
                    d2 += dd * dd
                    dd = p1 - spos[s, 1]
                    d2 += dd * dd
                    dd = p2 - spos[s, 2]
                    d2 += dd * dd
                    if lossless:             # no branch on the distance: many pairs of
                        if m < cap:          # a cell block are out of range, unpredictably
                            idx[m] = j
                        m += d2 <= r2
                        continue
                    if d2 > r2:
                        continue
                    if fill:
                        if rng.random() < loss_probability(d2, loss_ratio, loss_distance):
                            continue
                        idx[m] = j
                    m += 1
    if fill:
        ptr[n] = m
    return m


RX_ALL_PAIRS_MAX = 400     # up to this many every pair is tested (the ring then holds them all)


@numba.njit(cache=True, error_model="numpy")
def _rx_all_pairs(pos, r_c, loss_ratio, loss_distance, rng, ptr, idx) -> int:
    """Every pair (a small fleet): per receiver the distances to all vehicles in one
    vectorised pass over coordinate columns, then the senders within r_c written
    branch-free.  Loss draws as in :func:`_rx_scan`.  ``idx`` must hold n·(n − 1) + 1."""
    n = pos.shape[0]
    x = np.empty(n)
    y = np.empty(n)
    z = np.empty(n)
    for j in range(n):
        x[j] = pos[j, 0]
        y[j] = pos[j, 1]
        z[j] = pos[j, 2]
    d2 = np.empty(n)
    r2 = r_c * r_c
    lossless = not loss_ratio > 0.0
    m = 0
    for i in range(n):
        ptr[i] = m
        p0, p1, p2 = x[i], y[i], z[i]
        for j in range(n):
            a = p0 - x[j]
            b = p1 - y[j]
            c = p2 - z[j]
            d2[j] = a * a + b * b + c * c
        d2[i] = np.nan                       # never in range, whatever r_c
        if lossless:
            for j in range(n):
                idx[m] = j
                m += d2[j] <= r2
            continue
        for j in range(n):
            if d2[j] <= r2 and not rng.random() < loss_probability(d2[j], loss_ratio,
                                                                    loss_distance):
                idx[m] = j
                m += 1
    ptr[n] = m
    return m


@numba.njit(cache=True, error_model="numpy")
def build_rx_lists(pos, r_c, loss_ratio, loss_distance, rng, ptr, idx) -> int:
    """Fill CSR lists: ``idx[ptr[i]:ptr[i+1]]`` are the senders whose packet i receives.

    Up to RX_ALL_PAIRS_MAX vehicles every pair is tested (:func:`_rx_all_pairs`: senders
    in ascending order; ``idx`` must then hold every pair), beyond that on the grid
    (:func:`_rx_scan`: in cell order).
    Returns the number of entries, or −needed if ``idx`` was too small; then no random
    number was drawn (the lists may be partly written), so the caller grows ``idx`` and
    calls again with the same result as if it had been big enough.  Without loss there are
    no draws, so one pass fills and counts at once (a large fleet's lists used to be
    scanned twice every tick: once to count, once to fill).
    """
    n = pos.shape[0]
    if n <= RX_ALL_PAIRS_MAX:         # always every pair: the lists do not depend on idx's size
        if idx.shape[0] <= n * (n - 1):
            return -(n * (n - 1) + 1)
        return _rx_all_pairs(pos, r_c, loss_ratio, loss_distance, rng, ptr, idx)
    if n * (n - 1) > idx.shape[0]:
        if not loss_ratio > 0.0:
            m = _rx_scan(pos, r_c, loss_ratio, loss_distance, rng, ptr, idx, True)
            return m if m <= idx.shape[0] else -m
        need = _rx_scan(pos, r_c, loss_ratio, loss_distance, rng, ptr, idx, False)
        if need > idx.shape[0]:
            return -need
    return _rx_scan(pos, r_c, loss_ratio, loss_distance, rng, ptr, idx, True)


def receivers_of(sender: int, pos_true_ned_m: np.ndarray, prm: RadioParams,
                 rng: np.random.Generator) -> np.ndarray:
    """Indices of the vehicles that receive one packet sent now by ``sender``."""
    pos = np.asarray(pos_true_ned_m, dtype=np.float64)
    d2 = np.sum((pos - pos[sender]) ** 2, axis=1)
    ok = d2 <= prm.r_c_m ** 2
    ok[sender] = False
    cand = np.flatnonzero(ok)
    if prm.loss_ratio > 0 and cand.size:
        p = loss_probability(d2[cand], prm.loss_ratio, prm.loss_distance_m)
        cand = cand[rng.random(cand.size) >= p]
    return cand


class RadioRing:
    """Delay line of the fast path: the last ``ring_slots`` broadcasts and who got them.

    Slot ``tick % slots`` holds the snapshot each sender broadcast at ``tick`` and, per
    receiver, the CSR list of senders it received.  A controller at ``tick`` sees the
    newest delivered packet of each neighbour among ticks tick−D … tick−D−timeout+1.
    """

    def __init__(self, n: int, prm: RadioParams) -> None:
        self.prm = prm
        self.slots = prm.ring_slots()
        self.snap = np.zeros((self.slots, n, SNAP_WIDTH))
        self.ptr = np.zeros((self.slots, n + 1), dtype=np.int64)
        width = n * (n - 1) + 1 if n <= RX_ALL_PAIRS_MAX else 64 * n    # small: every pair
        self.idx = np.zeros((self.slots, width), dtype=np.int64)
        self.valid = np.zeros(self.slots, dtype=np.bool_)

    def grow(self, needed: int) -> None:
        """Make room for ``needed`` receptions per slot, keeping every slot's lists."""
        grown = np.zeros((self.slots, max(needed, 2 * self.idx.shape[1])), dtype=np.int64)
        grown[:, : self.idx.shape[1]] = self.idx
        self.idx = grown

    def broadcast(self, tick: int, snap: np.ndarray, pos_true: np.ndarray,
                  rng: np.random.Generator) -> None:
        """Record tick's broadcast and its receptions (Python entry; the fast path inlines it)."""
        s = tick % self.slots
        self.snap[s] = snap
        while (m := build_rx_lists(pos_true, self.prm.r_c_m, self.prm.loss_ratio,
                                   self.prm.loss_distance_m, rng, self.ptr[s], self.idx[s])) < 0:
            self.grow(-m)
        self.valid[s] = True


@numba.njit(cache=True, error_model="numpy", inline="always")
def gather_neighbours(i, tick, delay, timeout, snap, ptr, idx, valid, stamp, stamp_val,
                      nb_pos, nb_vel) -> int:
    """Receiver i's neighbour table at ``tick``: newest delivered packet per sender.

    ``stamp`` (N ints) marks senders already taken; ``stamp_val`` must be unique per call.
    Writes the senders' positions and velocities to rows of ``nb_pos``/``nb_vel`` (what
    the controllers use; the broadcast target stays in ``snap``) and returns their count.

    Inlined per agent into the tick loop, a loop here with ``break`` or ``continue`` kept
    numba from pruning the reference counts of the seven array arguments: an atomic
    incref/decref pair per array, agent and tick (12 % of a CV run).  So the loops use
    nested ``if``s (tests/test_refcounts.py checks the compiled loop).
    """
    slots = snap.shape[0]
    m = 0
    for age in range(timeout):       # no break/continue: see the note above
        t = tick - delay - age
        s = t % slots
        if t >= 0 and valid[s]:
            for q in range(ptr[s, i], ptr[s, i + 1]):
                j = idx[s, q]
                if stamp[j] != stamp_val:
                    stamp[j] = stamp_val
                    for k in range(3):
                        nb_pos[m, k] = snap[s, j, k]
                        nb_vel[m, k] = snap[s, j, 3 + k]
                    m += 1
    return m

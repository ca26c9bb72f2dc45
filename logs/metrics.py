"""The paper's metrics (its sections III and IV) from sampled fleet trajectories.

One implementation for the fast path, the MAVLink loop and MCAP logs: every path hands
over true positions/velocities and each agent's last/next target at its sample times.
Collision risk ψ (eq. 13), collision events (pairs entering r_coll between samples),
effective velocity (eq. 14 with its sign rule), flux Φ = v_eff/MFP, fitness F and the
minimum pairwise separation.  Statistics skip samples before t0 + transient.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numba
import numpy as np

from logs.grid import grid_layout

FITNESS_A = 2e-6
R_COLL_M = 3.0          # collision distance r_coll
TRANSIENT_S = 30.0      # statistics skip the first 30 s


@dataclass(frozen=True)
class Metrics:
    """Time-averaged metrics of one run (statistics window only)."""

    v_eff: float            # m/s, ⟨v_eff⟩ over agents and time
    collision_risk: float   # ⟨ψ⟩
    collisions: int         # pairs entering r_coll
    flux: float             # 1/s, v_eff / MFP
    fitness: float          # F, A = 2e-6
    min_separation: float   # m, over all sampled pairs in the window
    mfp: float              # m
    n: int
    samples: int
    window_s: float

    def to_dict(self) -> dict:
        """Plain values; an infinite minimum separation (no pair ever near) becomes None."""
        d = asdict(self)
        if not math.isfinite(d["min_separation"]):
            d["min_separation"] = None
        return d


@numba.njit(cache=True)
def close_pairs(pos, r, cell, keys, head, nxt, cid) -> tuple:
    """Pairs closer than r (keys i*N+j, i<j, written sorted into ``keys``) and the exact
    minimum pairwise distance if it is below the grid ``cell`` (≥ r), else inf.
    ``head`` (≥ (2√N+2)² ints), ``nxt`` and ``cid`` (N ints) are scratch.
    Returns (count, min_dist); count > len(keys) means keys overflowed."""
    n = pos.shape[0]
    x0, y0, cell, nx, ny = grid_layout(pos, cell)
    head[: nx * ny] = -1
    for i in range(n):
        c = int((pos[i, 0] - x0) / cell) * ny + int((pos[i, 1] - y0) / cell)
        cid[i] = c
        nxt[i] = head[c]
        head[c] = i
    m = 0
    dmin2 = np.inf
    r2 = r * r
    for i in range(n):
        cx = cid[i] // ny
        cy = cid[i] % ny
        for gx in range(max(cx - 1, 0), min(cx + 2, nx)):
            for gy in range(max(cy - 1, 0), min(cy + 2, ny)):
                j = head[gx * ny + gy]
                while j >= 0:
                    if j > i:
                        d2 = 0.0
                        for k in range(3):
                            dd = pos[i, k] - pos[j, k]
                            d2 += dd * dd
                        if d2 < dmin2:
                            dmin2 = d2
                        if d2 < r2:
                            if m < keys.shape[0]:
                                keys[m] = i * n + j
                            m += 1
                    j = nxt[j]
    cnt = min(m, keys.shape[0])
    if cnt > 1:
        keys[:cnt] = np.sort(keys[:cnt])
    if dmin2 >= cell * cell:       # pairs beyond one cell were not all examined
        return m, np.inf
    return m, math.sqrt(dmin2)


# Up to this many agents the close pairs of a sample come from a sweep along x (agents
# kept sorted by x from one sample to the next: an insertion sort of a nearly sorted
# order), beyond it from the cell grid.  With a strip of one cell's width holding
# ≈ N·cell/L agents the sweep grows as N^1.5 and the grid as N.  Per sample, on the
# trajectories of real runs (N = 100, 200 s): sweep 1.5–1.8 µs against the grid's
# 2.1–3.0 in all five scenarios; at N = 400 they are even (9.8–13.9 against 9.5–18.0), and
# a fleet packed into one lane along y makes the sweep 5× slower there.
SWEEP_MAX_N = 200


@numba.njit(cache=True)
def close_pairs_sweep(pos, r, cell, keys, order) -> tuple:
    """:func:`close_pairs` by a sweep along x: the same keys, count and minimum distance.
    ``order`` (N ints, a permutation) is re-sorted by x in place and kept for the next
    sample.  Every pair closer than the grid's cell has |Δx| below it, so the pairs the
    sweep examines include all that either result depends on."""
    n = pos.shape[0]
    _, _, cell, _, _ = grid_layout(pos, cell)      # the grid's cell: the same inf rule
    for a in range(1, n):
        i = order[a]
        x = pos[i, 0]
        b = a - 1
        while b >= 0 and pos[order[b], 0] > x:
            order[b + 1] = order[b]
            b -= 1
        order[b + 1] = i
    m = 0
    dmin2 = np.inf
    r2 = r * r
    for a in range(n):
        i = order[a]
        xi = pos[i, 0]
        for b in range(a + 1, n):
            j = order[b]
            if pos[j, 0] - xi >= cell:
                break
            d2 = 0.0
            for k in range(3):
                dd = pos[i, k] - pos[j, k]
                d2 += dd * dd
            if d2 < dmin2:
                dmin2 = d2
            if d2 < r2:
                if m < keys.shape[0]:
                    keys[m] = min(i, j) * n + max(i, j)
                m += 1
    cnt = min(m, keys.shape[0])
    if cnt > 1:
        keys[:cnt] = np.sort(keys[:cnt])
    if dmin2 >= cell * cell:
        return m, np.inf
    return m, math.sqrt(dmin2)


@numba.njit(cache=True)
def _close_pairs_of(pos, r, cell, keys, head, nxt, cid, order) -> tuple:
    """:func:`close_pairs_sweep` for small fleets, :func:`close_pairs` for large ones."""
    if pos.shape[0] <= SWEEP_MAX_N:
        return close_pairs_sweep(pos, r, cell, keys, order)
    return close_pairs(pos, r, cell, keys, head, nxt, cid)


@numba.njit(cache=True)
def _collision_series(pos_t, r_coll, cell, prev):
    """Per sample: close-pair count, pairs newly entering r_coll (vs the previous sample,
    ``prev`` = sorted keys of the sample before the first), min distance; the keys of the
    last sample; and the entering pairs as rows (sample index, key)."""
    t_n = pos_t.shape[0]
    n = pos_t.shape[1]
    close = np.zeros(t_n, dtype=np.int64)
    new = np.zeros(t_n, dtype=np.int64)
    dmin = np.full(t_n, np.inf)
    side = int(2.0 * np.sqrt(n) + 3.0)
    head = np.empty(side * side, dtype=np.int64)
    nxt = np.empty(n, dtype=np.int64)
    cid = np.empty(n, dtype=np.int64)
    keys = np.empty(4 * n + 16, dtype=np.int64)
    ev = np.empty((16, 2), dtype=np.int64)
    n_ev = 0
    order = np.argsort(pos_t[0, :, 0]) if t_n > 0 else np.arange(n)
    for t in range(t_n):
        m, dm = _close_pairs_of(pos_t[t], r_coll, cell, keys, head, nxt, cid, order)
        while m > keys.shape[0]:
            keys = np.empty(2 * m, dtype=np.int64)
            m, dm = _close_pairs_of(pos_t[t], r_coll, cell, keys, head, nxt, cid, order)
        close[t] = m
        dmin[t] = dm
        hits = 0
        for q in range(m):
            loc = np.searchsorted(prev, keys[q]) if prev.shape[0] > 0 else 0
            if loc < prev.shape[0] and prev[loc] == keys[q]:
                hits += 1
            else:                                  # a pair entering r_coll: an event
                if n_ev == ev.shape[0]:
                    grown = np.empty((2 * n_ev + 16, 2), dtype=np.int64)
                    grown[:n_ev] = ev[:n_ev]
                    ev = grown
                ev[n_ev, 0] = t
                ev[n_ev, 1] = keys[q]
                n_ev += 1
        new[t] = m - hits
        if m > 0 or prev.shape[0] > 0:
            prev = keys[:m].copy()
    return close, new, dmin, prev, ev[:n_ev]


def _finite(pos: np.ndarray) -> np.ndarray:
    """``pos`` if every coordinate is finite; the pair searches cannot place NaN or inf
    (the grid would index outside its cells, the sweep could not keep its order)."""
    if not np.isfinite(pos).all():
        raise ValueError("positions must be finite (NaN or inf in the samples)")
    return pos


def separation_series(pos_ned_m: np.ndarray, r_coll_m: float = R_COLL_M) -> tuple[np.ndarray, np.ndarray]:
    """Per sample of (T, N, 3) positions: ψ(t) (eq. 13) and the minimum separation
    (NaN where no pair is within max(4·r_coll, 10 m))."""
    pos = _finite(np.ascontiguousarray(pos_ned_m, dtype=np.float64))
    n = pos.shape[1]
    close, _, dmin, _, _ = _collision_series(pos, r_coll_m, max(4.0 * r_coll_m, 10.0),
                                             np.empty(0, dtype=np.int64))
    return close / max(n * (n - 1) / 2.0, 1.0), np.where(np.isfinite(dmin), dmin, np.nan)


@numba.njit(cache=True)
def _veff_kernel(pos, vel, last, nxt, out) -> None:
    """Eq. 14 for every (sample, agent) of (T, N, 3) arrays into out (T, N)."""
    for t in range(pos.shape[0]):
        for i in range(pos.shape[1]):
            a0 = nxt[t, i, 0] - last[t, i, 0]
            a1 = nxt[t, i, 1] - last[t, i, 1]
            a2 = nxt[t, i, 2] - last[t, i, 2]
            norm = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
            if norm == 0.0:
                out[t, i] = 0.0
                continue
            proj = (vel[t, i, 0] * a0 + vel[t, i, 1] * a1 + vel[t, i, 2] * a2) / norm
            ahead = ((nxt[t, i, 0] - pos[t, i, 0]) * a0 + (nxt[t, i, 1] - pos[t, i, 1]) * a1
                     + (nxt[t, i, 2] - pos[t, i, 2]) * a2)
            out[t, i] = proj if ahead > 0.0 else -proj


def effective_velocity(pos: np.ndarray, vel: np.ndarray, last: np.ndarray,
                       nxt: np.ndarray) -> np.ndarray:
    """Eq. 14 per agent: velocity projected on unit(next − last), negated once the agent
    has passed its target along that line.  Agents with last == next count as 0.
    Arrays (..., N, 3) → (..., N)."""
    arrs = [np.ascontiguousarray(np.asarray(a, dtype=np.float64)) for a in (pos, vel, last, nxt)]
    shape = np.broadcast_shapes(*(a.shape for a in arrs))
    arrs = [np.ascontiguousarray(np.broadcast_to(a, shape)).reshape(-1, shape[-2], 3) for a in arrs]
    out = np.empty(arrs[0].shape[:2])
    _veff_kernel(*arrs, out)
    return out.reshape(shape[:-1])


def fitness(collision_risk: float, v_eff: float, v0_m_s: float, a: float = FITNESS_A) -> float:
    """F = A²/(⟨ψ⟩+A)² · θ(⟨v_eff⟩/v0) · ⟨v_eff⟩/v0."""
    ratio = v_eff / v0_m_s
    if not ratio > 0:
        return 0.0
    return a * a / (collision_risk + a) ** 2 * ratio


class MetricsAccumulator:
    """Streaming form of :func:`compute_metrics`: feed samples in time order, in chunks.

    Samples before t0 + transient only seed the collision state (a pair already inside
    r_coll when the window opens is not a new event)."""

    def __init__(self, n: int, *, v0_m_s: float, mfp_m: float, r_coll_m: float = R_COLL_M,
                 transient_s: float = TRANSIENT_S, t0_s: float = 0.0) -> None:
        if n < 2:
            raise ValueError("metrics need at least two agents")
        if v0_m_s <= 0 or mfp_m <= 0 or r_coll_m <= 0:
            raise ValueError("v0_m_s, mfp_m and r_coll_m must be positive")
        self.n, self.v0, self.mfp, self.r_coll = n, v0_m_s, mfp_m, r_coll_m
        self.t_start = t0_s + transient_s - 1e-9
        self._prev = np.empty(0, dtype=np.int64)
        self._close_sum = 0                    # exact, so chunking cannot change results
        self._veff_parts: list[float] = []     # per-sample means, summed with fsum
        self._samples = self._collisions = 0
        self._dmin = math.inf
        self._t_first = self._t_last = math.nan
        self.last_events: list[tuple[float, int, int]] = []   # (t_s, i, j) of the last add()

    def add(self, times_s: np.ndarray, pos_ned_m: np.ndarray, vel_ned_m_s: np.ndarray,
            tgt_last_ned_m: np.ndarray, tgt_next_ned_m: np.ndarray) -> None:
        """Add samples shaped (T,), (T, N, 3) ×4."""
        times = np.asarray(times_s, dtype=np.float64)
        pos = np.ascontiguousarray(pos_ned_m, dtype=np.float64)
        if pos.ndim != 3 or pos.shape[1:] != (self.n, 3) or pos.shape[0] != times.shape[0]:
            raise ValueError(f"positions must be shaped (T, {self.n}, 3) matching times, got {pos.shape}")
        if times.shape[0] == 0:
            self.last_events = []              # a chunk without samples has no events
            return
        _finite(pos)
        close, new, dmin, self._prev, ev = _collision_series(
            pos, self.r_coll, max(4.0 * self.r_coll, 10.0), self._prev)
        w = times >= self.t_start
        self.last_events = [(float(times[t]), int(k // self.n), int(k % self.n))
                            for t, k in ev.tolist() if w[t]]
        count = int(w.sum())
        if not count:
            return
        if np.all(w[np.argmax(w):]):       # the window is a suffix (times in order): views
            w = slice(int(np.argmax(w)), None)
        veff = effective_velocity(pos[w], np.asarray(vel_ned_m_s)[w],
                                  np.asarray(tgt_last_ned_m)[w], np.asarray(tgt_next_ned_m)[w])
        self._close_sum += int(close[w].sum())
        self._veff_parts.extend(veff.mean(axis=1).tolist())
        self._collisions += int(new[w].sum())
        self._dmin = min(self._dmin, float(dmin[w].min()))
        if self._samples == 0:
            self._t_first = float(times[w][0])
        self._samples += count
        self._t_last = float(times[w][-1])

    def result(self) -> Metrics:
        if self._samples == 0:
            raise ValueError("run too short: no samples after the transient")
        risk = self._close_sum / (self.n * (self.n - 1) / 2.0) / self._samples   # eq. 13
        veff = math.fsum(self._veff_parts) / self._samples
        return Metrics(v_eff=veff, collision_risk=risk, collisions=self._collisions,
                       flux=veff / self.mfp, fitness=fitness(risk, veff, self.v0),
                       min_separation=self._dmin, mfp=float(self.mfp), n=self.n,
                       samples=self._samples, window_s=self._t_last - self._t_first)


def compute_metrics(times_s: np.ndarray, pos_ned_m: np.ndarray, vel_ned_m_s: np.ndarray,
                    tgt_last_ned_m: np.ndarray, tgt_next_ned_m: np.ndarray, *, v0_m_s: float,
                    mfp_m: float, r_coll_m: float = R_COLL_M, transient_s: float = TRANSIENT_S,
                    t0_s: float = 0.0) -> Metrics:
    """Metrics over samples with time ≥ t0 + transient (arrays shaped (T, N, 3)).

    The minimum separation is exact whenever some pair comes within max(4·r_coll, 10 m);
    otherwise it is reported as inf ("never closer than that")."""
    pos = np.asarray(pos_ned_m)
    if pos.ndim != 3:
        raise ValueError(f"positions must be shaped (T, N, 3), got {pos.shape}")
    acc = MetricsAccumulator(pos.shape[1], v0_m_s=v0_m_s, mfp_m=mfp_m, r_coll_m=r_coll_m,
                             transient_s=transient_s, t0_s=t0_s)
    acc.add(times_s, pos, vel_ned_m_s, tgt_last_ned_m, tgt_next_ned_m)
    return acc.result()


_ROWS = (("v_eff", "effective velocity", "m/s", "{:.3f}"),
         ("collision_risk", "collision risk <psi>", "", "{:.3e}"),
         ("collisions", "collisions", "", "{:d}"),
         ("flux", "flux Phi", "1/s", "{:.4f}"),
         ("fitness", "fitness F", "", "{:.4f}"),
         ("min_separation", "minimum separation", "m", "{:.2f}"),
         ("mfp", "mean free path", "m", "{:.1f}"))


def factor_text(x: float) -> str:
    """A speed-up such as a real-time factor: ``1234×``, ``3.2×``, ``0.43×`` (never ``0×``)."""
    if not math.isfinite(x):
        return "∞×" if x > 0 else "n/a"
    return f"{x:.0f}×" if x >= 10 else f"{x:.1f}×" if x >= 1 else f"{x:.2g}×"


def format_table(metrics: Metrics | dict, extra: dict | None = None) -> str:
    """The readable metrics table every command prints."""
    d = metrics.to_dict() if isinstance(metrics, Metrics) else dict(metrics)
    lines = []
    for key, label, unit, fmt in _ROWS:
        if d[key] is None:
            lines.append(f"  {label:<24} {'n/a':>12}")
            continue
        lines.append(f"  {label:<24} {fmt.format(d[key]):>12} {unit}")
    for key, value in (extra or {}).items():
        lines.append(f"  {key:<24} {value!s:>12}")
    return "\n".join(lines)

"""The five traffic scenarios (the paper's sections II-A and IV) in 2D and 3D.

Arena side L = MFP·N^(1/dim), centred on the origin in north/east; 2D flies at a fixed
altitude, 3D fills a cube above a floor altitude (NED: down = −altitude).  Each agent's
targets come from its own seeded generator (seed, agent), so the fast path and a MAVLink
companion of the same agent draw the same sequence.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from logs.errors import UsageError
from logs.metrics import TRANSIENT_S  # noqa: F401  (re-exported: the scenario clock skips it)

SCENARIOS = ("random", "line", "cross", "star", "edge")
ALTITUDE_2D_M = 20.0    # flight altitude of 2D runs
FLOOR_3D_M = 10.0       # lowest altitude of the 3D arena
MIN_SPACING_M = 6.0     # initial pairwise distance
LANE_HALF_WIDTH_M = 20.0  # LINE/CROSS initial placement around the lines
MAX_AGENTS = 100_000      # the largest fleet initial_positions places (about a second)
# The capture rule: a target counts as reached within this distance of the agent's own
# position estimate.  The paper gives no value; 10 m is a hand-over circle, the same for
# every scenario: the vehicle's stopping travel from v0 (v0·tau = 4 m) + r_coll (3 m, an
# agent at the edge clears the one at the point) + 3 sigma of the GPS position error (2 m),
# rounded up (docs/experiments.md, "The capture rule").
R_TARGET_M = 10.0
LEGACY_R_TARGET_M = 5.0   # what every run, set and evolution used before it was a parameter


@dataclass(frozen=True)
class Scenario:
    """A scenario instance: name, dimension, fleet size and density."""

    name: str = "random"
    dim: int = 2
    n: int = 100
    mfp_m: float = 25.0
    r_target_m: float = R_TARGET_M

    def __post_init__(self) -> None:
        if self.name not in SCENARIOS:
            raise ValueError(f"unknown scenario {self.name!r}; choose one of {', '.join(SCENARIOS)}")
        if self.dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {self.dim!r}")
        if isinstance(self.n, bool) or not isinstance(self.n, (int, np.integer)) or self.n < 2:
            raise ValueError(f"n must be an integer >= 2, got {self.n!r}")
        if not math.isfinite(self.mfp_m) or self.mfp_m <= 0:
            raise ValueError(f"mfp must be > 0 m, got {self.mfp_m!r}")
        if not math.isfinite(self.r_target_m) or self.r_target_m <= 0:
            raise ValueError(f"r_target must be > 0 m, got {self.r_target_m!r}")
        if self.r_target_m > self.arena_m:
            raise ValueError(f"--r-target {self.r_target_m:g} m is larger than the arena "
                             f"(L = {self.arena_m:g} m at N={self.n}, MFP {self.mfp_m:g} m): "
                             "every target would count as reached at once")

    @property
    def arena_m(self) -> float:
        """L = MFP·N^(1/dim)."""
        return self.mfp_m * self.n ** (1.0 / self.dim)

    def duration_s(self, v0_m_s: float) -> float:
        """Run length: the time to travel 10·L at v0."""
        return 10.0 * self.arena_m / v0_m_s

    @property
    def floor_z_ned_m(self) -> float:
        """NED z of the 3D arena's floor (2D runs hold their altitude instead)."""
        return -FLOOR_3D_M

    def centre_ned_m(self) -> np.ndarray:
        alt = ALTITUDE_2D_M if self.dim == 2 else FLOOR_3D_M + self.arena_m / 2
        return np.array([0.0, 0.0, -alt])

    def line_ends(self, line: int) -> tuple[np.ndarray, np.ndarray]:
        """Endpoints of line 0 (north–south) or line 1 (east–west) through the centre."""
        axis = np.zeros(3)
        axis[line] = self.arena_m / 2
        c = self.centre_ned_m()
        return c - axis, c + axis

    def agent_rng(self, seed: int, agent: int) -> np.random.Generator:
        """The generator of one agent's targets."""
        return np.random.default_rng([int(seed), 0x7A, int(agent)])

    def uniform_point(self, rng: np.random.Generator) -> np.ndarray:
        """A point uniform in the arena square (2D, at flight altitude) or cube (3D)."""
        return self.uniform_points(rng, 1)[0]

    def uniform_points(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """``count`` such points, (count, 3), from one uniform array: the same numbers as
        ``count`` calls of :meth:`uniform_point` (the draws come in the same order)."""
        half = self.arena_m / 2
        points = np.tile(self.centre_ned_m(), (count, 1))
        points[:, : self.dim] += rng.uniform(-half, half, (count, self.dim))
        return points

    def boundary_point(self, side: int, rng: np.random.Generator) -> np.ndarray:
        """A uniform point on edge ``side`` (2D: 0..3) or face ``side`` (3D: 0..5)."""
        p = self.uniform_point(rng)
        half = self.arena_m / 2
        axis, sign = divmod(side, 2)
        axis = axis if self.dim == 3 or axis < 2 else 0
        p[axis] = self.centre_ned_m()[axis] + (half if sign else -half)
        return p

    def sides(self) -> int:
        return 4 if self.dim == 2 else 6

    def side_of(self, p: np.ndarray) -> int:
        """The edge/face a boundary point lies on (the nearest one)."""
        d = p - self.centre_ned_m()
        axis = int(np.argmax(np.abs(d[: self.dim])))
        return 2 * axis + (1 if d[axis] > 0 else 0)


class TargetSchedule:
    """Target sequence of each agent: ``first(i)``, then ``after(i)`` on each arrival."""

    def __init__(self, scenario: Scenario, seed: int, agents: list[int] | None = None) -> None:
        self.sc = scenario
        self.seed = int(seed)
        ids = range(scenario.n) if agents is None else agents
        self._rng = {i: scenario.agent_rng(seed, i) for i in ids}
        self._k: dict[int, int] = {}
        self._last: dict[int, np.ndarray] = {}

    def line_of(self, agent: int) -> int:
        """CROSS: agents alternate between the two lines; LINE: all on line 0."""
        return agent % 2 if self.sc.name == "cross" else 0

    def first(self, agent: int) -> np.ndarray:
        rng = self._rng[agent]
        self._k[agent] = int(rng.integers(2))   # phase of the alternating scenarios
        target = self._draw(agent, rng)
        self._last[agent] = target
        return target

    def after(self, agent: int) -> np.ndarray:
        """The next target once the current one is reached."""
        self._k[agent] += 1
        target = self._draw(agent, self._rng[agent])
        self._last[agent] = target
        return target

    def after_many(self, agent: int, count: int) -> np.ndarray:
        """The next ``count`` targets at once, (count, 3): what ``count`` calls of
        :meth:`after` return, drawn in one call where the scenario allows (RANDOM: one
        uniform array is the same stream as the points one by one)."""
        if self.sc.name != "random" or count < 1:
            return one_by_one(self.after, agent, count)
        block = self.sc.uniform_points(self._rng[agent], count)
        self._k[agent] += count
        self._last[agent] = block[-1].copy()
        return block

    def _draw(self, agent: int, rng: np.random.Generator) -> np.ndarray:
        name, k = self.sc.name, self._k[agent]
        if name == "random":
            return self.sc.uniform_point(rng)
        if name in ("line", "cross"):
            return self.sc.line_ends(self.line_of(agent))[k % 2].copy()
        if name == "star":
            return self.sc.centre_ned_m() if k % 2 == 0 else self.sc.uniform_point(rng)
        prev = self._last.get(agent)
        sides = self.sc.sides()
        if prev is None:
            side = int(rng.integers(sides))
        else:
            side = (self.sc.side_of(prev) + 1 + int(rng.integers(sides - 1))) % sides
        return self.sc.boundary_point(side, rng)


def one_by_one(after, agent: int, count: int) -> np.ndarray:
    """``count`` targets of ``agent`` from ``after(agent)`` calls, (count, 3)."""
    return np.array([after(agent) for _ in range(count)]).reshape(count, 3)


def agent_lines(sc: Scenario) -> np.ndarray:
    """Every agent's line (:meth:`TargetSchedule.line_of`), as an array."""
    sched = TargetSchedule(sc, 0, agents=[])
    return np.array([sched.line_of(i) for i in range(sc.n)], dtype=np.int64)


def initial_positions(sc: Scenario, rng: np.random.Generator, max_tries: int = 200_000,
                      max_misses: int = 20_000) -> np.ndarray:
    """Random placement, pairwise ≥ 6 m apart; LINE/CROSS within 20 m of their line.

    Candidates are drawn and accepted in order (the result depends only on ``rng``), in
    compiled code (:func:`_place`: 100 000 agents in a fraction of a second).  More than
    MAX_AGENTS agents, or more than the arena holds, are refused as the user's mistake
    (UsageError: the CLI says so in one line, exit 2): after ``max_tries`` candidates in
    all, or ``max_misses`` in a row for one agent (a full arena then refuses in about a
    second, not after all ``max_tries``)."""
    if sc.n > MAX_AGENTS:
        raise UsageError(f"at most {MAX_AGENTS} agents can be placed, got {sc.n}")
    lines = agent_lines(sc)
    half = sc.arena_m / 2
    centre = sc.centre_ned_m()
    axes = 3 if sc.dim == 3 else 2          # 2D placements share one altitude
    reach = half + 2 * LANE_HALF_WIDTH_M    # every candidate lies within this of the centre
    cell = max(MIN_SPACING_M, 2 * reach / PLACEMENT_CELLS_PER_AXIS[axes])
    pos = np.empty((sc.n, 3))
    ok = _place(pos, lines, sc.name in ("line", "cross"), sc.dim, axes, centre, half,
                LANE_HALF_WIDTH_M, MIN_SPACING_M, cell, centre - reach, max_tries, max_misses, rng)
    if not ok:
        raise UsageError(f"cannot place {sc.n} agents {MIN_SPACING_M} m apart in this arena; raise mfp")
    return pos


# The placement's spacing grid: cells of at least MIN_SPACING_M, at most this many per
# axis (2D 4M cells, 3D 2M: 34 MB at most; the check does not depend on the cell size).
PLACEMENT_CELLS_PER_AXIS = {2: 2048, 3: 128}


@numba.njit(cache=True, error_model="numpy")
def _place(pos, lines, on_lines, dim, axes, centre, half, lane, spacing, cell, lo, max_tries,
           max_misses, rng) -> bool:
    """Fill ``pos`` in order: each agent draws candidates (uniform in the arena, or on its
    line within ``lane``) until one is ≥ ``spacing`` from every agent placed before it; the
    draws are those of numpy's Generator one by one.  Placed agents are chained per cell
    of a grid (side ``cell`` ≥ ``spacing``, origin ``lo``): only the 3^axes cells around a
    candidate can hold one too close.  False when the tries run out."""
    n = pos.shape[0]
    size = np.empty(3, dtype=np.int64)
    for k in range(3):
        size[k] = int((2.0 * (centre[k] - lo[k])) / cell) + 1 if k < axes else 1
    head = np.full(size[0] * size[1] * size[2], -1, dtype=np.int64)
    chain = np.empty(n, dtype=np.int64)
    p = np.empty(3)
    c = np.zeros(3, dtype=np.int64)
    s2 = spacing * spacing
    tries = 0
    for i in range(n):
        misses = 0
        while True:
            tries += 1
            misses += 1
            if tries > max_tries or misses > max_misses:
                return False
            _draw_candidate(p, lines[i], on_lines, dim, centre, half, lane, rng)
            for k in range(axes):
                c[k] = min(max(int(math.floor((p[k] - lo[k]) / cell)), 0), size[k] - 1)
            if _spaced(pos, head, chain, p, c, size, axes, s2):
                pos[i, 0], pos[i, 1], pos[i, 2] = p[0], p[1], p[2]
                key = (c[0] * size[1] + c[1]) * size[2] + c[2]
                chain[i] = head[key]
                head[key] = i
                break
    return True


@numba.njit(cache=True, error_model="numpy", inline="always")
def _draw_candidate(p, line, on_lines, dim, centre, half, lane, rng) -> None:
    """One candidate into ``p``: uniform in the square (2D, at the flight altitude) or
    cube; LINE/CROSS uniform along the agent's line, then uniform in the disc (2D: strip;
    3D: cylinder) of radius ``lane`` around it."""
    if not on_lines:
        for k in range(3):
            p[k] = centre[k]
        for k in range(dim):
            p[k] = centre[k] + rng.uniform(-half, half)
        return
    u = rng.uniform()
    for k in range(3):
        a = centre[k] - (half if k == line else 0.0)
        b = centre[k] + (half if k == line else 0.0)
        p[k] = a + (b - a) * u
    while True:
        o0 = rng.uniform(-lane, lane)
        o1 = rng.uniform(-lane, lane)
        if dim == 2:
            o1 = 0.0
        if o0 * o0 + o1 * o1 <= lane * lane:
            break
    first = True                            # the axes across the line, in order
    for ax in range(3):
        if ax == line or (dim == 2 and ax == 2):
            continue
        p[ax] += o0 if first else o1
        first = False


@numba.njit(cache=True, error_model="numpy", inline="always")
def _spaced(pos, head, chain, p, c, size, axes, s2) -> bool:
    """No placed agent within sqrt(s2) of ``p`` (in cell ``c``'s block)."""
    for dx in range(-1, 2):
        x = c[0] + dx
        if x < 0 or x >= size[0]:
            continue
        for dy in range(-1, 2):
            y = c[1] + dy
            if y < 0 or y >= size[1]:
                continue
            for dz in range(-1, 2) if axes == 3 else range(0, 1):
                z = c[2] + dz
                if z < 0 or z >= size[2]:
                    continue
                j = head[(x * size[1] + y) * size[2] + z]
                while j >= 0:
                    d0 = pos[j, 0] - p[0]
                    d1 = pos[j, 1] - p[1]
                    d2 = pos[j, 2] - p[2]
                    if d0 * d0 + d1 * d1 + d2 * d2 < s2:
                        return False
                    j = chain[j]
    return True


LOCALITY_MIN_AGENTS = 5000   # fleets from this size are numbered in spatial order
LOCALITY_STRIP_M = 40.0      # width of the strips of that order


def spatial_order(sc: Scenario, pos: np.ndarray) -> np.ndarray:
    """A renumbering of a placement that puts agents near in space near in index: strips
    of LOCALITY_STRIP_M along north, walked east and west in turn (a snake).

    Agents are exchangeable (each agent's targets come from its own generator, drawn
    independently of where it starts), so renumbering a random placement changes no
    statistic, only memory locality: in a large fleet a neighbour's broadcast is then
    read from a row near the agent's own instead of anywhere in the arrays (N = 100 000:
    one miss per neighbour and slot).  CROSS keeps each agent on its own line: the
    renumbering stays within each line's agents.  Returns indices into ``pos``; below
    LOCALITY_MIN_AGENTS the identity (small fleets fit in cache either way)."""
    n = pos.shape[0]
    if n < LOCALITY_MIN_AGENTS:
        return np.arange(n)
    strip = np.floor(pos[:, 0] / LOCALITY_STRIP_M)
    along = np.where(strip % 2 == 0, pos[:, 1], -pos[:, 1])
    order = np.lexsort((along, strip))
    if sc.name != "cross":
        return order
    out = np.empty(n, dtype=np.int64)
    line = agent_lines(sc)
    for ln in (0, 1):
        slots = np.flatnonzero(line == ln)
        out[slots] = order[line[order] == ln]
    return out


def default_start_s(sc: Scenario, v0_m_s: float, f_s_hz: float = 5.0) -> float:
    """Vehicle time at which every companion starts the scenario: room to take off and
    climb to the highest start point, rounded up to a control tick."""
    top = -float(sc.centre_ned_m()[2]) + (sc.arena_m / 2 if sc.dim == 3 else 0.0)
    t = 12.0 + top / min(2.0, v0_m_s / 2)
    return math.ceil(t * f_s_hz) / f_s_hz

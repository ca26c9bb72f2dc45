"""The five traffic scenarios (the paper's sections II-A and IV) in 2D and 3D.

Arena side L = MFP·N^(1/dim), centred on the origin in north/east; 2D flies at a fixed
altitude, 3D fills a cube above a floor altitude (NED: down = −altitude).  Each agent's
targets come from its own seeded generator (seed, agent), so the fast path and a MAVLink
companion of the same agent draw the same sequence.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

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


def initial_positions(sc: Scenario, rng: np.random.Generator, max_tries: int = 200_000,
                      max_misses: int = 20_000) -> np.ndarray:
    """Random placement, pairwise ≥ 6 m apart; LINE/CROSS within 20 m of their line.

    Candidates are drawn and accepted in order (the result depends only on ``rng``); the
    spacing test looks only at the neighbouring cells of a 6 m grid, so 100 000 agents
    take about a second.  More than MAX_AGENTS agents, or more than the arena holds, are
    refused as the user's mistake (UsageError: the CLI says so in one line, exit 2): after
    ``max_tries`` candidates in all, or ``max_misses`` in a row for one agent (a full
    arena then refuses in about a second, not after all ``max_tries``)."""
    if sc.n > MAX_AGENTS:
        raise UsageError(f"at most {MAX_AGENTS} agents can be placed, got {sc.n}")
    pos = np.empty((sc.n, 3))
    axes = 3 if sc.dim == 3 else 2          # 2D placements share one altitude
    grid: dict[tuple[int, ...], list[int]] = {}
    offsets = list(itertools.product((-1, 0, 1), repeat=axes))
    tries = 0
    sched = TargetSchedule(sc, 0, agents=[])
    for i in range(sc.n):
        misses = 0
        while True:
            tries += 1
            misses += 1
            if tries > max_tries or misses > max_misses:
                raise UsageError(f"cannot place {sc.n} agents {MIN_SPACING_M} m apart in this arena; raise mfp")
            p = _candidate(sc, sched.line_of(i), rng)
            cell = tuple(int(c) for c in np.floor(p[:axes] / MIN_SPACING_M))
            if _clear(pos, grid, cell, offsets, p):
                pos[i] = p
                grid.setdefault(cell, []).append(i)
                break
    return pos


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
    sched = TargetSchedule(sc, 0, agents=[])
    out = np.empty(n, dtype=np.int64)
    line = np.array([sched.line_of(i) for i in range(n)])
    for ln in (0, 1):
        slots = np.flatnonzero(line == ln)
        out[slots] = order[line[order] == ln]
    return out


def _clear(pos: np.ndarray, grid: dict, cell: tuple[int, ...], offsets: list, p: np.ndarray) -> bool:
    """No placed agent closer than MIN_SPACING_M to ``p`` (only neighbouring cells can be)."""
    for off in offsets:
        near = grid.get(tuple(c + o for c, o in zip(cell, off)))
        if near and np.min(np.sum((pos[near] - p) ** 2, axis=1)) < MIN_SPACING_M ** 2:
            return False
    return True


def _candidate(sc: Scenario, line: int, rng: np.random.Generator) -> np.ndarray:
    if sc.name not in ("line", "cross"):
        return sc.uniform_point(rng)
    a, b = sc.line_ends(line)
    p = a + (b - a) * rng.uniform()
    while True:   # uniform in the disc (2D: strip; 3D: cylinder) of radius 20 m
        off = rng.uniform(-LANE_HALF_WIDTH_M, LANE_HALF_WIDTH_M, 2)
        if sc.dim == 2:
            off[1] = 0.0
        if off @ off <= LANE_HALF_WIDTH_M ** 2:
            break
    perp = [ax for ax in range(3) if ax != line and (sc.dim == 3 or ax != 2)]
    for ax, o in zip(perp, off):
        p[ax] += o
    return p


def default_start_s(sc: Scenario, v0_m_s: float, f_s_hz: float = 5.0) -> float:
    """Vehicle time at which every companion starts the scenario: room to take off and
    climb to the highest start point, rounded up to a control tick."""
    top = -float(sc.centre_ned_m()[2]) + (sc.arena_m / 2 if sc.dim == 3 else 0.0)
    t = 12.0 + top / min(2.0, v0_m_s / 2)
    return math.ceil(t * f_s_hz) / f_s_hz

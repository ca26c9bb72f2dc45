"""Ranking of candidates by an objective under upper or lower bounds on other metrics.

Used by ``evolve --objective v_eff --max-collisions C`` (maximise mean v_eff subject to mean
collisions per run ≤ C) and reusable wherever the bounds come from elsewhere (e.g. a
validation profile).  A candidate is a *score*: a mapping of metric name → value averaged
over its runs, e.g. ``{"fitness": .., "v_eff": .., "collisions": ..}``.

The rule (deterministic, documented once here):

1. every feasible candidate (all bounds met) ranks above every infeasible one;
2. feasible candidates are ordered by the objective, larger first;
3. infeasible ones by their total *excess*, smaller first; the objective breaks ties.

The excess of one bound is how far the metric lies beyond it, relative to
``max(|bound|, 1)`` (so bounds on metrics of different units add up sensibly; with a single
bound the order is the same as by the raw excess).  With no bounds every candidate is
feasible and the ranking is by the objective alone.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

Score = Mapping[str, float]


@dataclass(frozen=True)
class Bound:
    """``metric`` ≤ ``limit`` (``upper=True``) or ``metric`` ≥ ``limit``."""

    metric: str
    limit: float
    upper: bool = True

    def __post_init__(self) -> None:
        if not math.isfinite(self.limit):
            raise ValueError(f"the bound on {self.metric} must be a finite number, got {self.limit}")

    def excess(self, score: Score) -> float:
        """How far ``score`` lies beyond this bound, relative to max(|limit|, 1); 0 if met."""
        try:
            value = float(score[self.metric])
        except KeyError:
            raise ValueError(f"score has no {self.metric!r} (has: {', '.join(score)})") from None
        over = value - self.limit if self.upper else self.limit - value
        return max(0.0, over) / max(abs(self.limit), 1.0)

    def describe(self) -> str:
        return f"mean {self.metric} {'<=' if self.upper else '>='} {self.limit:g}"


def excess(score: Score, bounds: Sequence[Bound]) -> float:
    """The total relative excess of ``score`` over ``bounds`` (0: feasible)."""
    return math.fsum(b.excess(score) for b in bounds)


def feasible(score: Score, bounds: Sequence[Bound]) -> bool:
    return excess(score, bounds) == 0.0


def rank_key(score: Score, objective: str, bounds: Sequence[Bound] = ()) -> tuple:
    """A sort key, larger is better: (feasible, −excess, objective)."""
    e = excess(score, bounds)
    return (e == 0.0, -e, float(score[objective]))


def ranking(scores: Sequence[Score], objective: str, bounds: Sequence[Bound] = ()) -> list[int]:
    """Indices of ``scores``, best first (ties keep their input order)."""
    keys = [rank_key(s, objective, bounds) for s in scores]
    return sorted(range(len(scores)), key=lambda i: keys[i], reverse=True)


def best_index(scores: Sequence[Score], objective: str, bounds: Sequence[Bound] = ()) -> int:
    """The index of the best of ``scores`` (the first of equals)."""
    if not scores:
        raise ValueError("no candidates to rank")
    return ranking(scores, objective, bounds)[0]


def better(a: Score, b: Score | None, objective: str, bounds: Sequence[Bound] = ()) -> bool:
    """Whether ``a`` ranks strictly above ``b`` (anything beats ``None``)."""
    return b is None or rank_key(a, objective, bounds) > rank_key(b, objective, bounds)


def cost_values(scores: Sequence[Score], objective: str, bounds: Sequence[Bound] = ()) -> list[float]:
    """Values to *minimise* that order ``scores`` by this rule (what CMA-ES is told):
    each candidate's rank position (0 = best); equal keys share a value."""
    keys = [rank_key(s, objective, bounds) for s in scores]
    distinct = sorted(set(keys), reverse=True)
    pos = {k: float(i) for i, k in enumerate(distinct)}
    return [pos[k] for k in keys]


RULE = ("feasible candidates (every bound met) above infeasible ones; feasible ones by the "
        "objective, larger first; infeasible ones by their total excess over the bounds "
        "(relative to max(|bound|, 1)), smaller first")

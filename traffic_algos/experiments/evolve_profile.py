"""From a flight profile to a flight-ready set: CMA-ES for the parameter set with the most
v_eff whose every case of the profile meets its acceptance on the fast path.

Constrained as ``evolve --max-collisions`` is (the ranking rule of
:mod:`traffic_algos.experiments.constrained`), with feasibility judged on each case's *bounds*, not
its means: a candidate flies every case of the profile over the same seeds, and every
criterion's one-sided bound on the safe side (the collision rate's Poisson upper bound,
the close-pass share's and the jammed share's Clopper–Pearson upper bounds, the mean
v_eff's t lower bound, at the profile's confidence) must meet its threshold — exactly
what ``validate`` calls PASS.  Infeasible candidates rank by their total excess over
those bounds.  The objective is the nominal case's mean v_eff (mean over the profile's
scenarios).  All candidates of a generation fly the same seeds, fresh each generation;
the best ever, the distribution's mean and the start are flown once more on fresh seeds
and the best of them by the same rule is the result (the in-the-loop validation that
follows is autopilot_bridge's).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from traffic_algos.algorithms.params import (AlgoParams, default_params, param_class,
                                             params_from_vector)
from traffic_algos.experiments import constrained as con
from traffic_algos.experiments.evolve import eval_seeds, final_seeds
from traffic_algos.validation import verdict as vd
from traffic_algos.validation.profile import Profile
from traffic_algos.validation.validate import (CaseSpec, Flight, case_config, case_specs,
                                               effective_params, fly)

CRITERIA = ("collision_rate", "close_pass_share", "v_eff", "jammed_share")


@dataclass(frozen=True)
class ProfileSearch:
    """One profile evolution's budget and seeds."""

    algo: str
    popsize: int = 6
    generations: int = 4
    seeds: int = 32                 # flights per case and candidate
    seed: int = 1
    sigma0: float = 0.2

    def __post_init__(self) -> None:
        param_class(self.algo)
        if self.popsize < 2 or self.generations < 1:
            raise ValueError("--popsize must be >= 2 and --generations >= 1")
        if self.seeds < 2:
            raise ValueError("a profile evolution judges bounds: --seeds-per-eval must be >= 2")
        if not 0 <= self.seed < 2**31 - 1:
            raise ValueError(f"--seed must be in [0, 2**31 - 2], got {self.seed}")
        if not 0 < self.sigma0 <= 1:
            raise ValueError(f"--sigma0 must be in (0, 1], got {self.sigma0}")


def bounds_of(profile: Profile) -> list[con.Bound]:
    """One bound per case and criterion: the profile's thresholds."""
    out = []
    for spec in case_specs(profile):
        out += [con.Bound(f"{spec.key}/collision_rate", profile.max_collisions_per_flight_hour),
                con.Bound(f"{spec.key}/close_pass_share", profile.max_share_below_min_separation),
                con.Bound(f"{spec.key}/v_eff", profile.min_v_eff_m_s, upper=False),
                con.Bound(f"{spec.key}/jammed_share", profile.max_jammed_share)]
    return out


def safe_bounds(flights: list[Flight], profile: Profile) -> dict[str, float]:
    """Every criterion's one-sided bound on the safe side (what PASS needs) from one
    case's flights."""
    conf, k = profile.confidence, len(flights)
    hours = math.fsum(f.vehicle_hours for f in flights)
    v = np.array([f.v_eff_m_s for f in flights])
    sd = float(v.std(ddof=1)) if k > 1 else math.inf
    below = sum(f.min_separation_m < profile.min_separation_m for f in flights)
    return {"collision_rate": vd.poisson_bounds(sum(f.collisions for f in flights), conf)[1] / hours,
            "close_pass_share": vd._cp(below, k, conf)[1],
            "v_eff": float(v.mean()) - (vd.t_ppf(conf, k - 1) * sd / math.sqrt(k) if sd > 0 else 0.0),
            "jammed_share": vd._cp(sum(f.jammed for f in flights), sum(f.cooperative for f in flights), conf)[1]}


def score_of(profile: Profile, by_case: dict[CaseSpec, list[Flight]]) -> dict[str, float]:
    """A candidate's score: the objective (nominal mean v_eff) and every case's bounds."""
    score: dict[str, float] = {}
    nominal = []
    for spec, flights in by_case.items():
        for name, value in safe_bounds(flights, profile).items():
            score[f"{spec.key}/{name}"] = value
        if spec.case == "nominal":
            nominal.append(math.fsum(f.v_eff_m_s for f in flights) / len(flights))
    score["v_eff"] = math.fsum(nominal) / len(nominal)
    return score


def to_params(algo: str, x_unit: np.ndarray) -> AlgoParams:
    lo, hi = param_class(algo).bounds()
    return params_from_vector(algo, lo + np.clip(x_unit, 0.0, 1.0) * (hi - lo), base=default_params(algo))


def to_unit(params: AlgoParams) -> np.ndarray:
    cls = type(params)
    lo, hi = cls.bounds()
    return np.clip((np.array([getattr(params, n) for n in cls.evolvable()]) - lo) / (hi - lo), 0.0, 1.0)


def fly_candidates(profile: Profile, candidates: list[AlgoParams], seeds: list[int], evaluator,
                   progress: Callable[[int, int], None] | None = None) -> list[dict[str, float]]:
    """Every case of the profile over ``seeds`` for every candidate, in one evaluator map;
    their scores."""
    specs = case_specs(profile)
    tasks = [(case_config(profile, p, spec, s), spec.special) for p in candidates for spec in specs for s in seeds]
    flights = evaluator.map(fly, tasks, progress=(lambda k: progress(k, len(tasks))) if progress else None)
    k, per = len(seeds), len(specs) * len(seeds)
    out = []
    for i in range(len(candidates)):
        mine = flights[i * per:(i + 1) * per]
        out.append(score_of(profile, {spec: mine[j * k:(j + 1) * k] for j, spec in enumerate(specs)}))
    return out


def evolve_for_profile(profile: Profile, search: ProfileSearch, evaluator, start: AlgoParams | None = None,
                       on_generation: Callable[[dict], None] | None = None,
                       progress: Callable[[int, int], None] | None = None) -> dict:
    """Search, then the final choice; returns the chosen set, its score and the history."""
    import cma

    bounds = bounds_of(profile)
    x0 = to_unit(start if start is not None else default_params(search.algo))
    opts = {"bounds": [0.0, 1.0], "popsize": search.popsize, "seed": search.seed + 1, "verbose": -9,
            "verb_log": 0, "verb_disp": 0, "maxiter": 10**9, "tolfun": 0, "tolx": 0, "tolfunhist": 0,
            "tolstagnation": 10**9, "tolflatfitness": 10**9}
    state = np.random.get_state()
    np.random.seed(search.seed)                      # cma samples from numpy's global generator
    try:
        es = cma.CMAEvolutionStrategy(x0.tolist(), search.sigma0, opts)
        rows, candidates, best = [], [], None
        t0 = time.perf_counter()
        for g in range(search.generations):
            xs = [np.asarray(x) for x in es.ask()]
            params = [effective_params(profile, to_params(search.algo, x)) for x in xs]
            scores = fly_candidates(profile, params, eval_seeds(search.seed, g, search.seeds), evaluator, progress)
            es.tell([x.tolist() for x in xs], con.cost_values(scores, "v_eff", bounds))
            top = con.best_index(scores, "v_eff", bounds)
            if best is None or con.better(scores[top], best["score"], "v_eff", bounds):
                best = {"x": xs[top].tolist(), "score": scores[top], "generation": g + 1}
            for i, (x, s) in enumerate(zip(xs, scores)):
                candidates.append({"generation": g + 1, "candidate": i, "v_eff": s["v_eff"],
                                   "feasible": con.feasible(s, bounds), "excess": con.excess(s, bounds),
                                   **{f"p_{n}": getattr(params[i], n) for n in type(params[i]).evolvable()}})
            row = {"generation": g + 1, "best_v_eff": scores[top]["v_eff"],
                   "best_feasible": con.feasible(scores[top], bounds), "best_excess": con.excess(scores[top], bounds),
                   "feasible_candidates": sum(con.feasible(s, bounds) for s in scores),
                   "best_so_far_v_eff": best["score"]["v_eff"],
                   "best_so_far_feasible": con.feasible(best["score"], bounds),
                   "sigma": float(es.sigma), "wall_s": round(time.perf_counter() - t0, 1)}
            rows.append(row)
            if on_generation:
                on_generation(row)
        finals = {"best_ever": np.asarray(best["x"]), "mean": np.clip(np.asarray(es.mean), 0.0, 1.0),
                  "start": x0}
    finally:
        np.random.set_state(state)
    seeds = final_seeds(search.seed, search.seeds)
    fin_params = [effective_params(profile, to_params(search.algo, x)) for x in finals.values()]
    fin_scores = fly_candidates(profile, fin_params, seeds, evaluator, progress)
    win = con.best_index(fin_scores, "v_eff", bounds)
    name = list(finals)[win]
    return {"params": fin_params[win], "chosen": name, "score": fin_scores[win],
            "feasible": con.feasible(fin_scores[win], bounds), "excess": con.excess(fin_scores[win], bounds),
            "final": {n: {"v_eff": s["v_eff"], "feasible": con.feasible(s, bounds),
                          "excess": con.excess(s, bounds)} for n, s in zip(finals, fin_scores)},
            "final_seeds": seeds, "rows": rows, "candidates": candidates, "rule": con.RULE,
            "bounds": [b.describe().replace("mean ", "bound of ") for b in bounds]}

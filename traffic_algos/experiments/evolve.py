"""CMA-ES evolution of an algorithm's parameters on the fast path (the paper's method).

The loop is ours (``ask`` → evaluate in parallel → ``tell``); ``cma`` only proposes points.
It searches the evolvable parameters normalised to their declared ranges ([0, 1] each),
starting from the hand-tuned default.  The fitness of a candidate is F (the paper's eq. 15)
averaged over ``seeds_per_eval`` runs; with several scenarios, the mean (or the worst) of
the per-scenario fitnesses.  All candidates of one generation fly the same seeds (common
random numbers: their ranking is not decided by luck of the draw), fresh every generation.

State lives on disk: after every generation ``checkpoint.pkl`` (the pickled optimiser, its
random state, the history) is replaced atomically, and ``--resume`` continues bit-for-bit.
At the end, the best candidate ever seen, the distribution's mean and the starting point
are flown again on ``final_seeds`` fresh seeds and the best of them becomes ``params.json``.

With ``objective="v_eff"`` and/or ``max_collisions`` the evolution is *constrained*: it
maximises the objective's mean subject to mean collisions per run ≤ ``max_collisions``,
candidates ranked by :mod:`traffic_algos.experiments.constrained` (feasible ones above every
infeasible one, those by their excess), CMA-ES told each candidate's rank, and every
candidate's figures kept in ``candidates.csv`` (for trade-off fronts).  Feasibility needs
at least ``MIN_CONSTRAINED_SEEDS`` seeds per candidate.
"""
from __future__ import annotations

import csv
import math
import os
import pickle
import time
from dataclasses import MISSING, asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Callable

import numpy as np

from sitl.radio import RadioParams
from traffic_algos.algorithms.labels import label_fields
from traffic_algos.algorithms.params import (SET_FILE, AlgoParams, default_params, param_class,
                                             params_from_vector, resolve_params)
from traffic_algos.experiments import constrained as con
from traffic_algos.experiments.evaluate import Evaluator, RunOutcome, evaluate
from traffic_algos.experiments.figures import plot_fitness
from traffic_algos.experiments.provenance import provenance_base, write_json_atomic
from traffic_algos.sim.fastpath import SimConfig
from traffic_algos.sim.scenarios import (LEGACY_R_TARGET_M, R_TARGET_M, SCENARIOS, TRANSIENT_S,
                                         Scenario)

CHECKPOINT = "checkpoint.pkl"
CSV_FILE = "generations.csv"
CANDIDATES_FILE = "candidates.csv"      # every candidate flown: its figures and parameters
PLOT_FILE = "fitness.png"
PROVENANCE = "provenance.json"
CHECKPOINT_VERSION = 1
COMBINE = ("mean", "worst")
OBJECTIVES = ("fitness", "v_eff")       # what is maximised (fitness: F, the paper's)
MIN_CONSTRAINED_SEEDS = 3               # seeds per candidate a feasibility verdict needs
HISTORY_CONFIDENCE = 0.84               # one-sided: a history candidate's collisions under the cap
FINAL_RULE = ("the fastest whose collisions' 84 % upper bound (exact Poisson, over the final "
              "seeds) is within the cap; if that is the start, the fastest evolved candidate "
              "whose mean is")
# Where checkpoints written before the package split (flat ``traffic_algos/``) find their classes.
MOVED_MODULES = {"traffic_algos.evolve": "traffic_algos.experiments.evolve"}


@dataclass(frozen=True)
class EvolveConfig:
    """Everything that defines an evolution (all but ``generations`` must match on resume)."""

    algo: str
    scenarios: tuple[str, ...]
    dim: int = 2
    mfp_m: tuple[float, ...] = (25.0,)      # one per scenario, or one for all
    n: int = 100
    popsize: int = 100
    generations: int = 100
    seeds_per_eval: int = 1
    seed: int = 1
    t_del_s: float = 1.0
    combine: str = "mean"
    sigma0: float = 0.2                     # initial step size, in normalised units
    duration_s: float | None = None         # None: each scenario's full length
    final_seeds: int = 10
    objective: str = "fitness"
    max_collisions: float | None = None     # mean collisions per run allowed; None: no bound
    start: str | None = None                # parameter set the search starts from (default:
                                            # the algorithm's hand-tuned default)
    r_target_m: float = R_TARGET_M          # the capture rule (checkpoints from before it was
                                            # a parameter load with LEGACY_R_TARGET_M)
    final_history: int = 0                  # candidates from the history in the final selection

    def __post_init__(self) -> None:
        param_class(self.algo)
        if not self.scenarios:
            raise ValueError("at least one scenario is needed")
        for s in self.scenarios:
            if s not in SCENARIOS:
                raise ValueError(f"unknown scenario {s!r}; choose from {', '.join(SCENARIOS)}")
        if len(self.mfp_m) not in (1, len(self.scenarios)):
            raise ValueError(f"give one MFP or one per scenario ({len(self.scenarios)}), "
                             f"got {len(self.mfp_m)}")
        if self.combine not in COMBINE:
            raise ValueError(f"combine must be one of {', '.join(COMBINE)}, got {self.combine!r}")
        if self.final_history < 0:
            raise ValueError(f"--final-history must be >= 0, got {self.final_history}")
        for name in ("popsize", "generations", "seeds_per_eval", "final_seeds"):
            if getattr(self, name) < (2 if name == "popsize" else 1):
                raise ValueError(f"{name} is too small: {getattr(self, name)}")
        if self.duration_s is not None and not self.duration_s > TRANSIENT_S:
            raise ValueError(f"--duration must exceed the {TRANSIENT_S:g} s transient that "
                             f"statistics skip, got {self.duration_s:g}")
        if not 0 <= self.seed < 2**31 - 1:   # cma treats seed 0 as "seed from the clock"
            raise ValueError(f"seed must be in [0, 2**31 - 2], got {self.seed}")
        if not 0 < self.sigma0 <= 1:
            raise ValueError(f"sigma0 must be in (0, 1], got {self.sigma0}")
        for sc, mfp in zip(self.scenarios, self.mfps):
            Scenario(sc, dim=self.dim, n=self.n, mfp_m=mfp,     # validates dim, n, mfp,
                     r_target_m=self.r_target_m)                # r_target
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {', '.join(OBJECTIVES)}, got {self.objective!r}")
        if self.max_collisions is not None and not (math.isfinite(self.max_collisions)
                                                    and self.max_collisions >= 0):
            raise ValueError(f"--max-collisions must be >= 0, got {self.max_collisions:g}")
        if self.constrained:
            for name, flag in (("seeds_per_eval", "--seeds-per-eval"), ("final_seeds", "--final-seeds")):
                if getattr(self, name) < MIN_CONSTRAINED_SEEDS:
                    raise ValueError(f"--objective {self.objective}"
                                     + (f" --max-collisions {self.max_collisions:g}"
                                        if self.max_collisions is not None else "")
                                     + f" judges feasibility on >= {MIN_CONSTRAINED_SEEDS} seeds "
                                     f"per candidate; got {flag} {getattr(self, name)}")

    @property
    def constrained(self) -> bool:
        """Ranked by :mod:`traffic_algos.experiments.constrained` (not by F alone, the paper's way)."""
        return self.objective != "fitness" or self.max_collisions is not None

    @property
    def bounds(self) -> tuple[con.Bound, ...]:
        if self.max_collisions is None:
            return ()
        return (con.Bound("collisions", float(self.max_collisions)),)

    @property
    def mfps(self) -> tuple[float, ...]:
        return self.mfp_m * len(self.scenarios) if len(self.mfp_m) == 1 else self.mfp_m

    def identity(self) -> dict:
        """What a checkpoint must match to be resumed (the budget may grow)."""
        d = asdict(self)
        for name in ("generations", "final_seeds", "final_history"):   # selection, not search
            d.pop(name)
        return d


def rank_key(cfg: EvolveConfig, score: dict) -> tuple:
    """Sort key of a candidate's score under ``cfg``'s objective and bounds (larger better)."""
    return con.rank_key(score, cfg.objective, cfg.bounds)


def eval_seeds(seed: int, generation: int, k: int) -> list[int]:
    """The ``k`` run seeds every candidate of ``generation`` flies (fresh per generation)."""
    return [int(x) for x in np.random.SeedSequence([seed, generation]).generate_state(k)]


def final_seeds(seed: int, k: int) -> list[int]:
    """Seeds of the final selection, disjoint in practice from every generation's."""
    return [int(x) for x in np.random.SeedSequence([seed, 2**31 - 1, 7]).generate_state(k)]


def to_params(cfg: EvolveConfig, x_unit: np.ndarray) -> AlgoParams:
    """The parameter set at a point of the normalised box."""
    lo, hi = param_class(cfg.algo).bounds()
    return params_from_vector(cfg.algo, lo + np.clip(x_unit, 0.0, 1.0) * (hi - lo),
                              base=default_params(cfg.algo))


def to_unit(params: AlgoParams) -> np.ndarray:
    """A parameter set as a point of the normalised box."""
    cls = type(params)
    lo, hi = cls.bounds()
    x = np.array([getattr(params, n) for n in cls.evolvable()])
    return (x - lo) / (hi - lo)


def sim_configs(cfg: EvolveConfig, params: AlgoParams, seeds: list[int]) -> list[SimConfig]:
    """The runs that score one candidate: every scenario × every seed."""
    radio = replace(RadioParams(), t_del_s=cfg.t_del_s)
    return [SimConfig(scenario=Scenario(sc, dim=cfg.dim, n=cfg.n, mfp_m=mfp,
                                        r_target_m=cfg.r_target_m), params=params,
                      duration_s=cfg.duration_s, seed=s, radio=radio)
            for sc, mfp in zip(cfg.scenarios, cfg.mfps) for s in seeds]


def combine(cfg: EvolveConfig, outcomes: list[RunOutcome]) -> dict:
    """One candidate's score from its runs (ordered scenario-major, as in :func:`sim_configs`)."""
    k = len(outcomes) // len(cfg.scenarios)
    per_sc = [outcomes[i * k:(i + 1) * k] for i in range(len(cfg.scenarios))]
    f_sc = [math.fsum(o.fitness for o in runs) / k for runs in per_sc]
    fit = math.fsum(f_sc) / len(f_sc) if cfg.combine == "mean" else min(f_sc)
    return {"fitness": fit,
            "v_eff": math.fsum(o.v_eff for o in outcomes) / len(outcomes),
            "collisions": math.fsum(o.collisions for o in outcomes) / len(outcomes),
            "collision_risk": math.fsum(o.collision_risk for o in outcomes) / len(outcomes)}


@dataclass
class EvolveState:
    """What a checkpoint holds."""

    config: EvolveConfig
    es: object                       # cma.CMAEvolutionStrategy
    np_random_state: tuple           # cma samples from numpy's global generator
    generation: int = 0              # generations completed
    rows: list[dict] = field(default_factory=list)
    best: dict | None = None         # {"x": unit vector, "score": {...}, "generation": g}
    wall_s: float = 0.0              # summed over sessions
    evaluations: int = 0
    sessions: list[dict] = field(default_factory=list)
    selection: dict | None = None    # the final choice, once made
    version: int = CHECKPOINT_VERSION
    candidates: list[dict] = field(default_factory=list)   # every candidate flown (CSV rows)
    start_x: list[float] | None = None  # the starting point (unit box), None: the default

    def __setstate__(self, d: dict) -> None:
        """Checkpoints written before a field existed load with that field's default."""
        d.setdefault("candidates", [])
        d.setdefault("start_x", None)
        self.__dict__.update(d)


def start_unit(cfg: EvolveConfig) -> np.ndarray:
    """The starting point: ``cfg.start``'s set (if given) or the hand-tuned default."""
    if cfg.start is None:
        return to_unit(default_params(cfg.algo))

    params = resolve_params(cfg.start)
    if type(params) is not param_class(cfg.algo):
        raise ValueError(f"--start {cfg.start!r} is a parameter set of another algorithm "
                         f"({type(params).__name__}), not {cfg.algo}")
    return np.clip(to_unit(params), 0.0, 1.0)


def new_state(cfg: EvolveConfig) -> EvolveState:
    import cma

    opts = {"bounds": [0.0, 1.0], "popsize": cfg.popsize, "seed": cfg.seed + 1,
            "verbose": -9, "verb_log": 0, "verb_disp": 0,
            "maxiter": 10**9, "tolfun": 0, "tolx": 0, "tolfunhist": 0, "tolstagnation": 10**9,
            "tolflatfitness": 10**9}
    x0 = start_unit(cfg)
    es = cma.CMAEvolutionStrategy(x0.tolist(), cfg.sigma0, opts)
    return EvolveState(config=cfg, es=es, np_random_state=np.random.get_state(),
                       start_x=None if cfg.start is None else x0.tolist())


class _CheckpointUnpickler(pickle.Unpickler):
    """An unpickler that finds the classes of checkpoints from before the package split."""

    def find_class(self, module: str, name: str) -> object:
        return super().find_class(MOVED_MODULES.get(module, module), name)


def load_checkpoint(out: Path) -> EvolveState:
    """The state saved in ``out`` (ValueError if missing or unreadable)."""
    path = out / CHECKPOINT
    if not path.is_file():
        raise ValueError(f"{str(out)!r} holds no evolution checkpoint ({CHECKPOINT})")
    try:
        with open(path, "rb") as fh:
            state = _CheckpointUnpickler(fh).load()
    except Exception as exc:   # any unpickling failure means a corrupt file
        raise ValueError(f"checkpoint {str(path)!r} is corrupt or unreadable: {type(exc).__name__}") from None
    if not isinstance(state, EvolveState) or state.version != CHECKPOINT_VERSION:
        raise ValueError(f"checkpoint {str(path)!r} is not a uavtraffic evolution checkpoint "
                         f"of version {CHECKPOINT_VERSION}")
    if "r_target_m" not in vars(state.config):     # flown before the capture rule was a
        object.__setattr__(state.config, "r_target_m", LEGACY_R_TARGET_M)   # parameter
    for f in fields(EvolveConfig):                 # fields added since: their defaults
        if f.name not in vars(state.config) and f.default is not MISSING:
            object.__setattr__(state.config, f.name, f.default)
    return state


def save_checkpoint(out: Path, state: EvolveState) -> None:
    """Replace the checkpoint atomically (a crash leaves the previous one intact)."""
    state.np_random_state = np.random.get_state()
    tmp = out / (CHECKPOINT + ".tmp")
    with open(tmp, "wb") as fh:
        pickle.dump(state, fh, protocol=pickle.HIGHEST_PROTOCOL)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, out / CHECKPOINT)


def run_generation(state: EvolveState, evaluator: Evaluator,
                   progress: Callable[[int, int], None] | None = None) -> dict:
    """Ask, evaluate, tell: one generation; returns its CSV row."""
    cfg, es = state.config, state.es
    np.random.set_state(state.np_random_state)
    t0 = time.perf_counter()
    xs = [np.asarray(x) for x in es.ask()]
    seeds = eval_seeds(cfg.seed, state.generation, cfg.seeds_per_eval)
    tasks = [c for x in xs for c in sim_configs(cfg, to_params(cfg, x), seeds)]
    per = len(tasks) // len(xs)
    outcomes = evaluator.map(evaluate, tasks,
                             progress=(lambda k: progress(k, len(tasks))) if progress else None)
    scores = [combine(cfg, outcomes[i * per:(i + 1) * per]) for i in range(len(xs))]
    if cfg.constrained:
        costs = con.cost_values(scores, cfg.objective, cfg.bounds)
        top = con.best_index(scores, cfg.objective, cfg.bounds)
    else:                              # the paper's way, bit for bit as it always was
        costs = [-s["fitness"] for s in scores]
        top = int(np.argmax([s["fitness"] for s in scores]))
    es.tell([x.tolist() for x in xs], costs)
    state.np_random_state = np.random.get_state()
    fits = np.array([s["fitness"] for s in scores])
    if state.best is None or (rank_key(cfg, scores[top]) > rank_key(cfg, state.best["score"])
                              if cfg.constrained else fits[top] > state.best["score"]["fitness"]):
        state.best = {"x": xs[top].tolist(), "score": scores[top], "generation": state.generation}
    _keep_candidates(state, xs, scores)
    wall = time.perf_counter() - t0
    state.generation += 1
    state.evaluations += len(xs)
    state.wall_s += wall
    params = to_params(cfg, xs[top])
    row = {"generation": state.generation, "evaluations": state.evaluations,
           "best_fitness": float(fits[top]), "median_fitness": float(np.median(fits)),
           "best_so_far": state.best["score"]["fitness"], "best_v_eff": scores[top]["v_eff"],
           "best_collisions": scores[top]["collisions"], "sigma": float(es.sigma),
           "wall_s": round(wall, 3)}
    if cfg.constrained:
        best = state.best["score"]
        row.update({"objective": cfg.objective, "best_feasible": con.feasible(scores[top], cfg.bounds),
                    "feasible_candidates": sum(con.feasible(s, cfg.bounds) for s in scores),
                    "best_so_far_v_eff": best["v_eff"],
                    "best_so_far_collisions": best["collisions"],
                    "best_so_far_feasible": con.feasible(best, cfg.bounds)})
    row.update({f"p_{k}": getattr(params, k) for k in type(params).evolvable()})
    state.rows.append(row)
    return row


def _keep_candidates(state: EvolveState, xs: list[np.ndarray], scores: list[dict]) -> None:
    """One ``candidates.csv`` row per candidate of the generation just flown."""
    cfg = state.config
    for i, (x, s) in enumerate(zip(xs, scores)):
        params = to_params(cfg, x)
        row = {"generation": state.generation + 1, "candidate": i, "fitness": s["fitness"],
               "v_eff": s["v_eff"], "collisions": s["collisions"],
               "collision_risk": s["collision_risk"]}
        if cfg.constrained:
            row["feasible"] = con.feasible(s, cfg.bounds)
        row.update({f"p_{k}": getattr(params, k) for k in type(params).evolvable()})
        state.candidates.append(row)


def confident_score(score: dict, runs: int) -> dict:
    """``score`` with its mean collisions per run replaced by their upper bound at
    HISTORY_CONFIDENCE (the exact Poisson bound of its ``runs`` runs' events): under a cap,
    the luck of a few seeds then does not make a candidate feasible."""
    from traffic_algos.validation.verdict import poisson_bounds

    events = int(round(score["collisions"] * runs))
    return {**score, "collisions": poisson_bounds(events, HISTORY_CONFIDENCE)[1] / runs}


def history_candidates(state: EvolveState, k: int) -> dict[str, np.ndarray]:
    """The ``k`` best distinct candidates the evolution flew, as points of the unit box:
    constrained, by the objective among those feasible by :func:`confident_score` on their
    own runs; otherwise by F."""
    cfg = state.config
    cls = param_class(cfg.algo)
    lo, hi = cls.bounds()
    runs = cfg.seeds_per_eval * len(cfg.scenarios)
    key = "fitness" if not cfg.constrained else cfg.objective
    rows = sorted((r for r in state.candidates if not cfg.constrained
                   or con.feasible(confident_score(r, runs), cfg.bounds)), key=lambda r: -r[key])
    out: dict[str, np.ndarray] = {}
    for r in rows:
        x = (np.array([r[f"p_{n}"] for n in cls.evolvable()]) - lo) / (hi - lo)
        if len(out) < k and not any(np.allclose(x, y, rtol=0, atol=1e-12) for y in out.values()):
            out[f"history_{len(out) + 1}"] = np.clip(x, 0.0, 1.0)
    return out


def final_selection(state: EvolveState, evaluator: Evaluator) -> dict:
    """Fly the best-ever candidate, the distribution mean, the starting point and
    ``final_history`` candidates of the history on fresh seeds; keep the best (an
    evolution never ships a set worse than where it began)."""
    cfg = state.config
    seeds = final_seeds(cfg.seed, cfg.final_seeds)
    candidates = {"best_ever": np.asarray(state.best["x"]),
                  "mean": np.clip(np.asarray(state.es.mean), 0.0, 1.0),
                  "start": (np.asarray(state.start_x) if state.start_x is not None
                            else to_unit(default_params(cfg.algo))),
                  **history_candidates(state, cfg.final_history)}
    tasks, per = [], None
    for x in candidates.values():
        runs = sim_configs(cfg, to_params(cfg, x), seeds)
        per = len(runs)
        tasks += runs
    outcomes = evaluator.map(evaluate, tasks)
    scored = {name: combine(cfg, outcomes[i * per:(i + 1) * per])
              for i, name in enumerate(candidates)}
    if cfg.constrained:
        winner, sel_extra = _constrained_winner(cfg, scored, per)
    else:
        winner, sel_extra = max(scored, key=lambda k: scored[k]["fitness"]), {}
    return {"chosen": winner, "x": candidates[winner].tolist(), "seeds": seeds, "scores": scored,
            **sel_extra}


def _constrained_winner(cfg: EvolveConfig, scored: dict[str, dict], runs: int) -> tuple[str, dict]:
    """The constrained final choice and what to record of it.  Without ``final_history``:
    the best by the constrained rule (the first of equals, in the order flown).  With it:
    the fastest candidate feasible by :func:`confident_score`, unless that is the start and
    an evolved candidate is feasible by its mean, whose fastest then wins (a start kept
    only for its margin would throw the evolution away)."""
    names, plain = list(scored), list(scored.values())
    feasible = {k: con.feasible(v, cfg.bounds) for k, v in scored.items()}
    if not cfg.final_history:
        return names[con.best_index(plain, cfg.objective, cfg.bounds)], {"feasible": feasible}
    judged = [confident_score(v, runs) for v in plain]
    winner = names[con.best_index(judged, cfg.objective, cfg.bounds)]
    evolved = [k for k in names if k != "start" and feasible[k]]
    if winner == "start" and evolved:
        winner = max(evolved, key=lambda k: scored[k][cfg.objective])
    return winner, {"feasible": feasible,
                    "confident": {k: con.feasible(j, cfg.bounds) for k, j in zip(names, judged)},
                    "feasible_rule": FINAL_RULE}


def write_outputs(out: Path, state: EvolveState, selection: dict | None) -> None:
    """CSV, plot, provenance and (with a selection) the chosen ``params.json``."""
    cfg = state.config
    write_csv(out / CSV_FILE, state.rows)
    write_csv(out / CANDIDATES_FILE, state.candidates)

    plot_fitness(out / PLOT_FILE, state.rows, f"{cfg.algo.upper()} {'+'.join(cfg.scenarios)} "
                 f"{cfg.dim}D, N={cfg.n}, popsize {cfg.popsize}")
    x = selection["x"] if selection else state.best["x"]
    params = to_params(cfg, np.asarray(x))
    tmp = out / (SET_FILE + ".tmp")
    params.save(tmp)
    _stamp_set(tmp, cfg)
    os.replace(tmp, out / SET_FILE)
    prov = provenance_base()
    prov.update({"kind": "cma-es evolution", "config": asdict(cfg),
                 "budget": {"generations": state.generation, "popsize": cfg.popsize,
                            "evaluations": state.evaluations,
                            "runs": state.evaluations * cfg.seeds_per_eval * len(cfg.scenarios)},
                 "seeds": {"cma_seed": cfg.seed + 1,
                           "per_generation": "numpy SeedSequence([seed, generation]), "
                                             f"{cfg.seeds_per_eval} per candidate",
                           "final_selection": selection["seeds"] if selection else None},
                 "fitness": "F (paper eq. 15, A = 2e-6), mean over seeds; "
                            f"{cfg.combine} over scenarios",
                 "objective": objective_text(cfg),
                 "start": cfg.start or "the hand-tuned default",
                 "wall_s": round(state.wall_s, 1), "sessions": state.sessions,
                 "best_ever": state.best, "final_selection": selection,
                 "finished": selection is not None})

    prov.update(label_fields(prov))      # "unimproved" when the start point won the selection
    write_json_atomic(out / PROVENANCE, prov)


def evolved_with(cfg: EvolveConfig) -> dict:
    """What a set was evolved under, stamped into its params.json (``evolved_with``; the
    loader ignores it): the capture rule, the objective and its bounds."""
    return {"r_target_m": cfg.r_target_m, "scenarios": list(cfg.scenarios), "dim": cfg.dim,
            "mfp_m": list(cfg.mfps), "t_del_s": cfg.t_del_s, "objective": cfg.objective,
            "max_collisions": cfg.max_collisions}


def _stamp_set(path: Path, cfg: EvolveConfig) -> None:
    import json

    data = json.loads(path.read_text())
    data["evolved_with"] = evolved_with(cfg)
    path.write_text(json.dumps(data, indent=2) + "\n")


def objective_text(cfg: EvolveConfig) -> dict:
    """What was maximised, under which bounds, by which ranking rule (for provenance)."""
    if not cfg.constrained:
        return {"maximise": "fitness", "bounds": [], "rule": "by F, larger first"}
    return {"maximise": f"mean {cfg.objective} over every run of a candidate",
            "bounds": [b.describe() + " (over every run of a candidate)" for b in cfg.bounds],
            "max_collisions": cfg.max_collisions, "rule": con.RULE,
            "seeds_per_candidate": cfg.seeds_per_eval}


def write_csv(path: Path, rows: list[dict]) -> None:
    if not rows:
        return
    tmp = path.with_suffix(".tmp")
    fields = list(dict.fromkeys(k for r in rows for k in r))   # rows of older sessions may lack columns
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)

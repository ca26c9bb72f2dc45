"""Density scans (the paper's Fig. 5) and the delay study (its Table II) on the fast path.

Both are lists of runs handed to one evaluator (local processes or Dask), aggregated per
point as mean and standard error over seeds 1…K.
"""
from __future__ import annotations

import math
from dataclasses import replace
from typing import Callable, Sequence

import numpy as np

from logs.metrics import fitness
from sitl.radio import RadioParams
from traffic_algos.algorithms.params import AlgoParams
from traffic_algos.experiments.evaluate import Evaluator, RunOutcome, evaluate
from traffic_algos.sim.fastpath import SimConfig
from traffic_algos.sim.scenarios import R_TARGET_M, TRANSIENT_S, Scenario

# Table II of "Self-organized UAV Traffic in Realistic Environments" (IROS 2016), 2D,
# N = 100, as printed: (algo, scenario) -> (MFP m, v_eff at t_del 0 s, at 1 s, their ratio,
# collisions at 0 s, at 1 s, their ratio)
PAPER_TABLE_II: dict[tuple[str, str], tuple[float, ...]] = {
    ("fifo", "random"): (25, 2.04, 1.66, 1.23, 0.65, 3.15, 0.21),
    ("fifo", "star"): (25, 0.70, 0.64, 1.10, 0.80, 1.60, 0.50),
    ("fifo", "edge"): (25, 2.68, 2.33, 1.15, 0.05, 3.40, 0.02),
    ("fifo", "cross"): (55, 1.07, 0.88, 1.22, 0.15, 1.20, 0.13),
    ("fifo", "line"): (110, 1.37, 1.08, 1.27, 0.15, 13.70, 0.01),
    ("cv", "random"): (25, 2.46, 1.92, 1.28, 0.00, 4.30, 0.00),
    ("cv", "star"): (25, 1.10, 0.78, 1.42, 0.25, 2.00, 0.13),
    ("cv", "edge"): (25, 2.77, 2.46, 1.13, 0.00, 1.55, 0.00),
    ("cv", "cross"): (55, 2.95, 2.51, 1.18, 0.00, 2.80, 0.00),
    ("cv", "line"): (110, 3.49, 2.74, 1.27, 0.05, 4.80, 0.01),
}
PAPER_COLUMNS = ("mfp_m", "v_eff_0", "v_eff_1", "v_eff_ratio", "coll_0", "coll_1", "coll_ratio")
PAPER_AVERAGES = {"v_eff_ratio": 1.22, "collision_ratio": 0.10, "decrease": 0.90}
PAPER_V0_M_S = 4.0                      # the paper's preferred speed, in every row
PAPER_N = 100                           # and its fleet size
# the study's situations: each 2D scenario at the paper's density for it (the same MFP for
# both of its algorithms); algorithms the paper did not fly (MVP, plugins) get these rows too
STUDY_SCENARIOS: dict[str, float] = {sc: row[0] for (algo, sc), row in PAPER_TABLE_II.items()
                                     if algo == "cv"}


def parse_mfp_range(text: str) -> list[float]:
    """``START:STOP:STEP`` (inclusive), or a comma list, as MFP values in m."""
    try:
        if ":" in text:
            start, stop, step = (float(x) for x in text.split(":"))
            if not (start > 0 and step > 0 and stop >= start) or not all(map(math.isfinite, (start, stop, step))):
                raise ValueError
            values = list(np.round(np.arange(start, stop + step * 1e-9, step), 9))
        else:
            values = [float(x) for x in text.split(",")]
    except ValueError:
        raise ValueError(f"--mfp {text!r}: expected START:STOP:STEP with 0 < START <= STOP and "
                         f"STEP > 0, or a comma list of positive numbers") from None
    if not values or not all(math.isfinite(v) and v > 0 for v in values):
        raise ValueError(f"--mfp {text!r} names no positive MFP")
    return [float(v) for v in values]


def _stats(values: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error of the mean (NaN-free values only)."""
    v = np.asarray([x for x in values if math.isfinite(x)], dtype=float)
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else 0.0


def aggregate(outcomes: Sequence[RunOutcome], mfp_m: float) -> dict:
    """Mean ± s.e.m. of a point's runs; flux Φ = v_eff/MFP."""
    row: dict = {"runs": len(outcomes)}
    for key in ("v_eff", "collision_risk", "collisions", "fitness", "min_separation", "jammed_share"):
        row[key], row[f"{key}_sem"] = _stats([getattr(o, key) for o in outcomes])
    row["flux"], row["flux_sem"] = row["v_eff"] / mfp_m, row["v_eff_sem"] / mfp_m
    return row


def _config(params: AlgoParams, scenario: str, dim: int, n: int, mfp: float, seed: int,
            t_del_s: float, duration_s: float | None, r_target_m: float = R_TARGET_M) -> SimConfig:
    return SimConfig(scenario=Scenario(scenario, dim=dim, n=n, mfp_m=mfp, r_target_m=r_target_m),
                     params=params,
                     duration_s=duration_s, seed=seed, radio=replace(RadioParams(), t_del_s=t_del_s))


def _run_points(evaluator: Evaluator, points: list[tuple[dict, list[SimConfig]]],
                progress: Callable[[int, int], None] | None) -> list[dict]:
    tasks = [c for _, cfgs in points for c in cfgs]
    outcomes = evaluator.map(evaluate, tasks,
                             progress=(lambda k: progress(k, len(tasks))) if progress else None)
    rows, k = [], 0
    for meta, cfgs in points:
        rows.append({**meta, **aggregate(outcomes[k:k + len(cfgs)], meta["mfp_m"])})
        k += len(cfgs)
    return rows


def density_scan(evaluator: Evaluator, sets: Sequence[tuple[str, AlgoParams]], scenario: str,
                 dim: int, mfps: Sequence[float], seeds: int, n: int = 100, t_del_s: float = 1.0,
                 duration_s: float | None = None,
                 progress: Callable[[int, int], None] | None = None,
                 r_target_m: float = R_TARGET_M) -> list[dict]:
    """v_eff, ψ, Φ (and collisions, F) of every set at every MFP, over seeds 1…K."""
    points = [({"set": name, "algo": p.algo, "scenario": scenario, "dim": dim, "n": n, "mfp_m": m,
                "r_target_m": r_target_m},
               [_config(p, scenario, dim, n, m, s, t_del_s, duration_s, r_target_m)
                for s in range(1, seeds + 1)])
              for name, p in sets for m in mfps]
    return _run_points(evaluator, points, progress)


def delay_study(evaluator: Evaluator, sets: dict[tuple[str, str], tuple[str, AlgoParams]],
                seeds: int, n: int = 100, duration_s: float | None = None,
                progress: Callable[[int, int], None] | None = None,
                r_target_m: float = R_TARGET_M, first_seed: int = 1) -> list[dict]:
    """Table II: each (algo, scenario) row at the scenario's MFP with t_del = 0 s and 1 s,
    over seeds ``first_seed`` … ``first_seed + seeds - 1``; rows of an algorithm the paper
    did not fly carry ``paper`` None."""
    points = []
    for (algo, scenario), (name, params) in sets.items():
        mfp = STUDY_SCENARIOS[scenario]
        for t_del in (0.0, 1.0):
            meta = {"algo": algo, "scenario": scenario, "set": name, "mfp_m": mfp, "t_del_s": t_del}
            points.append((meta, [_config(params, scenario, 2, n, mfp, s, t_del, duration_s,
                                          r_target_m)
                                  for s in range(first_seed, first_seed + seeds)]))
    flat = _run_points(evaluator, points, progress)
    rows = []
    for zero, one, (_, params) in zip(flat[0::2], flat[1::2], sets.values()):
        paper = PAPER_TABLE_II.get((zero["algo"], zero["scenario"]))
        length = duration_s or Scenario(zero["scenario"], dim=2, n=n,
                                        mfp_m=zero["mfp_m"]).duration_s(params.v0_m_s)
        rows.append({"algo": zero["algo"], "scenario": zero["scenario"], "set": zero["set"],
                     "mfp_m": zero["mfp_m"], "r_target_m": r_target_m, "runs": zero["runs"],
                     "n": n, "window_s": length - TRANSIENT_S, "v0_m_s": params.v0_m_s,
                     "seeds": [first_seed, first_seed + seeds - 1],
                     "risk_0": zero["collision_risk"], "risk_1": one["collision_risk"],
                     "fitness_0": zero["fitness"], "fitness_1": one["fitness"],
                     "v_eff_0": zero["v_eff"], "v_eff_1": one["v_eff"],
                     "v_eff_0_sem": zero["v_eff_sem"], "v_eff_1_sem": one["v_eff_sem"],
                     "coll_0": zero["collisions"], "coll_1": one["collisions"],
                     "coll_0_sem": zero["collisions_sem"], "coll_1_sem": one["collisions_sem"],
                     "v_eff_ratio": _ratio(zero["v_eff"], one["v_eff"]),
                     "coll_ratio": _ratio(zero["collisions"], one["collisions"]),
                     "paper": None if paper is None else dict(zip(PAPER_COLUMNS, paper)),
                     "meets_paper_at_1s": None if paper is None else
                     bool(one["v_eff"] >= paper[2] and one["collisions"] <= paper[5])})
    return rows


def collision_seconds(rows: Sequence[dict]) -> float:
    """How long one collision keeps its pair within r_coll, on average (s): ⟨ψ⟩·window·pairs
    per collision, pooled over both delays of every row (NaN without a collision)."""
    close = sum((r["risk_0"] + r["risk_1"]) * r["window_s"] * r["n"] * (r["n"] - 1) / 2
                for r in rows)
    events = sum(r["coll_0"] + r["coll_1"] for r in rows)
    return close / events if events > 0 else math.nan


def paper_fitness(rows: Sequence[dict]) -> float:
    """Add to each row F at t_del 1 s of the means, ours (``f_of_means_1``) and the paper's
    (``paper_f_1``, None without a paper row).  The paper gives collisions per run, not ⟨ψ⟩:
    its ⟨ψ⟩ is taken as its collisions times how long one of ours lasts
    (:func:`collision_seconds` over the rows with a paper row), over its window (full
    length at N = 100, v0 = 4 m/s) and pairs.  F of the means on both sides: the paper's
    per-run figures are not known, and a mean of per-run F would favour ours.  Returns that
    duration (s)."""
    seconds = collision_seconds([r for r in rows if r["paper"] is not None])
    n = PAPER_N
    for r in rows:
        r["f_of_means_1"] = fitness(r["risk_1"], r["v_eff_1"], r["v0_m_s"])
        if r["paper"] is None:
            r["paper_f_1"] = r["meets_paper_f"] = None
            continue
        window = Scenario(r["scenario"], dim=2, n=n, mfp_m=r["mfp_m"]).duration_s(
            PAPER_V0_M_S) - TRANSIENT_S
        risk = r["paper"]["coll_1"] * seconds / (window * n * (n - 1) / 2)
        f = fitness(risk, r["paper"]["v_eff_1"], PAPER_V0_M_S) if math.isfinite(risk) else math.nan
        r["paper_f_1"] = f
        r["meets_paper_f"] = None if math.isnan(f) else bool(r["f_of_means_1"] >= f)
    return seconds


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else math.nan


def averages(rows: Sequence[dict]) -> dict:
    """The table's bottom line as in the paper: mean ratios and the mean collision decrease
    (rows without collisions at 1 s count in the v_eff ratio only).  Pass the rows the
    bottom line is about (the paper's: CV and FIFO; or one algorithm's)."""
    v = [r["v_eff_ratio"] for r in rows if math.isfinite(r["v_eff_ratio"])]
    c = [r["coll_ratio"] for r in rows if math.isfinite(r["coll_ratio"])]
    return {"v_eff_ratio": float(np.mean(v)) if v else math.nan,
            "collision_ratio": float(np.mean(c)) if c else math.nan,
            "decrease": 1.0 - float(np.mean(c)) if c else math.nan,
            "rows_with_collisions_at_1s": len(c)}

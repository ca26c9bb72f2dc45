"""Constrained evolution: ``evolve --objective v_eff --max-collisions C`` and its ranking rule."""
import csv
import json
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

from traffic_algos.experiments import constrained as con
from traffic_algos.experiments.evolve import CHECKPOINT, EvolveConfig

TINY = ["--algo", "fifo", "--scenario", "random", "--n", "16", "--duration", "40",
        "--popsize", "4", "--final-seeds", "3", "--seed", "5", "--workers", "1"]


def _evolve(*args, check=True) -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, "-m", "uavtraffic", "evolve", *args], capture_output=True,
                       text=True, timeout=600)
    if check:
        assert r.returncode == 0, r.stderr
    return r


def _rows(path: Path) -> list[dict]:
    with open(path) as fh:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(fh)]


def test_feasible_ranks_above_infeasible_then_by_excess():
    cap = (con.Bound("collisions", 1.0),)
    scores = [{"v_eff": 3.0, "collisions": 5.0},     # fast, far over the cap
              {"v_eff": 0.5, "collisions": 1.0},     # feasible (on the bound), slow
              {"v_eff": 2.0, "collisions": 1.5},     # just over
              {"v_eff": 1.0, "collisions": 0.0},     # feasible, faster
              {"v_eff": 9.0, "collisions": 1.5}]     # as far over as [2], faster
    assert con.ranking(scores, "v_eff", cap) == [3, 1, 4, 2, 0]
    assert con.best_index(scores, "v_eff", cap) == 3
    costs = con.cost_values(scores, "v_eff", cap)
    assert sorted(range(5), key=costs.__getitem__) == [3, 1, 4, 2, 0]
    assert con.better(scores[1], scores[0], "v_eff", cap)
    assert not con.better(scores[0], scores[1], "v_eff", cap)
    assert con.ranking(scores, "v_eff") == [4, 0, 2, 3, 1]        # no bound: by v_eff alone
    lower = (con.Bound("v_eff", 1.0, upper=False),)
    assert con.feasible(scores[3], lower) and not con.feasible(scores[1], lower)
    with pytest.raises(ValueError, match="no 'collisions'"):
        con.excess({"v_eff": 1.0}, cap)


def test_relative_excess_adds_bounds_of_different_units():
    b = (con.Bound("collisions", 2.0), con.Bound("min_separation", 0.5, upper=False))
    # collisions 1 over a bound of 2 (0.5) + separation 0.25 under a bound of 0.5 (0.25/1)
    assert con.excess({"collisions": 3.0, "min_separation": 0.25}, b) == pytest.approx(0.75)


@pytest.fixture(scope="module")
def capped(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cap") / "ev"
    _evolve(*TINY, "--objective", "v_eff", "--max-collisions", "0.3", "--generations", "3",
            "--out", str(out))
    return out


def test_every_candidate_is_kept_and_each_generation_best_follows_the_rule(capped):
    cands = _rows(capped / "candidates.csv")
    gens = _rows(capped / "generations.csv")
    assert len(cands) == 3 * 4 and [int(r["generation"]) for r in gens] == [1, 2, 3]
    for g in gens:
        mine = [{"v_eff": float(c["v_eff"]), "collisions": float(c["collisions"])}
                for c in cands if c["generation"] == g["generation"]]
        assert sum(c["feasible"] == "True" for c in cands
                   if c["generation"] == g["generation"]) == int(g["feasible_candidates"])
        top = mine[con.best_index(mine, "v_eff", (con.Bound("collisions", 0.3),))]
        assert float(g["best_v_eff"]) == top["v_eff"]
        assert float(g["best_collisions"]) == top["collisions"]
    prov = json.loads((capped / "provenance.json").read_text())
    assert prov["config"]["objective"] == "v_eff" and prov["config"]["max_collisions"] == 0.3
    assert prov["config"]["seeds_per_eval"] == 3             # the constrained default
    assert prov["objective"]["rule"] == con.RULE
    sel = prov["final_selection"]
    assert set(sel["feasible"]) == {"best_ever", "mean", "start"}
    assert len(sel["seeds"]) == 3
    # the chosen one is the best of the three by the rule, on the final seeds
    names = list(sel["scores"])
    assert sel["chosen"] == names[con.best_index([sel["scores"][k] for k in names], "v_eff",
                                                 (con.Bound("collisions", 0.3),))]


def _state_with(candidates: list[dict], cap: float | None):
    from traffic_algos.experiments.evolve import EvolveState
    cfg = EvolveConfig(algo="fifo", scenarios=("random",), seeds_per_eval=3, objective="v_eff",
                       max_collisions=cap)
    return EvolveState(config=cfg, es=None, np_random_state=None, candidates=candidates)


def test_history_candidates_are_the_fastest_that_meet_the_cap_with_confidence():
    """3 runs per candidate, cap 2 per run: 6 events allowed on average, but with 84 %
    confidence (exact Poisson upper bound) only a candidate with at most 3 events qualifies."""
    from traffic_algos.algorithms.params import default_params
    from traffic_algos.experiments.evolve import history_candidates, to_unit
    from traffic_algos.validation.verdict import poisson_bounds
    base = default_params("fifo")
    names = type(base).evolvable()

    def row(v_eff, events, shift):
        p = {f"p_{n}": getattr(base, n) for n in names}
        p[f"p_{names[0]}"] += shift
        return {"v_eff": v_eff, "collisions": events / 3, "fitness": 0.1, **p}
    assert poisson_bounds(3, 0.84)[1] / 3 <= 2.0 < poisson_bounds(4, 0.84)[1] / 3
    rows = [row(3.0, 6, 0.0),      # fastest, feasible on its own seeds, not with confidence
            row(2.5, 3, 0.1), row(2.5, 3, 0.1),      # the same candidate twice: once
            row(2.0, 0, 0.2), row(2.2, 4, 0.3), row(1.0, 0, 0.4)]
    got = history_candidates(_state_with(rows, 2.0), 2)
    assert list(got) == ["history_1", "history_2"]
    from dataclasses import replace
    want = [to_unit(replace(base, **{names[0]: getattr(base, names[0]) + d})) for d in (0.1, 0.2)]
    for x, w in zip(got.values(), want):
        assert x == pytest.approx(w, abs=1e-12)
    assert history_candidates(_state_with(rows, 2.0), 0) == {}
    assert len(history_candidates(_state_with(rows, 2.0), 10)) == 3   # all that qualify


def test_the_final_choice_prefers_a_margin_but_not_the_start_alone_for_it():
    """20 final runs, cap 4.3 per run: 3.6 per run (72 events) is under the cap at 84 %
    confidence, 3.95 (79) only by its mean."""
    from traffic_algos.experiments.evolve import _constrained_winner
    cfg = EvolveConfig(algo="cv", scenarios=("random",), seeds_per_eval=3, objective="v_eff",
                       max_collisions=4.3, final_history=5)

    def pick(**scores):
        return _constrained_winner(cfg, {k: {"v_eff": v, "collisions": c} for k, (v, c) in scores.items()},
                                   20)[0]
    # the margin wins over a faster candidate that meets the cap only by its mean
    assert pick(best_ever=(2.12, 3.95), mean=(2.10, 3.6), start=(1.8, 0.8)) == "mean"
    # only the start has the margin: the fastest evolved candidate meeting the cap wins
    assert pick(best_ever=(2.12, 5.0), mean=(2.08, 3.95), start=(1.8, 0.8), history_1=(2.09, 4.2)) \
        == "history_1"
    assert pick(best_ever=(2.12, 5.0), mean=(2.08, 4.5), start=(1.8, 0.8)) == "start"   # none does
    plain = EvolveConfig(algo="cv", scenarios=("random",), seeds_per_eval=3, objective="v_eff",
                         max_collisions=4.3)
    assert _constrained_winner(plain, {"mean": {"v_eff": 2.1, "collisions": 4.2},
                                       "start": {"v_eff": 1.8, "collisions": 0.8}}, 20)[0] == "mean"


def test_final_history_joins_the_final_choice(capped, tmp_path):
    out = tmp_path / "h"
    _evolve(*TINY, "--objective", "v_eff", "--max-collisions", "0.3", "--generations", "3",
            "--final-history", "2", "--out", str(out))
    sel = json.loads((out / "provenance.json").read_text())["final_selection"]
    assert set(sel["scores"]) <= {"best_ever", "mean", "start", "history_1", "history_2"}
    assert {"best_ever", "mean", "start"} <= set(sel["scores"])
    from traffic_algos.experiments.evolve import confident_score
    names = list(sel["scores"])
    cap = (con.Bound("collisions", 0.3),)
    judged = [confident_score(sel["scores"][k], 3) for k in names]     # 3 final seeds
    assert sel["confident"] == {k: con.feasible(j, cap) for k, j in zip(names, judged)}
    assert sel["feasible"] == {k: con.feasible(sel["scores"][k], cap) for k in names}
    want = names[con.best_index(judged, "v_eff", cap)]
    evolved = [k for k in names if k != "start" and sel["feasible"][k]]
    if want == "start" and evolved:       # a start kept for its margin alone gives way
        want = max(evolved, key=lambda k: sel["scores"][k]["v_eff"])
    assert sel["chosen"] == want and "upper bound" in sel["feasible_rule"]
    assert _rows(out / "generations.csv") == _rows(capped / "generations.csv")   # search unchanged


def test_constrained_resume_continues_bit_for_bit(capped, tmp_path):
    part = tmp_path / "part"
    _evolve(*TINY, "--objective", "v_eff", "--max-collisions", "0.3", "--generations", "1",
            "--out", str(part))
    # a checkpoint of an older version (no per-candidate list) still resumes
    state = pickle.loads((part / CHECKPOINT).read_bytes())
    del state.__dict__["candidates"]
    (part / CHECKPOINT).write_bytes(pickle.dumps(state))
    _evolve("--resume", str(part), "--generations", "3")
    assert _rows(part / "generations.csv") == _rows(capped / "generations.csv")
    assert (part / "params.json").read_text() == (capped / "params.json").read_text()
    assert len(_rows(part / "candidates.csv")) == 2 * 4       # kept from the resume on
    r = _evolve("--resume", str(part), "--max-collisions", "1", check=False)
    assert r.returncode == 2 and "differs in: max_collisions" in r.stderr


@pytest.mark.parametrize("args, message", [
    (["--objective", "v_eff", "--seeds-per-eval", "2"], ">= 3 seeds per candidate; got --seeds-per-eval 2"),
    (["--max-collisions", "1", "--final-seeds", "1"], ">= 3 seeds per candidate; got --final-seeds 1"),
    (["--max-collisions", "-0.5"], "--max-collisions: must be >= 0"),
    (["--objective", "speed"], "invalid choice: 'speed'"),
    (["--start", "cv-2d-random", "--objective", "v_eff"], "another algorithm"),
])
def test_bad_input_is_one_line_exit_2(tmp_path, args, message):
    r = _evolve("--algo", "fifo", "--scenario", "random", *args, "--out", str(tmp_path / "x"),
                check=False)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "x" / CHECKPOINT).exists()


def test_config_identity_and_defaults():
    cfg = EvolveConfig(algo="cv", scenarios=("random",))
    assert not cfg.constrained and cfg.bounds == ()
    c2 = EvolveConfig(algo="cv", scenarios=("random",), objective="v_eff", max_collisions=2.0,
                      seeds_per_eval=3)
    assert c2.constrained and c2.identity()["max_collisions"] == 2.0

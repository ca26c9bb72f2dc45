"""scripts/evolve_shipped.py --tableii: the ten constrained evolutions and their shipping rule."""
import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("evolve_shipped", ROOT / "scripts" / "evolve_shipped.py")
es = importlib.util.module_from_spec(spec)
spec.loader.exec_module(es)


def test_tableii_sets_are_the_papers_ten_rows_with_its_collisions():
    caps = es.tableii_caps()
    assert len(caps) == 10 and caps["cv-2d-star-tableii"] == 2.0 and caps["fifo-2d-line-tableii"] == 13.7
    rows = {name: (algo, sc, dim, mfp) for name, algo, sc, dim, mfp in es.names(None, tableii=True)}
    assert rows["fifo-2d-cross-tableii"] == ("fifo", "cross", 2, 55)
    assert rows["cv-2d-line-tableii"] == ("cv", "line", 2, 110)


def _prov(folder: Path, v_eff: float, coll: float, cap: float) -> None:
    folder.mkdir(parents=True)
    (folder / "provenance.json").write_text(json.dumps({
        "config": {"objective": "v_eff", "max_collisions": cap},
        "final_selection": {"chosen": "mean", "scores": {"mean": {"v_eff": v_eff, "collisions": coll}}}}))


def test_shipping_compares_by_the_constrained_rule(tmp_path):
    _prov(tmp_path / "fast_infeasible", 3.0, 5.0, 2.0)
    _prov(tmp_path / "slow_feasible", 1.0, 1.0, 2.0)
    _prov(tmp_path / "faster_feasible", 1.5, 2.0, 2.0)
    key = {d: es.chosen_key(tmp_path / d) for d in ("fast_infeasible", "slow_feasible", "faster_feasible")}
    assert key["slow_feasible"] > key["fast_infeasible"]
    assert key["faster_feasible"] > key["slow_feasible"]
    assert es.chosen_key(tmp_path / "missing") is None


def test_until_past_midnight_is_tomorrow_not_already_past():
    from datetime import datetime, timezone
    evening = datetime(2026, 12, 23, 21, 55, tzinfo=timezone.utc)
    assert es.deadline("00:15", evening) == datetime(2026, 12, 24, 0, 15, tzinfo=timezone.utc)
    assert es.deadline("23:00", evening) == datetime(2026, 12, 23, 23, 0, tzinfo=timezone.utc)
    assert es.deadline(None, evening) is None and not es.past(None)


def test_a_malformed_until_is_one_line_and_exit_2():
    import subprocess
    import sys
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "evolve_shipped.py"), "--until", "25h",
                        "--only", "none"], capture_output=True, text=True, timeout=60)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "--until wants HH:MM" in lines[0], r.stderr


def _history(folder: Path, medians: list[float]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    rows = ["generation,median_fitness"] + [f"{g + 1},{m}" for g, m in enumerate(medians)]
    (folder / "generations.csv").write_text("\n".join(rows) + "\n")
    return folder


def test_convergence_compares_the_last_ten_generations_median_with_the_ten_before():
    from traffic_algos.experiments.convergence import convergence, converged
    assert convergence([0.5] * 19) is None and not converged([0.5] * 19)
    flat = [0.50] * 10 + [0.51] * 10
    assert abs(convergence(flat) - 0.02) < 1e-12 and converged(flat)
    rising = [0.50] * 10 + [0.51] * 9 + [0.9]     # the median, not the mean: one outlier is not
    assert converged(rising)                         # enough to call it rising
    assert not converged([0.50] * 10 + [0.52] * 4 + [0.53] * 6)
    assert not converged([0.50] * 10 + [0.48] * 10)  # falling by 4 % is not converged either
    assert not converged([0.0] * 10 + [0.1] * 10)


def test_goal_caps_at_the_budget_and_goes_past_it_only_until_converged(tmp_path):
    fresh = tmp_path / "fresh"
    assert es.goal(fresh, 5, 167, None) == 5
    assert es.goal(fresh, 170, 167, None) == 167                 # the last round stops at 167
    flat = _history(tmp_path / "flat", [0.5] * 167)
    rising = _history(tmp_path / "rising", [0.5] * 157 + [0.6] * 10)
    assert es.goal(flat, 170, 167, 300) is None                  # converged: done at the budget
    assert es.goal(rising, 170, 167, None) is None               # no --converge-limit
    assert es.goal(rising, 170, 167, 300) == 170
    assert es.goal(rising, 305, 167, 300) == 300
    assert es.goal(_history(tmp_path / "short", [0.5] * 100), 170, 167, 300) == 167


def test_tableii_with_a_converge_limit_is_refused():
    import subprocess
    import sys
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "evolve_shipped.py"), "--tableii",
                        "--seeds-per-eval", "3", "--max-generations", "50", "--converge-limit", "80",
                        "--only", "none"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--tableii evolutions have a fixed budget" in r.stderr, r.stderr


def test_the_budgets_last_round_hands_convergence_to_evolve(tmp_path, monkeypatch):
    import argparse
    calls = []
    def run(cmd, check):
        calls.append(cmd)
        return es.subprocess.CompletedProcess(cmd, 0)
    monkeypatch.setattr(es.subprocess, "run", run)
    _history(tmp_path / "cv-2d-star", [0.5] * 157 + [0.6] * 10)   # at the budget, rising
    (tmp_path / "cv-2d-star" / "checkpoint.pkl").write_bytes(b"")
    args = argparse.Namespace(only="cv-2d-star,cv-2d-random", tableii=False, until=None,
                              dir=tmp_path, max_generations=167, converge_limit=300, workers=2,
                              final_history=None, final_seeds=None, popsize=20, seeds_per_eval=3)
    assert es.evolve_round(args, 5)
    fresh, = calls                                # the new set steps to 5; the other waits
    assert fresh[fresh.index("--generations") + 1] == "5" and "--converge-limit" not in fresh
    calls.clear()
    assert es.evolve_round(args, 334)
    star, random = calls
    for cmd in (star, random):                    # both end in one call that runs to convergence
        assert cmd[cmd.index("--generations") + 1] == "167"
        assert cmd[cmd.index("--converge-limit") + 1] == "300"
    assert "--resume" in star and "--resume" not in random


def test_an_evolution_that_refuses_its_input_stops_the_driver(tmp_path):
    """A corrupt checkpoint is refused (exit 2) every time: the driver says so once and stops,
    instead of starting the same evolution again every round."""
    import subprocess
    import sys
    _history(tmp_path / "cv-2d-star", [0.5] * 3)
    (tmp_path / "cv-2d-star" / "checkpoint.pkl").write_bytes(b"not a checkpoint")
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "evolve_shipped.py"), "--dir",
                        str(tmp_path), "--only", "cv-2d-star", "--step", "5", "--max-generations",
                        "20"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert r.stdout.count("cv-2d-star -> generation") == 1, r.stdout
    assert r.stderr.strip().splitlines()[-1] == (
        "evolve_shipped: cv-2d-star: evolve exited with status 2; stopping"), r.stderr


def test_reselect_stops_at_the_first_evolve_that_fails(tmp_path, monkeypatch, capsys):
    """--reselect runs evolve through the same guard as the rounds: a failing child stops it
    with that child's status instead of going on to the next set."""
    import argparse
    from traffic_algos.experiments.evolve import EvolveConfig, EvolveState, save_checkpoint
    calls = []
    def run(cmd, check):
        calls.append(cmd)
        return es.subprocess.CompletedProcess(cmd, 2)
    monkeypatch.setattr(es.subprocess, "run", run)
    for name in ("cv-2d-star", "cv-2d-random"):
        (tmp_path / name).mkdir()
        save_checkpoint(tmp_path / name, EvolveState(config=EvolveConfig(algo="cv", scenarios=("star",)),
                                                     es=None, np_random_state=None, candidates=[]))
    args = argparse.Namespace(only="cv-2d-star,cv-2d-random", tableii=False, dir=tmp_path,
                              workers=1, final_history=None, final_seeds=None)
    with pytest.raises(SystemExit) as stop:
        es.reselect(args)
    assert stop.value.code == 2 and len(calls) == 1 and "--resume" in calls[0]
    first = Path(calls[0][calls[0].index("--resume") + 1]).name
    assert capsys.readouterr().err.strip() == (
        f"evolve_shipped: {first}: evolve exited with status 2; stopping")


def _finished(folder: Path, fitness: float, r_target_m: float | None, note: str | None = None,
              rule: str | None = None) -> None:
    folder.mkdir(parents=True)
    cfg = {} if r_target_m is None else {"r_target_m": r_target_m}
    prov = {"config": cfg, "final_selection": {"chosen": "mean", "scores": {"mean": {"fitness": fitness}}}}
    if rule:
        prov["final_selection"]["feasible_rule"] = rule
    if note:
        prov["note"] = note
    (folder / "provenance.json").write_text(json.dumps(prov))
    (folder / "params.json").write_text(json.dumps({"fitness": fitness}))


def test_shipping_replaces_a_set_evolved_under_another_model_even_if_it_scored_higher(
        tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(es, "PARAMSETS", tmp_path / "pkg")
    monkeypatch.setattr(es, "names", lambda only, tableii=False: [(n, "", "", 2, 25) for n in "abcde"])
    src = tmp_path / "evo"
    for name, shipped in (("a", (0.9, None, None)), ("b", (0.9, 10.0, "old controller")),
                          ("c", (0.9, 10.0, None)), ("d", (0.1, 10.0, None)), ("e", (0.9, 10.0, None))):
        _finished(tmp_path / "pkg" / name, *shipped)
        _finished(src / name, 0.5, 10.0, rule="confident" if name == "e" else None)
    es.ship(src)
    fit = {n: json.loads((tmp_path / "pkg" / n / "params.json").read_text())["fitness"] for n in "abcde"}
    assert fit == {"a": 0.5, "b": 0.5, "c": 0.9, "d": 0.5, "e": 0.5}
    out = capsys.readouterr().out
    assert "replacing a: it was evolved under r_target 5 m" in out
    assert "replacing b: its provenance notes: old controller" in out and "kept c" in out
    assert "replacing e: its final choice was made by another rule" in out
    shipped = json.loads((tmp_path / "pkg" / "a" / "provenance.json").read_text())
    assert shipped["history"] == str((src / "a").resolve())     # where its history stays
    _finished(src / "f", 0.5, 10.0)
    _finished(tmp_path / "pkg" / "f", 0.1, 10.0)
    monkeypatch.setattr(es, "names", lambda only, tableii=False: [(n, "", "", 2, 25) for n in
                                                                  (only or "f").split(",")])
    es.ship(src, only="a")                       # --only: the others stay as they were
    assert json.loads((tmp_path / "pkg" / "f" / "params.json").read_text())["fitness"] == 0.1


def test_selection_flags_pass_only_what_was_given():
    import argparse
    assert es.selection_flags(argparse.Namespace(final_history=None, final_seeds=None)) == []
    assert es.selection_flags(argparse.Namespace(final_history=5, final_seeds=20)) == [
        "--final-history", "5", "--final-seeds", "20"]

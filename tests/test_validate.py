"""Pre-flight validation: profiles, statistics, verdicts of real fast-path flights, and
`uavtraffic validate` end to end (in-the-loop flights over loopback UDP, report, JUnit).

Fleets are small and flights short; the full default profile is bench/validate.py's job.
"""
from __future__ import annotations

import json
import subprocess
import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from conftest import UAV
from logs.reader import read_run
from traffic_algos.algorithms.params import default_params
from traffic_algos.experiments.evaluate import DaskEvaluator, LocalEvaluator
from traffic_algos.validation import verdict as vd
from traffic_algos.validation.profile import field_table, load_profile
from traffic_algos.validation.report import case_dict
from traffic_algos.validation.validate import CASES, case_specs, run_fast_cases, seeds_of

PY = UAV
CV = str(Path(__file__).parent.parent / "traffic_algos" / "paramsets" / "cv_default.json")


def _nominal(profile):
    return [s for s in case_specs(profile) if s.case == "nominal"]


# ------------------------------------------------------------------ statistics
def test_poisson_and_clopper_pearson_bounds():
    assert vd.poisson_bounds(0, 0.95) == pytest.approx((0.0, 2.9957), abs=1e-4)   # "rule of three"
    lo, up = vd.poisson_bounds(10, 0.95)
    assert lo == pytest.approx(5.4254, abs=1e-3) and up == pytest.approx(16.962, abs=1e-3)
    assert vd._cp(0, 100, 0.95)[1] == pytest.approx(1 - 0.05 ** (1 / 100))


def test_collision_verdicts_and_seeds_needed():
    # 0 events in 1 h: upper bound 3.0/h
    assert vd.collision_rate(0, 1.0, 4, 5.0, 0.95).verdict == vd.PASS
    assert vd.collision_rate(100, 1.0, 4, 5.0, 0.95).verdict == vd.FAIL
    c = vd.collision_rate(3, 1.0, 4, 5.0, 0.95)            # rate 3/h, bound 7.75/h
    assert c.verdict == vd.INCONCLUSIVE and c.seeds_needed > 4
    k = c.seeds_needed                                      # at the same rate that many decide
    assert vd.collision_rate(round(3 * k / 4), k / 4, k, 5.0, 0.95).verdict == vd.PASS


def test_mean_verdicts_need_a_spread():
    x = np.array([1.5, 1.6, 1.55, 1.45])
    assert vd.mean_at_least(x, 1.0, 0.95, "v_eff", "m/s").verdict == vd.PASS
    assert vd.mean_at_least(x, 2.0, 0.95, "v_eff", "m/s").verdict == vd.FAIL
    one = vd.mean_at_least(x[:1], 1.0, 0.95, "v_eff", "m/s")
    assert one.verdict == vd.INCONCLUSIVE and one.seeds_needed == 2


# ------------------------------------------------------------------ profiles
def test_built_in_profiles_load_and_cover_every_case():
    for name in ("default", "strict"):
        p = load_profile(name)
        assert p.name == name and 0.5 < p.confidence < 1
        assert {s.case for s in case_specs(p)} == {c for c, _ in CASES}
    assert len(case_specs(load_profile("strict"))) == 2 * len(CASES)       # two scenarios
    assert any(k == "acceptance.max_collisions_per_flight_hour" for k, _, _ in field_table())


def test_user_profile_takes_defaults_and_arena_form(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[fleet]\nn = 16\narena_m = 120.0\n")
    p = load_profile(f)
    assert p.n == 16 and p.mfp_m is None and p.mfp_for() == pytest.approx(30.0)
    assert p.seeds == load_profile("default").seeds


@pytest.mark.parametrize("body, named", [
    ("[acceptance]\nmax_colisions_per_flight_hour = 1.0\n", "acceptance.max_colisions_per_flight_hour"),
    ("[fleet]\nn = 'twenty'\n", "fleet.n"),
    ("[acceptance]\nconfidence = 1.5\n", "acceptance.confidence"),
    ("[acceptance]\nmin_separation_m = -1\n", "acceptance.min_separation_m"),
    ("[acceptence]\nconfidence = 0.9\n", "acceptence"),
    ("[radio]\nt_del_s = 0.3\n", "radio.t_del_s"),
])
def test_bad_profile_is_refused_naming_the_field(tmp_path, body, named):
    f = tmp_path / "bad.toml"
    f.write_text(body)
    with pytest.raises(ValueError, match=named.replace(".", r"\.")):
        load_profile(f)


# ------------------------------------------------------------------ verdicts of real flights
def test_bad_set_without_repulsion_fails_on_collisions():
    prof = replace(load_profile("default"), seeds=6)
    bad = replace(default_params("cv"), v_rep_m_s=0.0)
    (res,) = run_fast_cases(prof, bad, LocalEvaluator(1), seeds_of(prof), specs=_nominal(prof))
    coll = res.criteria[0]
    assert res.verdict == vd.FAIL and coll.name == "collision rate" and coll.verdict == vd.FAIL
    assert coll.bound > prof.max_collisions_per_flight_hour


@pytest.mark.slow
def test_default_set_on_the_default_profile_fails_only_on_close_passes():
    """Every case of the default profile, its seeds and thresholds (the in-the-loop part
    is the CLI test's and bench/validate.py's).  The hand-tuned CV set passes all but the
    doubled delay and the non-cooperative traffic, and those only on their tail: about one
    flight in three has a pair pass closer than 1 m although the collision rate passes and
    the mean per-flight minimum (the old criterion) would have cleared 1 m comfortably;
    doubled GPS noise has one such flight in 32, too few to decide either way."""
    prof = load_profile("default")
    results = run_fast_cases(prof, default_params("cv"), LocalEvaluator(1), seeds_of(prof))
    assert len(results) == len(CASES)
    bad = {r.spec.key: [(c.name, c.verdict) for c in r.criteria if c.verdict != vd.PASS]
           for r in results if r.verdict != vd.PASS}
    assert bad == {"delay_x2": [("minimum separation", vd.FAIL)],
                   "non_cooperative": [("minimum separation", vd.FAIL)],
                   "gps_noise_x2": [("minimum separation", vd.INCONCLUSIVE)]}
    for r in results:
        if r.verdict == vd.FAIL:
            sep = r.criteria[1]
            mins = np.array([min(f.min_separation_m, 12.0) for f in r.flights])
            assert sep.worst < 0.5 and sep.observed > prof.max_share_below_min_separation
            assert vd.mean_at_least(mins, prof.min_separation_m, prof.confidence, "m", "m").verdict == vd.PASS


def test_two_seeds_of_a_borderline_set_are_inconclusive():
    prof = load_profile("default")
    weak = replace(default_params("cv"), v_rep_m_s=5.0)      # ~4 collisions per flight-hour
    (res,) = run_fast_cases(prof, weak, LocalEvaluator(1), seeds_of(prof, 2), specs=_nominal(prof))
    assert res.verdict == vd.INCONCLUSIVE
    assert res.seeds_needed is not None and res.seeds_needed > 2


def test_verdict_identical_with_one_and_two_workers_and_dask():
    import distributed   # part of the test extra: the Dask path is always tested

    prof = replace(load_profile("default"), n=10, flight_s=60.0, seeds=4, companion_lost_at_s=40.0)
    specs = [s for s in case_specs(prof) if s.case in ("nominal", "delay_x2", "non_cooperative")]

    def judged(ev):
        try:
            res = run_fast_cases(prof, default_params("fifo"), ev, seeds_of(prof), specs=specs)
        finally:
            ev.close()
        return [case_dict(r) for r in res]

    one, two = judged(LocalEvaluator(1)), judged(LocalEvaluator(2))
    assert one == two
    assert any(f["collisions"] for c in one for f in c["flights"])      # something to compare
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        assert judged(DaskEvaluator(cluster.scheduler_address)) == one


# ------------------------------------------------------------------ the command
TINY = """
[profile]
name = "tiny"
[fleet]
n = 6
mfp_m = 30.0
flight_s = 50.0
r_target_m = 4.0
[runs]
seeds = 3
loop_seeds = 1
companion_lost_at_s = 36.0
"""


def _validate(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(PY + ["validate", *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
def test_validate_end_to_end_with_a_companion_really_lost(tmp_path):
    prof = tmp_path / "tiny.toml"
    prof.write_text(TINY)
    report = tmp_path / "report"
    report.mkdir()
    (report / "old.txt").write_text("an earlier report")
    junit = tmp_path / "ci" / "validate.xml"
    p = _validate(CV, "--profile", str(prof), "--report", str(report), "--junit", str(junit),
                  "--workers", "2", "--json")
    assert p.returncode in (0, 1), p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    summ = json.loads((report / "summary.json").read_text())
    assert (out["verdict"] == "PASS") == (p.returncode == 0) and out["verdict"] == summ["verdict"]
    # replaced whole: the old content is gone, no temporary directory is left behind
    assert not (report / "old.txt").exists()
    assert [d.name for d in tmp_path.iterdir() if d.name.startswith(".")] == []
    md = (report / "report.md").read_text()
    lines = md.splitlines()
    assert lines[0].startswith("# Pre-flight validation") and lines[2].startswith("| case | verdict")
    # the verdict table comes first; then one plain sentence per criterion
    set_line = next(ln for ln in lines if ln.startswith("Parameter set"))
    # TINY has no description: the set's line ends with the profile's name, no dangling dash
    assert set_line.endswith("against profile **tiny**"), set_line
    assert "bound of the collision rate:" in md and "flights would decide" in md
    assert (report / "plots" / "margins.png").stat().st_size > 1000
    assert len(list((report / "plots").glob("*.png"))) == len(CASES) + 1
    # JUnit: one testcase per case, failures = the cases that did not pass
    root = ET.parse(junit).getroot()
    cases = root.findall(".//testcase")
    assert len(cases) == len(CASES) == int(root.find("testsuite").get("tests"))
    not_passed = [c["key"] for c in summ["cases"] if c["verdict"] != "PASS"]
    assert sorted(tc.get("name") for tc in cases if tc.find("failure") is not None) == sorted(not_passed)
    # the nominal case flew in the loop and was compared with the fast path
    nominal = next(c for c in summ["cases"] if c["case"] == "nominal")
    assert "agreement" in nominal["loop"] and nominal["loop"]["flights"][0]["seed"] == summ["seeds"][0]
    # one loop seed: the agreement is a bound too, and one seed cannot PASS it
    agr = {c["name"]: c for c in nominal["agreement"]}
    assert agr["paths agree: v_eff"]["verdict"] in ("INCONCLUSIVE", "FAIL")
    if agr["paths agree: v_eff"]["verdict"] == "FAIL":      # only when far outside one flight's spread
        assert abs(agr["paths agree: v_eff"]["observed"]) > 0.6
    assert not any("paths disagree" in f for f in nominal["failures"])
    # the profile's capture radius reached both paths: the loop's log records what it flew
    nom_log = read_run(report / "evidence" / nominal["loop"]["flights"][0]["log_file"])
    assert nom_log.config["r_target_m"] == 4.0
    # the companion-lost case really lost a companion in the loop: the log shows the failsafe
    lost = next(c for c in summ["cases"] if c["case"] == "companion_lost")
    flight = lost["loop"]["flights"][0]
    assert flight["losses"]["companions"] == [0]
    run = read_run(report / "evidence" / flight["log_file"])
    fs = [e for e in run.events if e["kind"] == "failsafe" and e["vehicle"] == 0]
    fault_at = flight["t0_s"] + 36.0
    assert fs and fault_at <= fs[0]["t_s"] <= fault_at + 3.0
    held = run.times_s > fs[0]["t_s"] + 5.0
    assert np.linalg.norm(run.vel_ned_m_s[held, 0, :2], axis=1).mean() < 1.0     # PX4 Hold
    assert not any("companion not lost" in f for f in lost["failures"])
    # the loop's own logs, judged again as flights already flown: each stands for its case
    logs = sorted(str(x) for x in (report / "evidence").glob("*.mcap"))
    again = tmp_path / "again"
    p2 = _validate("--logs", *logs, "--profile", str(prof), "--report", str(again), "--json")
    assert p2.returncode in (0, 1), p2.stderr
    s2 = json.loads((again / "summary.json").read_text())
    assert sorted(s2["stands_for"]) == ["companion_lost", "nominal"] and s2["assumed_nominal"] == []
    assert s2["cases"][0]["flights"][0]["collisions"] == nominal["loop"]["flights"][0]["collisions"]
    # the command with --workers 2 judged the fast path exactly as one in-process worker does
    mine = run_fast_cases(load_profile(prof), default_params("cv"), LocalEvaluator(1),
                          seeds_of(load_profile(prof)))
    for c, r in zip(summ["cases"], mine):
        d = json.loads(json.dumps(case_dict(r)))
        assert c["criteria"] == d["criteria"] and c["flights"] == d["flights"]
        if not c["loop"]:
            assert c["verdict"] == d["verdict"]


@pytest.mark.parametrize("args, says", [
    (["no-such-set.json"], "cannot read parameter file"),
    ([CV, "--profile", "nonesuch"], "no profile file or built-in profile"),
    ([CV, "--seeds", "0"], "must be at least 1"),
    ([CV, "--cluster", "tcp://127.0.0.1:9"], "cannot reach the Dask scheduler"),
    ([CV, "--r-target", "0"], "must be a positive number"),
    ([CV, "--r-target", "500"], "larger than the arena"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, says):
    report = tmp_path / "r"
    report.mkdir()
    (report / "keep.txt").write_text("x")
    p = _validate(*args, "--report", str(report), timeout=120)
    assert p.returncode == 2, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and says in p.stderr and "Traceback" not in p.stderr
    assert (report / "keep.txt").read_text() == "x" and sorted(x.name for x in tmp_path.iterdir()) == ["r"]


def test_typo_in_profile_file_is_refused_by_the_command(tmp_path):
    f = tmp_path / "typo.toml"
    f.write_text("[acceptance]\nmin_sepration_m = 2.0\n")
    p = _validate(CV, "--profile", str(f), "--report", str(tmp_path / "r"))
    assert p.returncode == 2
    assert "acceptance.min_sepration_m" in p.stderr and "did you mean acceptance.min_separation_m" in p.stderr
    assert not (tmp_path / "r").exists()


def test_threshold_out_of_range_is_refused_by_the_command(tmp_path):
    f = tmp_path / "range.toml"
    f.write_text("[acceptance]\nmax_jammed_share = 1.5\n")
    p = _validate(CV, "--profile", str(f), "--report", str(tmp_path / "r"))
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1
    assert "acceptance.max_jammed_share = 1.5 is out of range [0, 1]" in p.stderr


# ------------------------------------------------------------------ profiles checked before flying
@pytest.mark.parametrize("body, says", [
    ("[fleet]\nn = 1001\n", "fleet.n = 1001 is out of range [2, 1000]"),
    ("[radio]\nf_s_hz = 10.0\nt_del_s = 1.0\n", "radio.f_s_hz = 10: the in-the-loop flights run the companions at 5 Hz"),
    ("[fleet]\nflight_s = 35.0\n[runs]\ncompanion_lost_at_s = 20.0\n", "statistics need at least 10 s"),
    ("[acceptance]\nmin_separation_m = 15.0\n", "measured only below 12 m"),
    ("[acceptance]\nmax_share_below_min_separation = 0.0\n", "can never PASS"),
    ("[fleet]\nmfp_m = 4.0\n", "cannot fly on the fast path: cannot place 20 agents"),
    ("[acceptance]\nmin_v_eff_m_s = 15.0\n", "exceeds the cruise speed"),
    ("[fleet]\nr_target_m = 0.0\n", "fleet.r_target_m = 0.0 is out of range"),
])
def test_infeasible_profile_is_refused_before_anything_flies(tmp_path, body, says):
    f = tmp_path / "p.toml"
    f.write_text(body)
    p = _validate(CV, "--profile", str(f), "--report", str(tmp_path / "r"), timeout=120)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert says in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "r").exists() and sorted(x.name for x in tmp_path.iterdir()) == ["p.toml"]


def test_r_target_reaches_the_fast_path_and_the_loop(tmp_path):
    from traffic_algos.validation.loop import run_spec
    from traffic_algos.validation.validate import case_config

    f = tmp_path / "p.toml"
    f.write_text("[fleet]\nr_target_m = 3.5\n")
    prof = load_profile(f)
    assert prof.r_target_m == 3.5 and load_profile("default").r_target_m == 10.0
    for spec in case_specs(prof):
        assert case_config(prof, default_params("cv"), spec, 1).scenario.r_target_m == 3.5
    spec = run_spec(prof, default_params("cv"), tmp_path / "p.json", "", 1, tmp_path / "x.mcap", 21000)
    assert spec.world.r_target_m == 3.5


def test_attainability_is_noted_not_refused():
    from traffic_algos.validation.validate import attainable

    assert attainable(load_profile("default")) == []
    few = replace(load_profile("default"), seeds=3)
    notes = attainable(few)
    assert any("minimum separation cannot PASS" in n and "29 seeds could" in n for n in notes)


# ------------------------------------------------------------------ flights already flown
def _sim_log(path: Path, *flags: str) -> Path:
    p = subprocess.run(PY + ["sim", "--n", "6", "--duration", "50", "--params", CV, "--r-target", "4",
                             "--log", str(path), "--json", *flags], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    return path


@pytest.mark.slow
def test_validate_logs_judges_flown_flights_and_names_their_cases(tmp_path):
    prof = tmp_path / "tiny.toml"
    prof.write_text(TINY)
    logs = [_sim_log(tmp_path / f"n{s}.mcap", "--mfp", "30", "--seed", str(s), "--duration", str(48 + 2 * s))
            for s in (1, 2)]                       # lengths within 10 % of the profile's 50 s
    logs.append(_sim_log(tmp_path / "dense.mcap", "--mfp", repr(30.0 / 1.5 ** 0.5), "--seed", "3"))
    logs.append(_sim_log(tmp_path / "slow.mcap", "--mfp", "30", "--t-del", "2", "--seed", "4"))
    report = tmp_path / "rep"
    p = _validate("--logs", *map(str, logs), "--profile", str(prof), "--report", str(report), "--json")
    assert p.returncode in (0, 1), p.stderr
    summ = json.loads((report / "summary.json").read_text())
    assert summ["stands_for"] == {"nominal": [str(logs[0]), str(logs[1])], "density_plus_50": [str(logs[2])],
                                  "delay_x2": [str(logs[3])]}
    assert [c["key"] for c in summ["cases"]] == ["nominal", "density_plus_50", "delay_x2"]
    nominal = summ["cases"][0]
    # the same statistics as the fast path: the flights' figures are the logs' metrics
    run = read_run(logs[0])
    from logs.info import metrics_from_log
    m = metrics_from_log(run)
    f0 = nominal["flights"][0]
    assert f0["seed"] == 1 and f0["collisions"] == m.collisions
    assert f0["vehicle_hours"] == pytest.approx(6 * m.window_s / 3600)
    coll = next(c for c in nominal["criteria"] if c["name"] == "collision rate")
    assert coll["bound"] == pytest.approx(vd.poisson_bounds(m.collisions + nominal["flights"][1]["collisions"],
                                                            0.95)[1] / sum(f["vehicle_hours"] for f in nominal["flights"]))
    md = (report / "report.md").read_text()
    assert "The logs stand for: nominal (2 logs); density_plus_50 (1 logs); delay_x2 (1 logs)" in md
    assert "Cases not judged (no log stands for them): density_minus_50" in md


def test_r_target_flag_stands_in_for_the_profiles(tmp_path):
    """A log flown at 6 m cannot stand for a case of a 4 m profile, unless --r-target 6
    says which rule to judge; the report records the rule judged."""
    prof = tmp_path / "tiny.toml"
    prof.write_text(TINY)
    log = _sim_log(tmp_path / "six.mcap", "--mfp", "30", "--r-target", "6")   # the last one counts
    p = _validate("--logs", str(log), "--profile", str(prof), "--report", str(tmp_path / "a"))
    assert p.returncode == 2 and "r_target 6 m, the profile's 4" in p.stderr, p.stderr
    p = _validate("--logs", str(log), "--profile", str(prof), "--r-target", "6",
                  "--report", str(tmp_path / "b"), "--json")
    assert p.returncode in (0, 1), p.stderr
    summ = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summ["profile"]["fleet"]["r_target_m"] == 6.0


@pytest.mark.slow
@pytest.mark.parametrize("make, says", [
    (lambda d: (d / "x.mcap").write_text("not a log") and d / "x.mcap", "not an MCAP file"),
    (lambda d: d / "missing.mcap", "no such file"),
    (lambda d: _sim_log(d / "big.mcap", "--mfp", "30", "--n", "8"), "cannot stand for a case of profile 'tiny': it flew 8"),
    (lambda d: _sim_log(d / "far.mcap", "--mfp", "50"), "MFP 50 m is neither"),
])
def test_validate_logs_bad_input_is_one_line_and_exit_2(tmp_path, make, says):
    prof = tmp_path / "tiny.toml"
    prof.write_text(TINY)
    good = _sim_log(tmp_path / "good.mcap", "--mfp", "30")
    bad = make(tmp_path)
    report = tmp_path / "rep"
    report.mkdir()
    (report / "keep.txt").write_text("x")
    p = _validate("--logs", str(good), str(bad), "--profile", str(prof), "--report", str(report), timeout=120)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert says in p.stderr and "Traceback" not in p.stderr
    assert sorted(x.name for x in report.iterdir()) == ["keep.txt"]
    assert not [x for x in tmp_path.iterdir() if x.name.startswith(".")]


# ------------------------------------------------------------------ evolve --profile
EASY = """
[profile]
name = "easy"
[fleet]
n = 6
mfp_m = 30.0
flight_s = 50.0
[acceptance]
max_collisions_per_flight_hour = 50.0
max_share_below_min_separation = 0.5
max_jammed_share = 0.3
min_v_eff_m_s = 0.5
[runs]
seeds = 5
loop_seeds = 1
companion_lost_at_s = 36.0
"""


def test_profile_feasibility_is_exactly_validates_pass():
    """A candidate is feasible in the profile evolution iff validate would PASS every case
    of it on the same flights (the bounds, not the means, decide)."""
    from traffic_algos.experiments import constrained as con
    from traffic_algos.experiments.evolve_profile import bounds_of, score_of
    from traffic_algos.validation.validate import Flight, judge

    prof = replace(load_profile("default"), seeds=40)
    bounds = bounds_of(prof)
    rng = np.random.default_rng(7)
    agree = 0
    for trial in range(60):
        by_case = {}
        good = trial % 2 == 0                    # near the thresholds, from both sides
        for spec in case_specs(prof):
            p_close, rate = (0.0, 0.0) if good and rng.random() < 0.9 else (rng.uniform(0, 0.1), rng.uniform(0, 0.3))
            by_case[spec] = [Flight(seed=i, collisions=int(rng.poisson(rate)),
                                    min_separation_m=float(0.5 if rng.random() < p_close else 6.0),
                                    v_eff_m_s=float(rng.normal(1.3, 0.2)), jammed=int(rng.random() < 0.02),
                                    cooperative=20, vehicle_hours=20 * 120 / 3600, v_eff_series=(),
                                    sep_hist=(), wall_s=0.0) for i in range(prof.seeds)]
        score = score_of(prof, by_case)
        passed = all(judge(s, f, prof).verdict == vd.PASS for s, f in by_case.items())
        assert con.feasible(score, bounds) == passed
        agree += passed
    assert 0 < agree < 60                        # both outcomes were exercised


def _evolve(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(PY + ["evolve", *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("profile_body, args, says", [
    ('[fleet]\nalgo = "fifo"\n', ["--algo", "cv"], "is for fleet.algo = fifo, not --algo cv"),
    ("", ["--algo", "cv", "--scenario", "cross"], "--scenario: the profile decides"),
    ("[fleet]\nn = 1001\n", ["--algo", "cv"], "fleet.n = 1001 is out of range [2, 1000]"),
    ("", ["--algo", "nonesuch"], "nonesuch"),
    ("", ["--algo", "cv", "--converge-limit", "50"], "--converge-limit: the profile decides"),
])
def test_evolve_profile_bad_input_is_one_line_and_exit_2(tmp_path, profile_body, args, says):
    f = tmp_path / "p.toml"
    f.write_text(profile_body)
    p = _evolve("--profile", str(f), "--out", str(tmp_path / "out"), *args, timeout=120)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert says in p.stderr and "Traceback" not in p.stderr
    assert sorted(x.name for x in tmp_path.iterdir()) == ["p.toml"]


@pytest.mark.slow
def test_evolve_profile_finds_a_set_and_validates_it(tmp_path):
    prof = tmp_path / "easy.toml"
    prof.write_text(EASY)
    out = tmp_path / "set"
    p = _evolve("--profile", str(prof), "--algo", "cv", "--out", str(out), "--popsize", "2",
                "--generations", "1", "--workers", "2", "--json")
    assert p.returncode in (0, 1), p.stderr
    res = json.loads(p.stdout.strip().splitlines()[-1])
    prov = json.loads((out / "provenance.json").read_text())
    summ = json.loads((out / "validation" / "summary.json").read_text())
    assert res["verdict"] == summ["verdict"] == prov["validation"]
    assert (out / "validation" / "report.md").read_text().startswith("# Pre-flight validation")
    assert summ["params_sha256"] == __import__("traffic_algos.validation.report", fromlist=["x"]).params_hash(
        json.loads((out / "params.json").read_text()))
    assert len((out / "candidates.csv").read_text().splitlines()) == 1 + 2
    # the feasibility it reports is validate's verdict of the chosen set on the final seeds
    from traffic_algos.algorithms.params import resolve_params
    chosen = resolve_params(str(out / "params.json"))
    again = run_fast_cases(load_profile(prof), chosen, LocalEvaluator(1), prov["final_seeds"])
    assert prov["feasible_on_the_fast_path"] == all(r.verdict == vd.PASS for r in again)
    assert prov["feasible_on_the_fast_path"]         # the easy profile is within reach

"""`uavtraffic scan` and `uavtraffic delay-study` through the CLI, and their helpers."""
import csv
import json
import math
import subprocess
import sys

import pytest

from traffic_algos.algorithms.params import PARAMSETS_DIR
from traffic_algos.experiments.study import PAPER_TABLE_II, STUDY_SCENARIOS, parse_mfp_range


def _cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "uavtraffic", *args], capture_output=True,
                          text=True, timeout=600)


def test_mfp_ranges():
    assert parse_mfp_range("10:40:10") == [10.0, 20.0, 30.0, 40.0]
    assert parse_mfp_range("25,55") == [25.0, 55.0]
    for bad in ("40:10:10", "10:40:0", "0:10:5", "a:b:c", "", "10:20"):
        with pytest.raises(ValueError):
            parse_mfp_range(bad)


def test_scan_two_sets_over_densities(tmp_path):
    sets = f"{PARAMSETS_DIR / 'cv_default.json'},{PARAMSETS_DIR / 'fifo_default.json'}"
    r = _cli("scan", "--params", sets, "--scenario", "random", "--mfp", "15:30:15", "--seeds", "2",
             "--n", "12", "--duration", "40", "--workers", "1", "--out", str(tmp_path), "--json")
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)["rows"]
    assert [(x["set"], x["mfp_m"]) for x in rows] == [
        ("cv_default", 15.0), ("cv_default", 30.0), ("fifo_default", 15.0), ("fifo_default", 30.0)]
    for x in rows:
        assert x["runs"] == 2 and x["flux"] == pytest.approx(x["v_eff"] / x["mfp_m"])
    # denser is slower, for both sets
    assert rows[0]["v_eff"] < rows[1]["v_eff"] and rows[2]["v_eff"] < rows[3]["v_eff"]
    with open(tmp_path / "scan.csv") as fh:
        assert len(list(csv.DictReader(fh))) == 4
    assert (tmp_path / "scan.png").stat().st_size > 1000


def test_scan_table_stays_aligned_with_long_set_names(tmp_path):
    """A plugin's module:name or a long file name is wider than the set column: every row's
    MFP figure still ends where the header's "MFP m" does."""
    long = tmp_path / "cv-defaults-with-a-rather-long-name.json"
    long.write_text((PARAMSETS_DIR / "cv_default.json").read_text())
    r = _cli("scan", "--params", f"cv,{long}", "--scenario", "random", "--mfp", "25",
             "--seeds", "1", "--n", "8", "--duration", "40", "--workers", "1",
             "--out", str(tmp_path / "scan"))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    header = next(ln for ln in lines if "MFP m" in ln)
    end = header.index("MFP m") + len("MFP m")
    rows = [ln for ln in lines if ln.startswith("  cv")]
    assert len(rows) == 2, r.stdout
    for row in rows:
        assert row[:end].rstrip().endswith("25") and row[end] == " ", r.stdout


@pytest.mark.parametrize("args, message", [
    (["--mfp", "40:10:10"], "START <= STOP"),
    (["--mfp", "10:40:10", "--params", "no-such-set"], "no parameter file, shipped set or algorithm"),
    (["--mfp", "10:40:10", "--cluster", "tcp://127.0.0.1:9"], "cannot reach the Dask scheduler"),
])
def test_scan_bad_input(tmp_path, args, message):
    base = {"--params": str(PARAMSETS_DIR / "cv_default.json")}
    flags = ["--scenario", "random", "--out", str(tmp_path)]
    if "--params" not in args:
        flags += ["--params", base["--params"]]
    r = _cli("scan", *flags, *args)
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_delay_study_rows_beside_the_paper(tmp_path):
    r = _cli("delay-study", "--seeds", "1", "--n", "10", "--duration", "40", "--workers", "2", "--json",
             "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    rows = out["rows"]
    with open(tmp_path / "delay_study.csv") as fh:          # MVP rows: the paper's columns empty
        table = list(csv.DictReader(fh))
    assert len(table) == len(rows) and table[0]["paper_v_eff_1"] and not table[-1]["paper_v_eff_1"]
    assert (tmp_path / "delay_study.txt").read_text().count("(no paper row)") == len(STUDY_SCENARIOS)
    paper_rows = [x for x in rows if x["algo"] != "mvp"]
    assert {(x["algo"], x["scenario"]) for x in paper_rows} == set(PAPER_TABLE_II)
    for x in paper_rows:
        assert x["paper"]["mfp_m"] == x["mfp_m"] == PAPER_TABLE_II[(x["algo"], x["scenario"])][0]
        assert x["v_eff_ratio"] == pytest.approx(x["v_eff_0"] / x["v_eff_1"])
    # MVP, which the paper did not fly, gets every scenario at the paper's density for it
    mvp = [x for x in rows if x["algo"] == "mvp"]
    assert [(x["scenario"], x["mfp_m"]) for x in mvp] == list(STUDY_SCENARIOS.items())
    assert all(x["paper"] is None and x["meets_paper_at_1s"] is None for x in mvp)
    assert set(out["averages"]) >= {"v_eff_ratio", "collision_ratio", "decrease"}
    assert list(out["averages_by_algo"]) == ["mvp"]
    text = _cli("delay-study", "--algos", "cv,fifo", "--seeds", "1", "--n", "10", "--duration", "40",
                "--workers", "1")
    assert text.returncode == 0 and "(1.92)" in text.stdout and "average" in text.stdout
    assert "MVP" not in text.stdout
    assert "F at t_del 1 s" in text.stdout and "F paper" in text.stdout
    assert all(isinstance(x["paper_f_1"], float) or x["paper_f_1"] is None for x in paper_rows)
    assert all(x["paper_f_1"] is None and x["f_of_means_1"] >= 0 for x in mvp)


def test_delay_study_refuses_an_unknown_algorithm():
    r = _cli("delay-study", "--algos", "cv,nonesuch", "--seeds", "1")
    assert r.returncode == 2 and "unknown algorithm 'nonesuch'" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def _row(scenario, mfp, v_eff, risk, coll, paper=None, n=100, window=None):
    from traffic_algos.sim.scenarios import TRANSIENT_S, Scenario
    w = window or Scenario(scenario, dim=2, n=n, mfp_m=mfp).duration_s(4.0) - TRANSIENT_S
    return {"scenario": scenario, "mfp_m": mfp, "n": n, "window_s": w, "v0_m_s": 4.0,
            "v_eff_1": v_eff, "risk_0": 0.0, "risk_1": risk, "coll_0": 0.0, "coll_1": coll,
            "paper": None if paper is None else {"v_eff_1": paper[0], "coll_1": paper[1]}}


def test_the_papers_f_is_ours_when_its_figures_are_ours():
    """The estimate's oracle: a paper row equal to our own means has our F; more collisions at
    the same speed lower it, as F's collision factor says."""
    from logs.metrics import fitness
    from traffic_algos.experiments.study import collision_seconds, paper_fitness
    rows = [_row("random", 25, 1.9, 4e-7, 2.0, paper=(1.9, 2.0)),
            _row("line", 110, 2.7, 1e-7, 1.0, paper=(2.7, 3.0))]
    seconds = paper_fitness(rows)
    pairs = 100 * 99 / 2
    assert seconds == pytest.approx((4e-7 * rows[0]["window_s"] + 1e-7 * rows[1]["window_s"]) * pairs / 3)
    assert rows[0]["f_of_means_1"] == pytest.approx(fitness(4e-7, 1.9, 4.0))
    psi_line = 3.0 * seconds / (rows[1]["window_s"] * pairs)
    assert rows[1]["paper_f_1"] == pytest.approx(fitness(psi_line, 2.7, 4.0))
    assert rows[1]["paper_f_1"] < rows[1]["f_of_means_1"] and rows[1]["meets_paper_f"]
    same = [_row("random", 25, 1.9, 4e-7, 2.0, paper=(1.9, 2.0))]
    paper_fitness(same)
    assert same[0]["paper_f_1"] == pytest.approx(same[0]["f_of_means_1"])
    quiet = [_row("random", 25, 1.9, 0.0, 0.0, paper=(1.9, 2.0))]
    assert math.isnan(collision_seconds(quiet)) and math.isnan(paper_fitness(quiet))
    assert quiet[0]["meets_paper_f"] is None              # no collision of ours to scale by


def test_delay_study_first_seed_flies_another_sample():
    """--first-seed S flies seeds S…S+K-1: the two-seed study's means are the means of the
    one-seed studies at seeds 1 and 2."""
    def rows(*extra):
        r = _cli("delay-study", "--algos", "cv", "--n", "10", "--duration", "40", "--workers", "1",
                 "--json", *extra)
        assert r.returncode == 0, r.stderr
        return json.loads(r.stdout)["rows"]
    one, two, both = rows("--seeds", "1"), rows("--seeds", "1", "--first-seed", "2"), rows("--seeds", "2")
    assert [r["seeds"] for r in two] == [[2, 2]] * len(two) and both[0]["seeds"] == [1, 2]
    assert [r["v_eff_1"] for r in one] != [r["v_eff_1"] for r in two]
    for a, b, c in zip(one, two, both):
        assert c["v_eff_1"] == pytest.approx((a["v_eff_1"] + b["v_eff_1"]) / 2, rel=1e-12)
        assert c["coll_0"] == pytest.approx((a["coll_0"] + b["coll_0"]) / 2, rel=1e-12)

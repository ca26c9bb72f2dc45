"""The capture rule as a parameter: ``--r-target M`` on every command that flies scenarios,
recorded in logs, sets and provenance; bad values refused with one line."""
import json
import subprocess
import sys

import pytest

from logs.reader import read_run
from traffic_algos.algorithms.params import default_params
from traffic_algos.sim.fastpath import SimConfig, run_sim
from traffic_algos.sim.scenarios import R_TARGET_M, Scenario
from test_sitl_util import free_base


def _ut(*args, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "uavtraffic", *args], capture_output=True,
                          text=True, timeout=timeout)


BAD = [("0", "--r-target: must be a positive number"),
       ("-2", "--r-target: must be a positive number"),
       ("500", "larger than the arena")]
COMMANDS = [["sim", "--n", "10"], ["run", "--n", "3"], ["companions", "--n", "3"],
            ["evolve", "--algo", "cv", "--scenario", "random", "--n", "10"],
            ["scan", "--params", "cv", "--scenario", "star", "--mfp", "10:20:10", "--n", "10"],
            ["delay-study", "--n", "10"]]


@pytest.mark.parametrize("value, message", BAD)
@pytest.mark.parametrize("cmd", COMMANDS, ids=lambda c: c[0])
def test_bad_r_target_is_one_line_exit_2(cmd, value, message, tmp_path):
    out = ["--out", str(tmp_path / "o")] if cmd[0] in ("evolve", "scan", "delay-study") else []
    r = _ut(*cmd, *out, "--r-target", value)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_a_larger_capture_radius_lets_star_flow(tmp_path):
    """STAR's common target at one exact point: with a wider capture rule the inbound agents
    stop queueing for it (the same set, same seeds)."""
    params = default_params("cv")
    v = {r: sum(run_sim(SimConfig(scenario=Scenario("star", n=40, r_target_m=r), params=params,
                                  duration_s=300.0, seed=s)).metrics.v_eff for s in (1, 2)) / 2
         for r in (2.0, 40.0)}
    assert v[40.0] > 1.3 * v[2.0], v


def test_sim_log_records_the_capture_rule(tmp_path):
    log = tmp_path / "s.mcap"
    r = _ut("sim", "--n", "10", "--duration", "40", "--r-target", "12.5", "--json", "--log", str(log))
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["r_target_m"] == 12.5
    assert read_run(log).config["r_target_m"] == 12.5
    r = _ut("sim", "--n", "10", "--duration", "40", "--json", "--log", str(tmp_path / "d.mcap"))
    assert read_run(tmp_path / "d.mcap").config["r_target_m"] == R_TARGET_M


def test_run_hands_the_capture_rule_to_its_companions(tmp_path):
    port = free_base(3)
    log = tmp_path / "run.mcap"
    r = _ut("run", "--n", "3", "--mfp", "30", "--duration", "40", "--json", "--r-target", "9.5",
            "--base-port", str(port), "--log", str(log), timeout=240)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["r_target_m"] == 9.5 and out["companions_r_target_m"] == [9.5]
    assert read_run(log).config["r_target_m"] == 9.5


def test_evolution_records_it_in_set_and_provenance_and_resume_keeps_it(tmp_path):
    out = tmp_path / "ev"
    tiny = ["--algo", "cv", "--scenario", "star", "--n", "12", "--duration", "40",
            "--popsize", "3", "--final-seeds", "1", "--workers", "1"]
    r = _ut("evolve", *tiny, "--generations", "1", "--r-target", "20", "--out", str(out))
    assert r.returncode == 0, r.stderr
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["config"]["r_target_m"] == 20.0
    assert json.loads((out / "params.json").read_text())["evolved_with"]["r_target_m"] == 20.0
    r = _ut("evolve", "--resume", str(out), "--generations", "2", "--r-target", "5")
    assert r.returncode == 2 and "differs in: r_target_m" in r.stderr
    r = _ut("evolve", "--resume", str(out), "--generations", "2")
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "provenance.json").read_text())["config"]["r_target_m"] == 20.0
    r = _ut("sim", "--params", str(out), "--scenario", "star", "--n", "10", "--duration", "40")
    assert r.returncode == 0, r.stderr                     # the stamped set still loads


def test_scan_and_delay_study_record_it(tmp_path):
    r = _ut("scan", "--params", "cv", "--scenario", "star", "--mfp", "25", "--n", "10",
            "--seeds", "1", "--duration", "40", "--workers", "1", "--r-target", "15", "--json",
            "--out", str(tmp_path / "s"))
    assert r.returncode == 0, r.stderr
    assert all(row["r_target_m"] == 15 for row in json.loads(r.stdout)["rows"])
    r = _ut("delay-study", "--algos", "cv", "--n", "10", "--seeds", "1", "--duration", "40",
            "--workers", "1", "--r-target", "15", "--json")
    assert r.returncode == 0, r.stderr
    assert all(row["r_target_m"] == 15 for row in json.loads(r.stdout)["rows"])

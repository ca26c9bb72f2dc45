"""The worked example, examples/plugin_algorithm: installed with pip (into a throwaway
target directory, so the test venv stays as it was), found through its entry point, and
flown through `sim`, `run` (MAVLink, lockstep) and one generation of `evolve`."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import UAV
from logs.reader import read_run
from test_sitl_util import free_base

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "plugin_algorithm"
PY = UAV


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("example")
    src = tmp / "src"
    shutil.copytree(EXAMPLE, src)                 # pip's build leaves files in the source tree
    target = tmp / "site"
    p = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                        "--target", str(target), str(src)], capture_output=True, text=True,
                       timeout=300)
    assert p.returncode == 0, p.stderr
    assert (target / "uavtraffic_repel" / "__init__.py").is_file()
    return target


def env_for(path: Path) -> dict:
    """The example importable from ``path`` (its loop compiles once for every test here: the
    example's package is the same wherever it is imported from; the suite's conftest keeps
    compiled loops out of the user's cache)."""
    return {**os.environ, "PYTHONPATH": str(path)}


def uavtraffic(path: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    p = subprocess.run(PY + list(args), capture_output=True, text=True, timeout=timeout,
                       env=env_for(path))
    assert p.returncode == 0, p.stderr
    return p


def test_installed_example_is_listed_with_its_ranges(site):
    data = json.loads(uavtraffic(site, "algorithms", "repel", "--json").stdout)
    (alg,) = data["algorithms"]
    assert alg["name"] == "repel" and alg["numba"] and "entry point" in alg["source"]
    assert {f["name"]: f["range"] for f in alg["parameters"]} == {
        "v0_m_s": [0.1, 20.0], "r_repel_m": [3.0, 80.0], "k_repel": [0.0, 3.0]}


def test_sim_by_entry_point_equals_sim_by_module_name(site, tmp_path):
    args = ["--n", "20", "--duration", "60", "--seed", "3", "--json"]
    by_name = json.loads(uavtraffic(site, "sim", "--algo", "repel", *args,
                                    "--log", str(tmp_path / "s.mcap")).stdout)
    by_module = json.loads(uavtraffic(site.parent / "src", "sim", "--algo", "uavtraffic_repel:ALGORITHM",
                                      *args).stdout)
    assert by_name["algo"] == by_module["algo"] == "repel"
    strip = ("wall_s", "compile_s", "log")
    assert {k: v for k, v in by_name.items() if k not in strip} == \
        {k: v for k, v in by_module.items() if k not in strip}
    assert by_name["v_eff"] > 1.0
    assert read_run(tmp_path / "s.mcap").config["params"]["algo"] == "repel"


def test_example_flies_over_mavlink_in_lockstep(site, tmp_path):
    log = tmp_path / "run.mcap"
    port = free_base(3)
    out = json.loads(uavtraffic(site, "run", "--algo", "repel", "--n", "3", "--mfp", "30",
                                "--duration", "40", "--json", "--base-port", str(port),
                                "--log", str(log), timeout=180).stdout)
    assert out["algo"] == "repel" and out["clock"] == "lockstep"
    assert out["losses"]["companions"] == [] and out["v_eff"] > 1.0
    assert read_run(log).config["params"]["algo"] == "repel"


def test_example_evolves_one_generation(site, tmp_path):
    out = tmp_path / "ev"
    uavtraffic(site, "evolve", "--algo", "repel", "--scenario", "random", "--n", "8",
               "--duration", "40", "--popsize", "4", "--generations", "1", "--workers", "1",
               "--final-seeds", "2", "--out", str(out), "--json", timeout=300)
    params = json.loads((out / "params.json").read_text())
    assert params["algo"] == "repel" and set(params) == {"algo", "v0_m_s", "r_repel_m", "k_repel",
                                                         "evolved_with"}
    assert params["evolved_with"]["scenarios"] == ["random"]      # metadata, ignored on load
    assert 3.0 <= params["r_repel_m"] <= 80.0 and 0.0 <= params["k_repel"] <= 3.0
    rows = (out / "generations.csv").read_text().splitlines()
    assert len(rows) == 2 and "p_r_repel_m" in rows[0]
    again = json.loads(uavtraffic(site, "sim", "--algo", "repel", "--params", str(out), "--n", "8",
                                  "--duration", "40", "--json").stdout)
    assert again["algo"] == "repel"


TINY_PROFILE = """
[profile]
name = "tiny"
[fleet]
algo = "uavtraffic_repel:ALGORITHM"
n = 6
mfp_m = 30.0
flight_s = 50.0
[runs]
seeds = 2
loop_seeds = 1
companion_lost_at_s = 36.0
"""


def test_module_name_plugin_evolves_scans_and_validates(site, tmp_path):
    """Not installed, only importable: `--algo package.module:name` evolves; the saved set
    names the plugin by module:name, so `scan` (in spawned workers) and `validate` load it
    in fresh processes; `scan` also takes an algorithm's defaults by name."""
    src = tmp_path / "mod"                     # the package alone: no metadata, no entry point
    shutil.copytree(EXAMPLE / "uavtraffic_repel", src / "uavtraffic_repel")
    out = tmp_path / "ev"
    uavtraffic(src, "evolve", "--algo", "uavtraffic_repel:ALGORITHM", "--scenario", "random",
               "--n", "8", "--duration", "40", "--popsize", "4", "--generations", "1",
               "--workers", "1", "--final-seeds", "2", "--out", str(out), "--json")
    assert json.loads((out / "params.json").read_text())["algo"] == "uavtraffic_repel:ALGORITHM"
    scan = json.loads(uavtraffic(src, "scan", "--params", f"{out},uavtraffic_repel:ALGORITHM,mvp",
                                 "--scenario", "random", "--mfp", "30", "--seeds", "2", "--n", "8",
                                 "--duration", "40", "--workers", "2", "--out",
                                 str(tmp_path / "scan"), "--json").stdout)
    assert [(r["set"], r["algo"]) for r in scan["rows"]] == [
        ("ev", "repel"), ("uavtraffic_repel:ALGORITHM", "repel"), ("mvp", "mvp")]
    assert all(r["runs"] == 2 and r["v_eff"] > 0.5 for r in scan["rows"])
    prof = tmp_path / "tiny.toml"
    prof.write_text(TINY_PROFILE)
    p = subprocess.run(PY + ["validate", str(out), "--profile", str(prof), "--workers", "2",
                             "--report", str(tmp_path / "report"), "--json"],
                       capture_output=True, text=True, timeout=600, env=env_for(src))
    assert p.returncode in (0, 1), p.stderr
    summ = json.loads((tmp_path / "report" / "summary.json").read_text())
    assert summ["verdict"] in ("PASS", "FAIL", "INCONCLUSIVE")
    nominal = next(c for c in summ["cases"] if c["case"] == "nominal")
    assert nominal["loop"]["flights"][0]["losses"]["companions"] == []   # flew in the loop

"""The algorithm plugin contract: registry lookups, up-front checks (exit 2, one line naming
the plugin), and controllers that fail mid-run (the run ends, the log is kept, the failing
agent is named) in the fast path and over MAVLink."""
from __future__ import annotations

import json
import os
import subprocess
import textwrap
from pathlib import Path

import numpy as np
import pytest

from conftest import UAV, one_error_line
from test_sitl_util import free_base
from logs.reader import read_run
from traffic_algos.algorithms.controllers import desired_velocity
from traffic_algos.algorithms.params import default_params, params_from_vector
from traffic_algos.algorithms.registry import (BUILTINS, PluginError, algorithm_of, get_algorithm,
                                               list_algorithms)

PY = UAV

HEADER = """
import math
from dataclasses import dataclass
import numba
from traffic_algos.algorithms.paramset import ParamSet, param
from traffic_algos.algorithms.registry import Algorithm
"""
PARAMS = """
@dataclass(frozen=True)
class P(ParamSet):
    v0_m_s: float = param(4.0, 0.1, 20.0, "m/s", evolve=False)
    gain: float = param(1.0, 0.0, 2.0, "1")
"""
GOAL = """
    d = math.sqrt((target[0] - pos[0]) ** 2 + (target[1] - pos[1]) ** 2 + (target[2] - pos[2]) ** 2)
    for c in range(3):
        out[c] = prm[0] * (target[c] - pos[c]) / d if d > 0 else 0.0
"""
PLUGINS = {
    "plug_badimport": "raise ImportError('No module named fancy_dependency')\n",
    "plug_wrongsig": PARAMS + "\n@numba.njit\ndef ctl(prm, pos, vel, target, out):\n    out[0] = 1.0\n\n"
                     "ALGORITHM = Algorithm('wrongsig', P, ctl)\n",
    "plug_norange": "\n@dataclass(frozen=True)\nclass P(ParamSet):\n    v0_m_s: float = param(4.0, 0.1, 20.0, 'm/s')\n"
                    "    gain: float = 1.0\n\n@numba.njit\ndef ctl(prm, pos, vel, target, nb_pos, nb_vel, n_nb, out):\n"
                    "    out[0] = 1.0\n\nALGORITHM = Algorithm('norange', P, ctl)\n",
    "plug_nan": PARAMS + "\n@numba.njit\ndef ctl(prm, pos, vel, target, nb_pos, nb_vel, n_nb, out):" + GOAL
                + "    if n_nb >= 2:\n        out[1] = math.nan\n\nALGORITHM = Algorithm('nanalgo', P, ctl)\n",
    "plug_raise": PARAMS + "\n@numba.njit\ndef ctl(prm, pos, vel, target, nb_pos, nb_vel, n_nb, out):" + GOAL
                  + "    if n_nb >= 2:\n        raise ValueError('too crowded')\n\nALGORITHM = Algorithm('raisealgo', P, ctl)\n",
    "plug_python": PARAMS + "\ndef ctl(prm, pos, vel, target, nb_pos, nb_vel, n_nb, out):" + GOAL
                   + "\nALGORITHM = Algorithm('pyalgo', P, ctl)\n",
}


@pytest.fixture(scope="module")
def plugdir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("plugins")
    for name, body in PLUGINS.items():
        (d / f"{name}.py").write_text(textwrap.dedent(HEADER) + body)
    info = d / "uavtraffic_broken-0.1.dist-info"      # an installed distribution, by hand
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: uavtraffic-broken\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[uavtraffic.algorithms]\nbroken = plug_badimport:ALGORITHM\n")
    return d


def uavtraffic(plugdir: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugdir), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run(PY + list(args), capture_output=True, text=True, timeout=timeout, env=env)


one_line = one_error_line


# ------------------------------------------------------------------ registry in-process
def test_builtins_come_from_the_registry_like_plugins():
    for name in ("cv", "fifo", "mvp"):
        alg = get_algorithm(name, check=True)
        assert alg.name == name and alg.is_numba
        assert algorithm_of(alg.defaults()) is alg
        assert get_algorithm(BUILTINS[name]) is alg      # its module:name is the same entry
    algs, errors = list_algorithms()
    assert [a.name for a in algs][:3] == ["cv", "fifo", "mvp"] and not errors


def test_unknown_and_malformed_names_are_one_clear_error():
    with pytest.raises(PluginError, match="unknown algorithm 'nope'; choose one of cv, fifo, mvp"):
        get_algorithm("nope")
    with pytest.raises(PluginError, match="cannot import 'no_such_module'"):
        get_algorithm("no_such_module:X")
    with pytest.raises(PluginError, match="has no 'NOPE'"):
        get_algorithm("traffic_algos.algorithms.mvp:NOPE")
    with pytest.raises(PluginError, match="is not a traffic_algos.registry.Algorithm"):
        get_algorithm("traffic_algos.algorithms.mvp:MVPParams")


def test_any_algorithm_evolves_within_its_declared_box():
    mvp = get_algorithm("mvp")
    lo, hi = mvp.params.bounds()
    p = params_from_vector("mvp", hi + 5.0)
    assert [getattr(p, n) for n in mvp.params.evolvable()] == hi.tolist()
    v = desired_velocity(default_params("mvp"), [0, 0, -20], [0, 0, 0], [100, 0, -20],
                         np.zeros((0, 3)), np.zeros((0, 3)))
    assert v.tolist() == [4.0, 0.0, 0.0]


# ------------------------------------------------------------------ bad plugins, up front
@pytest.mark.parametrize("spec, words", [
    ("broken", ["algorithm plugin 'broken'", "entry point plug_badimport:ALGORITHM", "ImportError",
                "fancy_dependency"]),
    ("plug_badimport:ALGORITHM", ["plug_badimport", "cannot import", "ImportError"]),
    ("plug_wrongsig:ALGORITHM", ["'wrongsig'", "wrong signature",
                                 "controller(prm, pos, vel, target, nb_pos, nb_vel, n_nb, out)"]),
    ("plug_norange:ALGORITHM", ["'gain'", "declares no range", "param(default, low, high, unit)"]),
])
@pytest.mark.parametrize("command", ["sim", "evolve"])
def test_bad_plugins_fail_before_the_run_with_one_line(plugdir, tmp_path, spec, words, command):
    extra = ["--out", str(tmp_path / "ev"), "--scenario", "random"] if command == "evolve" else []
    p = uavtraffic(plugdir, command, "--algo", spec, *extra, timeout=60)
    assert p.returncode == 2, p.stderr
    line = one_line(p)
    for w in words:
        assert w in line, line
    assert not (tmp_path / "ev").exists()


def test_listing_reports_a_broken_plugin_and_the_rest_still_work(plugdir):
    p = uavtraffic(plugdir, "algorithms", "--json", timeout=60)
    assert p.returncode == 2
    data = json.loads(p.stdout)
    assert [a["name"] for a in data["algorithms"]] == ["cv", "fifo", "mvp"]
    assert len(data["errors"]) == 1 and "'broken'" in data["errors"][0]
    mvp = data["algorithms"][2]
    r_pz = next(f for f in mvp["parameters"] if f["name"] == "r_pz_m")
    assert r_pz["unit"] == "m" and r_pz["range"] == [3.0, 80.0] and r_pz["evolve"]
    ok = uavtraffic(plugdir, "sim", "--algo", "cv", "--n", "6", "--duration", "40", "--json", timeout=120)
    assert ok.returncode == 0, ok.stderr


# ------------------------------------------------------------------ failures mid-run
@pytest.mark.parametrize("spec, what", [("plug_nan:ALGORITHM", "non-finite velocity"),
                                        ("plug_raise:ALGORITHM", "raised ValueError: too crowded")])
def test_fast_path_failure_ends_the_run_names_the_agent_and_keeps_the_log(plugdir, tmp_path, spec, what):
    log = tmp_path / "f.mcap"
    p = uavtraffic(plugdir, "sim", "--algo", spec, "--n", "12", "--mfp", "15", "--duration", "60",
                   "--log", str(log), timeout=300)
    assert p.returncode == 1, p.stderr
    line = one_line(p)
    assert what in line and "agent " in line and f"log kept: {log}" in line, line
    run = read_run(log)
    assert len(run.times_s) > 0                       # what flew before the failure is there
    ev = [e for e in run.events if e["kind"] == "controller-failure"]
    assert len(ev) == 1 and ev[0]["vehicle"] == int(line.split("agent ")[1].split()[0])


def test_plain_python_controller_flies_and_the_run_says_so_once(plugdir):
    p = uavtraffic(plugdir, "sim", "--algo", "plug_python:ALGORITHM", "--n", "5", "--mfp", "40",
                   "--duration", "40", "--json", timeout=300)
    assert p.returncode == 0, p.stderr
    assert p.stderr.count("plain-Python controller") == 1, p.stderr
    out = json.loads(p.stdout)
    assert out["algo"] == "pyalgo" and out["v_eff"] > 2.0     # straight to the targets


def test_mavlink_run_ends_when_a_companion_controller_fails(plugdir, tmp_path):
    log = tmp_path / "run.mcap"
    port = free_base(3)
    p = uavtraffic(plugdir, "run", "--algo", "plug_nan:ALGORITHM", "--n", "3", "--mfp", "10",
                   "--duration", "60", "--base-port", str(port), "--log", str(log), timeout=180)
    assert p.returncode == 1, p.stderr
    err = [ln for ln in p.stderr.splitlines() if ln.startswith("uavtraffic run: error")]
    assert len(err) == 1 and "non-finite velocity" in err[0] and "agent " in err[0], p.stderr
    assert f"log kept: {log}" in err[0]
    run = read_run(log)
    assert len(run.times_s) > 0


def test_evolve_stops_on_a_failing_candidate_and_keeps_its_directory(plugdir, tmp_path):
    out = tmp_path / "ev"
    p = uavtraffic(plugdir, "evolve", "--algo", "plug_raise:ALGORITHM", "--scenario", "random",
                   "--n", "8", "--duration", "40", "--popsize", "4", "--generations", "2",
                   "--workers", "1", "--out", str(out), "--json", timeout=300)
    assert p.returncode == 1, p.stderr
    line = one_line(p)
    assert "raised ValueError: too crowded" in line and "agent " in line and str(out) in line
    assert out.is_dir()

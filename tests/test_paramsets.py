"""The shipped evolved parameter sets: loadable by name, with their history and provenance,
and the default of their scenario."""
import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from traffic_algos.algorithms.params import (PARAMSETS_DIR, resolve_params, scenario_default,
                                             shipped_sets)

ROOT = Path(__file__).resolve().parent.parent                   # the repository
TABLE_II_SETS = [f"{a}-2d-{s}" for a in ("cv", "fifo") for s in ("random", "star", "edge", "cross", "line")]


def test_every_table_ii_set_ships():
    assert set(TABLE_II_SETS) <= set(shipped_sets())


@pytest.mark.parametrize("name", shipped_sets())
def test_shipped_set_is_complete(name):
    algo, dim, scenario, *kind = name.split("-")       # <algo>-<dim>d-<scenario>[-tableii]
    params = resolve_params(name)
    assert params.algo == algo and kind in ([], ["tableii"])
    if not kind:                                       # the F-optimal set is the default
        assert scenario_default(algo, scenario, int(dim[0])) == params
    folder = PARAMSETS_DIR / name
    prov = json.loads((folder / "provenance.json").read_text())
    cfg = prov["config"]
    assert (cfg["algo"], cfg["scenarios"], cfg["dim"]) == (algo, [scenario], int(dim[0]))
    assert prov["finished"] and prov["commit"] and prov["wall_s"] > 0
    # its history stays in the repository's evolution folder, of which the shipped choice
    # saw the first budget.generations rows (a resumed evolution only appends)
    if "history" in prov:                                  # where --ship says
        history = ROOT / prov["history"]
    else:                                # only the tableii sets shipped before that field
        assert kind == ["tableii"], f"{name}: provenance names no history"
        history = ROOT / "evolutions-tableii" / name
    with open(history / "generations.csv") as fh:
        rows = list(csv.DictReader(fh))
    g = prov["budget"]["generations"]
    assert 0 < g <= len(rows) and int(rows[g - 1]["generation"]) == g
    assert int(rows[g - 1]["evaluations"]) == prov["budget"]["evaluations"]
    assert (history / "fitness.png").stat().st_size > 1000


def test_package_data_is_json_only_and_kept_once():
    """The wheel's parameter sets: JSON only, ≤ 500 KB, and no file also kept elsewhere in
    the repository (byte-identical copies go stale apart)."""
    files = [p for p in PARAMSETS_DIR.rglob("*") if p.is_file() and "__pycache__" not in p.parts
             and p.name != "__init__.py"]
    assert files and all(p.suffix == ".json" for p in files), [p for p in files if p.suffix != ".json"]
    assert sum(p.stat().st_size for p in files) <= 500_000
    shipped = {p.read_bytes() for p in files}
    copies = [p for root in ROOT.glob("evolutions*") for p in root.rglob("*")
              if p.is_file() and p.read_bytes() in shipped]
    assert not copies, copies


def test_sim_flies_a_shipped_set_by_name():
    name = TABLE_II_SETS[0]
    r = subprocess.run([sys.executable, "-m", "uavtraffic", "sim", "--params", name, "--n", "10",
                        "--duration", "40", "--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([sys.executable, "-m", "uavtraffic", "sim", "--params", "cv-2d-nowhere"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "no parameter file, shipped set or algorithm named 'cv-2d-nowhere'" in r.stderr


def test_an_algorithm_named_as_the_set_of_another_algorithm_says_so():
    """`sim --algo cv --params mvp`: the error names both algorithms instead of claiming
    there is no algorithm called mvp; without --algo, the set's algorithm flies."""
    r = subprocess.run([sys.executable, "-m", "uavtraffic", "sim", "--algo", "cv", "--params", "mvp",
                        "--n", "10", "--duration", "40"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip().splitlines() == [
        "uavtraffic sim: error: parameter set 'mvp' is the defaults of algorithm 'mvp', not 'cv'"]
    r = subprocess.run([sys.executable, "-m", "uavtraffic", "sim", "--params", "mvp",
                        "--n", "10", "--duration", "40", "--json"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["algo"] == "mvp"

"""``uavtraffic front``: the v_eff–collisions trade-off from evolution records or per-cap
constrained evolutions, with the paper's and our sets' points."""
import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from traffic_algos.experiments.front import pareto

TINY = ["--n", "12", "--duration", "40", "--workers", "1"]


def _ut(*args, check=True, cwd=None) -> subprocess.CompletedProcess:
    r = subprocess.run([sys.executable, "-m", "uavtraffic", *args], capture_output=True,
                       text=True, timeout=900, cwd=cwd)
    if check:
        assert r.returncode == 0, r.stderr
    return r


def test_by_default_front_reads_the_checkouts_lineages_at_the_asked_rule(tmp_path):
    """In the checkout, no --dir: the 10 m lineages (paper budget, tableii) by default, the
    first lineages' 5 m evolutions with --r-target 5, never a mix."""
    root = Path(__file__).resolve().parent.parent
    runs = {}
    for r_target in ("10", "5"):
        r = _ut("front", "--algo", "cv", "--scenario", "edge", "--r-target", r_target, "--json",
                "--out", str(tmp_path / r_target), cwd=root)
        runs[r_target] = {Path(s).parent.name for s in json.loads(r.stdout)["sources"]}
    assert runs["10"] == {"evolutions-paper", "evolutions-tableii"}
    assert "evolutions" in runs["5"] and not runs["5"] & runs["10"]


def test_pareto_keeps_exactly_the_non_dominated_points():
    pts = [{"v_eff": v, "collisions": c} for v, c in
           [(1.0, 0.0), (0.8, 0.0), (1.5, 1.0), (1.2, 1.0), (1.4, 2.0), (2.0, 3.0), (2.0, 4.0)]]
    front = pareto(pts)
    assert [(p["v_eff"], p["collisions"]) for p in front] == [(1.0, 0.0), (1.5, 1.0), (2.0, 3.0)]
    for p in pts:                      # every point is on the front or beaten by a front point
        assert p in front or any(f["v_eff"] >= p["v_eff"] and f["collisions"] <= p["collisions"]
                                 for f in front)


@pytest.fixture(scope="module")
def evolutions(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("evs")
    _ut("evolve", "--algo", "cv", "--scenario", "random", *TINY, "--popsize", "4",
        "--generations", "2", "--final-seeds", "1", "--out", str(root / "a"))
    _ut("evolve", "--algo", "cv", "--scenario", "star", *TINY, "--popsize", "3",
        "--generations", "1", "--final-seeds", "1", "--out", str(root / "other"))
    return root


def test_front_of_every_candidate_flown(evolutions, tmp_path):
    out = tmp_path / "f"
    r = _ut("front", "--algo", "cv", "--scenario", "random", "--dir", str(evolutions),
            "--out", str(out), "--json")
    res = json.loads(r.stdout)
    with open(evolutions / "a" / "candidates.csv") as fh:
        cands = list(csv.DictReader(fh))
    assert len(cands) == 8                                 # 2 generations × popsize 4
    pts = [{"v_eff": float(c["v_eff"]), "collisions": float(c["collisions"])} for c in cands]
    want = [(p["v_eff"], p["collisions"]) for p in pareto(pts)]
    assert [(p["v_eff"], p["collisions"]) for p in res["front"]] == want
    assert res["sources"] == [str(evolutions / "a")]        # the STAR evolution is not mixed in
    assert res["marks"]["paper"] == {"v_eff": 1.92, "collisions": 4.3, "source": "paper, Table II",
                                     "kind": "paper"}
    assert res["marks"]["F-optimal set"]["source"] == "cv-2d-random"      # both at 10 m
    # a shipped set evolved under another capture rule than the front's: the mark says so
    from traffic_algos.experiments.front import marks_for
    shipped_at = res["marks"]["F-optimal set"]["r_target_m"]
    other = marks_for("cv", "random", 2, shipped_at + 10.0)
    assert other[f"F-optimal set (at r_target {shipped_at:g} m)"]["source"] == "cv-2d-random"
    assert "F-optimal set" not in other
    assert (out / "front.png").stat().st_size > 5000
    with open(out / "front.csv") as fh:
        roles = [row["role"] for row in csv.DictReader(fh)]
    assert roles.count("front") == len(want) and "paper" in roles
    r = _ut("front", "--algo", "cv", "--scenario", "random", "--dir", str(evolutions),
            "--r-target", "20", "--out", str(tmp_path / "g"), check=False)
    assert r.returncode == 2 and "no evolution of cv RANDOM 2D at r_target 20 m" in r.stderr
    assert "there are some at r_target 10 m" in r.stderr and len(r.stderr.splitlines()) == 1


def test_a_shipped_evolution_still_counts_and_the_ten_fronts_draw(evolutions, tmp_path):
    """``--ship`` moves provenance.json into the package: the evolution's candidates still
    count (its configuration comes from the checkpoint), and scripts/fronts_figure.py draws
    the ten rows in one figure from such folders."""
    import shutil
    root = tmp_path / "shipped"
    shutil.copytree(evolutions / "a", root / "a")
    (root / "a" / "provenance.json").unlink()
    res = json.loads(_ut("front", "--algo", "cv", "--scenario", "random", "--dir", str(root),
                         "--out", str(tmp_path / "f"), "--json").stdout)
    assert res["sources"] == [str(root / "a")] and len(res["front"]) >= 1
    fig = tmp_path / "fronts.png"
    script = Path(__file__).resolve().parent.parent / "scripts" / "fronts_figure.py"
    r = subprocess.run([sys.executable, str(script), "--dir", str(root), "--out", str(fig)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert fig.stat().st_size > 20000


def test_one_constrained_evolution_per_cap(tmp_path):
    out = tmp_path / "caps"
    args = ["front", "--algo", "fifo", "--scenario", "random", "--caps", "0,50", *TINY,
            "--popsize", "3", "--generations", "1", "--final-seeds", "3", "--out", str(out), "--json"]
    res = json.loads(_ut(*args).stdout)
    assert [p["cap"] for p in res["front"]] == [0, 50]
    for cap in (0, 50):
        prov = json.loads((out / f"cap-{cap}" / "provenance.json").read_text())
        assert prov["config"]["max_collisions"] == cap and prov["config"]["objective"] == "v_eff"
        assert prov["config"]["seeds_per_eval"] == 3 and prov["start"] == "fifo-2d-random"
    # the same command again resumes (nothing lost, nothing flown twice)
    before = (out / "cap-0" / "generations.csv").read_text()
    res2 = json.loads(_ut(*args).stdout)
    assert res2["front"] == res["front"]
    assert (out / "cap-0" / "generations.csv").read_text() == before


@pytest.mark.parametrize("caps, message", [
    ("", "give a comma-separated list"), ("1,,2", "give a comma-separated list"),
    ("2,1", "sorted, strictly increasing"), ("1,1", "sorted, strictly increasing"),
    ("x", "not a list of numbers"), ("1,nan", "finite number >= 0"),
])
def test_bad_caps_are_one_line_exit_2(caps, message, tmp_path):
    r = _ut("front", "--algo", "cv", "--scenario", "random", "--out", str(tmp_path / "o"),
            "--caps", caps, check=False)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "o").exists()


def test_negative_cap_is_refused(tmp_path):
    r = _ut("front", "--algo", "cv", "--scenario", "random", "--caps=-1,2", "--out",
            str(tmp_path / "o"), check=False)
    assert r.returncode == 2 and "every cap must be a finite number >= 0" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_delay_study_sets_tableii(tmp_path, monkeypatch, capsys):
    """--sets tableii flies <algo>-2d-<scenario>-tableii; missing ones are named in one line."""
    import shutil

    import traffic_algos.algorithms.params as params_mod
    from uavtraffic.cli import main

    real = params_mod.PARAMSETS_DIR
    empty = tmp_path / "none"
    empty.mkdir()
    monkeypatch.setattr(params_mod, "PARAMSETS_DIR", empty)
    assert main(["delay-study", "--sets", "tableii", "--n", "10"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no shipped set cv-2d-random-tableii" in err[0]
    assert "fifo-2d-line-tableii" in err[0]
    fake = tmp_path / "paramsets"
    for sc in ("random", "star", "edge", "cross", "line"):     # CV's five rows only
        shutil.copytree(real / f"cv-2d-{sc}-tableii", fake / f"cv-2d-{sc}-tableii")
    monkeypatch.setattr(params_mod, "PARAMSETS_DIR", fake)
    assert main(["delay-study", "--sets", "tableii", "--algos", "cv", "--n", "10", "--seeds", "1",
                 "--duration", "40", "--workers", "1", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["rows"]
    assert [x["set"] for x in rows] == [f"cv-2d-{sc}-tableii" for sc in
                                        ("random", "star", "edge", "cross", "line")]
    assert all(x["paper"] is not None for x in rows)
    assert main(["delay-study", "--sets", "tableii", "--n", "10"]) == 2    # FIFO's are missing
    assert "fifo-2d-random-tableii" in capsys.readouterr().err

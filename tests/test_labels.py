"""Honest labels: a set no evolution improved is called that in its provenance, in
``uavtraffic paramsets`` and in the README table script."""
import json
import subprocess
import sys
from pathlib import Path

from traffic_algos.algorithms.labels import EVOLVED, HAND_TUNED, UNFINISHED, UNIMPROVED, label
from traffic_algos.algorithms.params import PARAMSETS_DIR, shipped_sets

ROOT = Path(__file__).resolve().parent.parent


def _prov(name: str) -> dict:
    return json.loads((PARAMSETS_DIR / name / "provenance.json").read_text())


def test_label_follows_the_final_choice():
    assert label({"final_selection": {"chosen": "start"}}) == UNIMPROVED
    assert label({"final_selection": {"chosen": "mean"}}) == EVOLVED
    assert label({"final_selection": None}) == UNFINISHED
    assert label(None) == HAND_TUNED


def test_every_shipped_provenance_carries_its_label():
    for name in shipped_sets():
        prov = _prov(name)
        chosen = prov["final_selection"]["chosen"]
        assert prov["label"] == (UNIMPROVED if chosen == "start" else EVOLVED), name
        assert prov["improved_by_evolution"] is (chosen != "start"), name
    assert _unimproved()          # some shipped sets are the start unchanged: the labels matter


def _unimproved() -> list[str]:
    """The shipped sets no evolution improved (their start won the final selection)."""
    return [n for n in shipped_sets() if _prov(n)["final_selection"]["chosen"] == "start"]


def test_listing_and_table_say_it():
    r = subprocess.run([sys.executable, "-m", "uavtraffic", "paramsets", "--json"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    rows = {x["name"]: x for x in json.loads(r.stdout)["paramsets"]}
    assert set(rows) == set(shipped_sets())
    for name, x in rows.items():
        assert x["label"] == _prov(name)["label"]
        assert ("NOT improved" in x["description"]) == (x["label"] == UNIMPROVED)
    r = subprocess.run([sys.executable, "-m", "uavtraffic", "paramsets"], capture_output=True,
                       text=True, timeout=60)
    for name in _unimproved():
        line = next(ln for ln in r.stdout.splitlines() if ln.split()[:1] == [name])
        assert "NOT improved by evolution" in line, line
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "shipped_table.py")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    for ln in r.stdout.splitlines()[2:]:
        name = ln.split("`")[1]
        assert ("not improved" in ln) == (_prov(name)["label"] == UNIMPROVED), ln


def test_a_new_evolution_labels_itself(tmp_path):
    out = tmp_path / "ev"
    r = subprocess.run([sys.executable, "-m", "uavtraffic", "evolve", "--algo", "cv",
                        "--scenario", "random", "--n", "10", "--duration", "40", "--popsize", "3",
                        "--generations", "1", "--final-seeds", "1", "--workers", "1",
                        "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    prov = json.loads((out / "provenance.json").read_text())
    assert prov["label"] == (UNIMPROVED if prov["final_selection"]["chosen"] == "start" else EVOLVED)

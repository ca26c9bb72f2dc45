"""scripts/evolve_shipped.py --tableii: the ten constrained evolutions and their shipping rule."""
import importlib.util
import json
from pathlib import Path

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

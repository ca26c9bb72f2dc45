"""`uavtraffic sim` as a user runs it: JSON keys, table, and bad input → one line, exit 2."""
import json
from pathlib import Path

import pytest

from conftest import uav
from traffic_algos.algorithms.params import default_params

KEYS = {"v_eff", "collision_risk", "collisions", "flux", "fitness", "min_separation", "mfp",
        "sim_s", "wall_s"}


def test_json_output_has_the_contract_keys():
    r = uav("sim", "--n", "20", "--duration", "60", "--seed", "2", "--json", "--algo", "fifo")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert KEYS <= set(d)
    assert d["sim_s"] == pytest.approx(60.0) and d["mfp"] == 25.0 and d["v_eff"] > 0


def test_table_output_and_params_file(tmp_path):
    f = tmp_path / "cv.json"
    default_params("cv").save(f)
    r = uav("sim", "--n", "10", "--duration", "40", "--params", str(f), "--scenario", "star",
            "--dim", "3")
    assert r.returncode == 0, r.stderr
    assert "effective velocity" in r.stdout and "collisions" in r.stdout and "STAR 3D" in r.stdout


@pytest.mark.parametrize("args, needle", [
    (["--n", "-3"], "--n"), (["--scenario", "spiral"], "--scenario"), (["--mfp", "0"], "--mfp"),
    (["--algo", "ant"], "--algo"), (["--duration", "nan"], "--duration"), (["--t-del", "-1"], "--t-del"),
    (["--params", "/nonexistent.json"], "cannot read"), (["--n", "5000", "--mfp", "0.01", "--r-target", "0.5"], "cannot place"),
])
def test_nonsense_gets_one_line_and_exit_2(args, needle):
    r = uav("sim", *args)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and needle in r.stderr
    assert "Traceback" not in r.stderr


def test_out_of_range_param_file(tmp_path):
    d = default_params("fifo").to_dict()
    d["alpha_fifo"] = 3.0
    f = tmp_path / "p.json"
    f.write_text(json.dumps(d))
    r = uav("sim", "--algo", "fifo", "--params", str(f))
    assert r.returncode == 2 and "alpha_fifo" in r.stderr and r.stderr.count("\n") == 1


def test_log_records_collision_events(tmp_path):
    from logs.reader import read_run

    f = tmp_path / "dense.mcap"
    import traffic_algos

    # the hand-tuned set with its repulsion cut to 0.5 m/s: collisions by the hundred on any
    # seed (with full repulsion they are rare here: 0 or 1 per run)
    weak = json.loads((Path(traffic_algos.__file__).parent / "paramsets" / "cv_default.json").read_text())
    weak["v_rep_m_s"] = 0.5
    (tmp_path / "weak.json").write_text(json.dumps(weak))
    r = uav("sim", "--n", "30", "--mfp", "10", "--duration", "100", "--seed", "0", "--json", "--r-target", "5",
            "--params", str(tmp_path / "weak.json"), "--log", str(f))
    assert r.returncode == 0, r.stderr
    printed = json.loads(r.stdout)
    events = [e for e in read_run(f).events if e["kind"] == "collision"]
    assert printed["collisions"] >= 20 and len(events) == printed["collisions"]
    assert all(e["t_s"] >= 30.0 for e in events)


def test_progress_bar_on_a_terminal_only():
    import io

    from uavtraffic.commands.sim import progress_bar

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    tty, pipe = Tty(), io.StringIO()
    for stream in (tty, pipe):
        show = progress_bar(stream, after_s=0.0)
        for frac in (0.25, 0.5, 1.0):
            show(frac)
    assert "50.0 %" in tty.getvalue() and tty.getvalue().endswith("100.0 %\n")
    assert pipe.getvalue() == ""

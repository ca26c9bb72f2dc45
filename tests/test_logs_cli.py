"""`uavtraffic metrics` / `log info` / bad files: metrics from the log equal the run's."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from mcap.reader import make_reader

from logs.mcap_log import STATE_TOPIC
from logs.metrics import compute_metrics
from logs.synth import synth_config, synth_fleet, write_synth_log
from uavtraffic.cli import main


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("cli") / "synth.mcap")
    return path, write_synth_log(path, synth_fleet(synth_config(12, 80.0, seed=5)))


def test_metrics_from_fast_path_log_equal_the_run(tmp_path, capsys):
    log = str(tmp_path / "sim.mcap")
    code, out, _ = run_cli(capsys, "sim", "--n", "20", "--duration", "60", "--seed", "2",
                           "--json", "--log", log)
    assert code == 0
    ran = json.loads(out)
    code, out, _ = run_cli(capsys, "metrics", log, "--json")
    assert code == 0
    got = json.loads(out)
    assert got["complete"] is True and got["seed"] == 2
    for key in ("collisions", "n", "samples"):
        assert got[key] == ran[key], key
    for key in ("v_eff", "collision_risk", "flux", "fitness", "min_separation", "mfp",
                "window_s"):
        assert got[key] == pytest.approx(ran[key], rel=1e-9, abs=1e-12), key
    code, out, _ = run_cli(capsys, "metrics", log)
    assert code == 0 and "effective velocity" in out and "collisions" in out


def test_metrics_from_log_equal_in_memory(synth, capsys):
    path, run = synth
    cfg = run.config
    mem = compute_metrics(run.times_s, run.pos_ned_m, run.vel_ned_m_s, run.tgt_last_ned_m,
                          run.tgt_next_ned_m, v0_m_s=cfg["v0_m_s"], mfp_m=cfg["mfp_m"],
                          r_coll_m=cfg["r_coll_m"], transient_s=cfg["transient_s"])
    code, out, _ = run_cli(capsys, "metrics", path, "--json")
    assert code == 0
    got = json.loads(out)
    for key, value in mem.to_dict().items():
        assert got[key] == value, key               # same arrays (float64) → identical


def test_log_info(synth, capsys):
    path, run = synth
    code, out, _ = run_cli(capsys, "log", "info", path)
    assert code == 0
    assert "12 vehicles" in out and "status: complete" in out
    assert "/uavtraffic/fleet_state" in out and "seed=5" in out
    code, out, _ = run_cli(capsys, "log", "info", path, "--json")
    info = json.loads(out)
    counts = {c["topic"]: c["messages"] for c in info["channels"]}
    assert counts["/uavtraffic/fleet_state"] == len(run.times_s)
    assert info["end_s"] == pytest.approx(80.0) and info["complete"]
    assert info["config"]["n"] == 12 and "numpy" in info["versions"]


def _damaged_at(good: str, command: str) -> int:
    """Where to damage a log so that ``command`` reads the damage: a chunk holding the fleet
    state (metrics, plot, replay's rebuilt telemetry), one holding the Foxglove/MAVLink
    channels (export-tlog); log info reads only the summary (damaged at the file's end)."""
    with open(good, "rb") as f:
        summary = make_reader(f).get_summary()
    state = next(c for c, ch in summary.channels.items() if ch.topic == STATE_TOPIC)
    chunks = [ci for ci in summary.chunk_indexes
              if (state in ci.message_index_offsets) == (command != "export-tlog")]
    ci = chunks[len(chunks) // 2]
    return ci.chunk_start_offset + ci.chunk_length // 2


def _bad_files(tmp_path, good: str, command: str = "metrics") -> dict[str, str]:
    data = open(good, "rb").read()
    files = {}
    (tmp_path / "text.mcap").write_text("hello, not an mcap file\n")
    files["not mcap"] = str(tmp_path / "text.mcap")
    (tmp_path / "empty.mcap").write_bytes(b"")
    files["empty"] = str(tmp_path / "empty.mcap")
    (tmp_path / "head.mcap").write_bytes(data[:40])
    files["truncated beyond repair"] = str(tmp_path / "head.mcap")
    flipped = bytearray(data)
    mid = len(data) - 200 if command == "info" else _damaged_at(good, command)
    flipped[mid:mid + 64] = bytes(64)             # zero 64 bytes that the command reads
    (tmp_path / "corrupt.mcap").write_bytes(bytes(flipped))
    files["corrupt"] = str(tmp_path / "corrupt.mcap")
    files["missing"] = str(tmp_path / "nope.mcap")
    return files


@pytest.mark.parametrize("command", [("metrics",), ("log", "info"), ("plot",),
                                     ("log", "export-tlog", "--vehicle", "1"), ("replay",)])
def test_bad_files_one_line_exit_2(synth, tmp_path, capsys, command):
    what_reads = command[1] if command[0] == "log" else command[0]
    for what, path in _bad_files(tmp_path, synth[0], what_reads).items():
        argv = [*command[:2 if command[0] == "log" else 1], path, *command[2:]]
        if command[0] == "plot":
            argv += ["--out", str(tmp_path / "plots")]
        code, out, err = run_cli(capsys, *argv)
        assert code == 2, (what, command, out, err)
        assert len(err.strip().splitlines()) == 1 and "error" in err, (what, err)


def test_bad_file_subprocess_no_traceback(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + bytes(200))
    p = subprocess.run([sys.executable, "-m", "uavtraffic", "metrics", str(bad)],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1


def test_truncated_file_reads_prefix_and_says_what_is_missing(tmp_path, capsys):
    path = str(tmp_path / "t.mcap")
    write_synth_log(path, synth_fleet(synth_config(10, 200.0, seed=1)), chunk_size=64 * 1024)
    data = open(path, "rb").read()
    cut = str(tmp_path / "cut.mcap")
    open(cut, "wb").write(data[: int(len(data) * 0.6)])
    code, out, err = run_cli(capsys, "metrics", cut, "--json")
    assert code == 0
    got = json.loads(out)
    assert got["complete"] is False and "missing" in got["missing"]
    assert 60.0 < got["sim_s"] < 190.0
    code, out, _ = run_cli(capsys, "log", "info", cut)
    assert code == 0 and "truncated" in out and "of the configured 200.0 s missing" in out
    code, out, err = run_cli(capsys, "metrics", cut)
    assert code == 0 and "truncated" in err


def test_metrics_table_prints_n_a_without_a_unit(tmp_path, capsys):
    """No pair within 12 m: the separation row reads "n/a", not "n/a m"; a log's heading
    takes the MFP given on the command line over the recorded one."""
    log = str(tmp_path / "sparse.mcap")
    # 3 agents in a huge arena never come within 12 m of each other
    code, out, err = run_cli(capsys, "sim", "--n", "3", "--mfp", "400", "--duration", "60",
                             "--log", log)
    assert code == 0, err
    row = [line for line in out.splitlines() if "minimum separation" in line]
    assert row and row[0].split()[-1] == "n/a", out
    code, out, _ = run_cli(capsys, "metrics", log, "--mfp", "300")
    assert code == 0
    assert out.splitlines()[0] == f"uavtraffic metrics: {log}: CV RANDOM 2D, N=3, MFP=300 m, seed=0"
    row = [line for line in out.splitlines() if "minimum separation" in line]
    assert row[0].split()[-1] == "n/a", out

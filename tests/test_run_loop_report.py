"""`run --json` reports the loop's health: the late-tick share (real time), each process's
CPU seconds, and how the radio was packed (batched by default, --no-radio-batch)."""
from __future__ import annotations

import json

import pytest

from conftest import UAV
from test_sitl_util import run_on_free_ports


def _run(tmp_path, name: str, *extra: str) -> dict:
    p = run_on_free_ports(lambda port: UAV + [
        "run", "--n", "4", "--mfp", "30", "--duration", "31", "--json", "--base-port",
        str(port), "--log", str(tmp_path / f"{name}.mcap"), *extra], n=4, timeout=240)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_run_json_reports_late_share_cpu_and_radio_packing(tmp_path):
    rt = _run(tmp_path, "realtime", "--speed", "4", "--companion-procs", "2")
    assert rt["late_tick_share"] == pytest.approx(rt["late"] / rt["ticks"])
    assert 0.0 <= rt["late_tick_share"] <= 1.0 and rt["ticks"] > 400
    cpu = rt["cpu_s"]
    assert cpu["sitl"] > 0 and len(cpu["companions"]) == 2 and min(cpu["companions"]) > 0
    assert cpu["total"] == pytest.approx(cpu["sitl"] + sum(cpu["companions"]), abs=2e-3)
    vehicle_s = 4 * (rt["t0_s"] + rt["sim_s"])
    assert cpu["per_vehicle_s"] == pytest.approx(cpu["total"] / vehicle_s, rel=1e-3)
    s = rt["sitl"]
    assert s["radio_batch"] is True and 0 < s["radio_datagrams"] < s["radio_relayed"]
    assert s["datagrams_out"] < s["frames_out"]
    ls = _run(tmp_path, "lockstep", "--no-radio-batch")     # lockstep: no late ticks to share
    assert ls["late_tick_share"] is None and ls["cpu_s"]["sitl"] > 0
    assert ls["sitl"]["radio_batch"] is False
    assert ls["sitl"]["radio_datagrams"] == ls["sitl"]["radio_relayed"] > 0

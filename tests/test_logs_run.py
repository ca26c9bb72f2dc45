"""A real MAVLink run (`uavtraffic run`: SITL + companions over UDP) logged to MCAP:
metrics from the log equal what the run printed; every recorded frame is valid MAVLink."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest
from mcap.reader import make_reader
from pymavlink.dialects.v20 import common as mav

from logs.tlog import iter_frames, select_channels
from test_sitl_util import free_base


@pytest.fixture(scope="module")
def mavlink_run(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("run") / "run.mcap")
    for _ in range(4):                      # retry on a port clash with other tests
        base = free_base(5)
        p = subprocess.run([sys.executable, "-m", "uavtraffic", "run", "--n", "5", "--duration",
                            "35", "--seed", "3", "--json", "--log", path, "--base-port",
                            str(base)], capture_output=True, text=True, timeout=180)
        if p.returncode == 0:
            return path, json.loads(p.stdout.strip().splitlines()[-1])
        if "in use" not in p.stderr:
            break
    pytest.fail(f"uavtraffic run failed: {p.stderr.strip()[-300:]}")


def test_metrics_from_mavlink_run_log_equal_the_run(mavlink_run):
    path, ran = mavlink_run
    p = subprocess.run([sys.executable, "-m", "uavtraffic", "metrics", path, "--json"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout)
    assert got["complete"] is True
    for key in ("v_eff", "collision_risk", "collisions", "flux", "fitness", "min_separation",
                "mfp", "n", "samples"):
        assert got[key] == ran[key], key


def test_mavlink_run_log_is_valid_mcap_and_valid_mavlink(mavlink_run):
    path, _ = mavlink_run
    with open(path, "rb") as f:
        topics = {c.topic for _, c, _ in make_reader(f, validate_crcs=True).iter_messages()}
    assert {"/uavtraffic/fleet_state", "/tf", "/map/v5"} <= topics
    chans = select_channels(path, None, ("offboard", "gcs", "radio"), ("in", "out"))
    assert {c["metadata"]["link"] for c in chans.values()} >= {"offboard", "radio"}
    parser = mav.MAVLink(None)
    parser.robust_parsing = False
    n = 0
    for _, cid, frame in iter_frames(path, set(chans)):
        msgs = parser.parse_buffer(frame)
        assert msgs and len(msgs) == 1, chans[cid]["topic"]
        n += 1
    assert n > 1000

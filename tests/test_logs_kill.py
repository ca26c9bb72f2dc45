"""A SIGKILLed writer leaves a file that metrics and log info still read (flush ≤ 1 s)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest

from logs.reader import read_run
from uavtraffic.cli import main

WRITER = r"""
import sys, time
import numpy as np
from logs.mcap_log import RunLogWriter
from logs.synth import synth_config, synth_fleet
cfg = synth_config(8, 600.0, seed=4)
run = synth_fleet(cfg)
w = RunLogWriter(sys.argv[1], cfg, 8, "sitl")
print("started", flush=True)
wall0 = time.monotonic()
for k, t in enumerate(run.times_s):          # 10 Hz samples, 20 sim-s per wall second
    time.sleep(max(0.0, wall0 + t / 20.0 - time.monotonic()))
    w.state(t, run.pos_ned_m[k], run.vel_ned_m_s[k], np.zeros(8))
    w.targets(t, run.tgt_last_ned_m[k], run.tgt_next_ned_m[k])
    w.mavlink(t, k % 8, "gcs", "out", b"\xfe\x00\x00\x01\x01\x00\x00\x00")
    if k == 600:                              # t = 60 s written (3 s of wall time unloaded)
        print("at 60", flush=True)
"""


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_sigkilled_writer_leaves_readable_prefix(tmp_path, capsys):
    path = str(tmp_path / "killed.mcap")
    proc = subprocess.Popen([sys.executable, "-c", WRITER, path], stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout.readline().strip() == "started"
        assert proc.stdout.readline().strip() == "at 60"     # however slowly it got there
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    log = read_run(path)
    assert log.truncated and "truncated" in log.missing
    # at most one flush interval (0.9 s wall ≤ 18 sim-s at 20 sim-s per wall-s) is lost;
    # the writer cannot outrun its pace by much between printing and the kill
    assert 60 - 20 <= log.times_s[-1] <= 60 + 40, log.times_s[-1]
    assert log.pos_ned_m.shape[1] == 8
    code = main(["metrics", path, "--json"])
    out, err = capsys.readouterr()
    assert code == 0 and json.loads(out)["complete"] is False
    assert "of the configured 600.0 s missing" in err or "missing" in json.loads(out)["missing"]
    code = main(["log", "info", path])
    out, _ = capsys.readouterr()
    assert code == 0 and "status: file truncated" in out and "s missing" in out
    assert "/mavlink/v*/" in out

"""`uavtraffic replay` gives a ground station what the SITL's GCS link gives: a real `run`
log (offboard link, whose companions switch GLOBAL_POSITION_INT off) replayed to a real
pymavlink listener on loopback carries moving positions for every vehicle."""
from __future__ import annotations

import random
import socket
import subprocess
import sys
import time
from collections import defaultdict

import numpy as np
import pytest
from pymavlink import mavutil

from logs.geo import geodetic_to_ned
from logs.reader import read_run
from logs.synth import synth_config, synth_fleet, write_synth_log
from test_sitl_util import free_base, gcs_listeners, heartbeat_sysids

PY = [sys.executable, "-m", "uavtraffic"]
GCS_TYPES = {"HEARTBEAT", "SYS_STATUS", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "ATTITUDE",
             "VFR_HUD"}


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def run_log(tmp_path_factory):
    """A short real `uavtraffic run` (SITL + companions over UDP), 3 vehicles."""
    path = str(tmp_path_factory.mktemp("replay") / "run.mcap")
    for _ in range(4):                      # retry on a port clash with other tests
        base = random.randrange(21000, 60000, 100)
        p = subprocess.run(PY + ["run", "--n", "3", "--mfp", "30", "--duration", "32", "--seed",
                                 "1", "--json", "--log", path, "--base-port", str(base)],
                           capture_output=True, text=True, timeout=240)
        if p.returncode == 0:
            return path
        if "in use" not in p.stderr:
            break
    pytest.fail(f"uavtraffic run failed: {p.stderr.strip()[-300:]}")


def _listen(argv: list[str], port: int, timeout_s: float = 60.0) -> tuple[list, str]:
    """Run `uavtraffic replay …` and collect what a pymavlink GCS on ``port`` receives."""
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    got = []
    proc = subprocess.Popen(PY + argv + ["--gcs", f"udp:127.0.0.1:{port}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + timeout_s
        idle = 0
        while time.monotonic() < deadline and idle < 3:
            m = listener.recv_match(blocking=True, timeout=0.5)
            if m is not None:
                if m.get_type() != "BAD_DATA":
                    got.append(m)
                idle = 0
            elif proc.poll() is not None:
                idle += 1
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        listener.close()
    assert proc.returncode == 0, err
    return got, out


def _by_vehicle(msgs, kind: str) -> dict[int, list]:
    out = defaultdict(list)
    for m in msgs:
        if m.get_type() == kind:
            out[m.get_srcSystem()].append(m)
    return out


@pytest.mark.slow
def test_run_log_replay_gives_every_vehicle_moving_positions(run_log):
    log = read_run(run_log)
    home = tuple(log.config.get("home") or (47.397742, 8.545594, 488.0))
    msgs, out = _listen(["replay", run_log, "--speed", "8", "--base-port", str(_free_port())],
                        _free_port())
    assert "rebuilt from the fleet state: ATTITUDE" in out and "GLOBAL_POSITION_INT" in out
    types = {m.get_type() for m in msgs}
    assert GCS_TYPES <= types and "LOCAL_POSITION_NED" in types    # recorded frames still go
    gpi = _by_vehicle(msgs, "GLOBAL_POSITION_INT")
    assert sorted(gpi) == [1, 2, 3]
    span_s = float(log.times_s[-1] - log.times_s[0])
    for sysid, ms in gpi.items():
        t = np.array([m.time_boot_ms for m in ms]) / 1000.0
        assert np.all(np.diff(t) > 0), f"vehicle {sysid}: time_boot_ms not increasing"
        assert len(ms) / (t[-1] - t[0]) >= 2.0 and t[-1] - t[0] > 0.9 * span_s
        lla = np.array([[m.lat / 1e7, m.lon / 1e7, m.alt / 1e3] for m in ms])
        ned = geodetic_to_ned(lla, home)
        assert np.ptp(ned[:, 0]) + np.ptp(ned[:, 1]) > 20.0, f"vehicle {sysid} does not move"
        for axis in range(3):                  # where the log says the vehicle was
            truth = np.interp(t, log.times_s, log.pos_ned_m[:, sysid - 1, axis])
            assert np.max(np.abs(ned[:, axis] - truth)) < 0.05
    for kind, hz in (("HEARTBEAT", 1.0), ("SYS_STATUS", 1.0), ("GPS_RAW_INT", 1.0),
                     ("ATTITUDE", 5.0), ("VFR_HUD", 4.0)):
        per = _by_vehicle(msgs, kind)
        assert sorted(per) == [1, 2, 3], kind
        assert all(len(v) >= 0.7 * hz * span_s for v in per.values()), kind
    for sysid in (1, 2, 3):                    # one sequence per vehicle: no false "loss"
        seq = [m.get_seq() for m in msgs if m.get_srcSystem() == sysid]
        steps = np.diff(seq) % 256
        assert np.mean(steps == 1) > 0.99


def test_sim_log_without_mavlink_replays_positions_too(tmp_path):
    """A `sim` log has no MAVLink at all: everything a GCS needs is rebuilt from the state."""
    path = str(tmp_path / "sim.mcap")
    write_synth_log(path, synth_fleet(synth_config(2, 4.0, seed=3)), source="sim")
    msgs, _ = _listen(["replay", path, "--speed", "4", "--base-port", str(_free_port())],
                      _free_port())
    gpi = _by_vehicle(msgs, "GLOBAL_POSITION_INT")
    assert sorted(gpi) == [1, 2] and all(len(v) >= 15 for v in gpi.values())
    hb = _by_vehicle(msgs, "HEARTBEAT")
    assert all(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED for v in hb.values()
               for m in v)
    assert {m.get_type() for m in msgs} == GCS_TYPES


def test_a_recorded_gcs_stream_is_replayed_as_recorded(tmp_path):
    """A log whose GCS link carries HEARTBEAT and GLOBAL_POSITION_INT (as `sitl --log` does):
    those go as recorded (same payloads), only the rest of the GCS stream is rebuilt."""
    from logs.replay import replay
    from logs.tlog import iter_frames, select_channels
    from sitl.gcs_replay import gcs_augment

    path = str(tmp_path / "gcs.mcap")
    write_synth_log(path, synth_fleet(synth_config(2, 6.0, seed=7)),
                    mavlink_rates={("gcs", "out"): {"HEARTBEAT": 1, "GLOBAL_POSITION_INT": 5}})
    chans = select_channels(path, None, ("gcs",), ("out",))
    recorded = [f for _, _, f in iter_frames(path, set(chans))]
    payload = {bytes(f[10:-2]) for f in recorded if f[7] == 33}
    rebuilt: dict[str, int] = {}
    sent = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        replay(path, gcs=f"udp:127.0.0.1:{rx.getsockname()[1]}", speed=100.0,
               base_port=_free_port(), augment=gcs_augment(None, rebuilt),
               on_frame=lambda s, t, f: sent.append(f))
    gpi = [f for f in sent if f[7] == 33]
    assert len(gpi) == sum(1 for f in recorded if f[7] == 33) == 2 * 31
    assert {bytes(f[10:-2]) for f in gpi} == payload            # as recorded, re-sequenced only
    assert sorted(rebuilt) == ["ATTITUDE", "GPS_RAW_INT", "SYS_STATUS", "VFR_HUD"]


def test_past_250_vehicles_each_port_group_replays_to_its_own_gcs_port(tmp_path):
    """252 vehicles: 1-250 go to the GCS port, 251-252 (system ids 1-2 again) to the next
    one, as the live SITL sends them."""
    path = str(tmp_path / "big.mcap")
    write_synth_log(path, synth_fleet(synth_config(252, 3.0, seed=1)), source="sim")
    gcs = free_base(2)
    socks = gcs_listeners(gcs, 2)
    p = subprocess.Popen([sys.executable, "-m", "uavtraffic", "replay", path, "--speed", "4",
                          "--gcs", f"udp:127.0.0.1:{gcs}", "--base-port", str(free_base(252))],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        seen = heartbeat_sysids(socks, lambda: p.poll() is not None)
        assert p.returncode == 0, p.stderr.read()
    finally:
        if p.poll() is None:
            p.kill()
        for s in socks:
            s.close()
    assert seen[0] == set(range(1, 251)) and seen[1] == {1, 2}

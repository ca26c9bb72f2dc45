"""Faithful failsafes and security: disarm in the air (refused; forced → falls and crashes,
logged), only the offboard link feeds the radio, non-loopback binds need signing, companions
verify signatures, a companion's TCP link reconnects."""
from __future__ import annotations

import math
import socket
import subprocess
import sys
import threading
import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav2

from autopilot_bridge.link import Link
from logs.mavframe import FrameTx
from logs.reader import read_run
from test_sitl_util import GCS_BIND_OFFSET, command, connect, free_base, latest, sitl

M = mavutil.mavlink
PY = [sys.executable, "-m", "uavtraffic"]
KEY = bytes(range(32))


def test_disarm_in_air_refused_forced_falls_and_crashes(tmp_path) -> None:
    log = tmp_path / "fall.mcap"
    with sitl(1, "--speed", "2", "--log", str(log)) as s:
        m = connect(s.remote(0))
        assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        home_amsl = latest(m, "HOME_POSITION").altitude * 1e-3
        assert command(m, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
                       home_amsl + 10.0) == M.MAV_RESULT_ACCEPTED
        t0 = time.monotonic()
        while latest(m, "LOCAL_POSITION_NED").z > -9.0:
            assert time.monotonic() - t0 < 20
        assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED
        assert m.motors_armed()
        assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == M.MAV_RESULT_ACCEPTED
        falling = latest(m, "EXTENDED_SYS_STATE")
        assert falling.landed_state == M.MAV_LANDED_STATE_IN_AIR
        vz_max, t0 = 0.0, time.monotonic()
        while time.monotonic() - t0 < 10:
            p = latest(m, "LOCAL_POSITION_NED")
            vz_max = max(vz_max, p.vz)
            if p.z > -0.05 and latest(m, "EXTENDED_SYS_STATE").landed_state == \
                    M.MAV_LANDED_STATE_ON_GROUND:
                break
        assert p.z > -0.05, p
        assert vz_max > 8.0                     # free fall from 10 m: ~14 m/s at impact
        assert not m.motors_armed()
        summary = s.stop()
    assert summary["crashes"] == 1
    crash = [e for e in read_run(str(log)).events if e["kind"] == "crash"]
    assert len(crash) == 1 and "hit the ground" in crash[0]["text"]


def test_only_the_offboard_link_feeds_the_radio() -> None:
    with sitl(2, "--speed", "4", "--t-del", "0.2") as s:
        m1 = connect(s.remote(1))
        tx = FrameTx(1, 191)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

        def utm(tag: bytes) -> bytes:
            return tx.frame(340, mav2.MAVLink_utm_global_position_message.unpacker.pack(
                0, 473977420, 85455940, 488000, 0, 473977420, 85455940, 488000, 0, 0, 0,
                0, 0, 0, 20, *tag.ljust(18, b"\0"), 2, 0))
        for _ in range(5):
            sock.sendto(utm(b"via-gcs"), ("127.0.0.1", s.base + GCS_BIND_OFFSET))
            sock.sendto(utm(b"via-offboard"), ("127.0.0.1", s.base))
            time.sleep(0.05)
        heard, t0 = set(), time.monotonic()
        while time.monotonic() - t0 < 2.0:
            msg = m1.recv_match(type="UTM_GLOBAL_POSITION", blocking=True, timeout=0.2)
            if msg is not None:
                heard.add(bytes(msg.uas_id).rstrip(b"\0"))
        summary = s.stop()
    assert heard == {b"via-offboard"}, heard
    assert summary["radio_relayed"] == 5


def test_non_loopback_bind_needs_signing_or_insecure() -> None:
    r = subprocess.run(PY + ["sitl", "--bind", "0.0.0.0", "--quiet"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "--signing-key" in lines[0] and "--insecure" in lines[0]
    base = free_base(1)
    for extra, warned in ((["--insecure"], True), (["--signing-key", KEY.hex()], False)):
        r = subprocess.run(PY + ["sitl", "--bind", "0.0.0.0", "--n", "1", "--no-gcs", "--quiet",
                                 "--base-port", str(base), "--duration", "0.2", *extra],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        assert ("WARNING: --insecure" in r.stderr) == warned, r.stderr


def test_companion_verifies_signatures_and_counts_rejections() -> None:
    with sitl(2, "--speed", "4", "--signing-key", KEY.hex(), "--t-del", "0.2") as s:
        link = Link(f"udpin:127.0.0.1:{s.remote(0)}", target_sysid=1, signing_key=KEY)
        try:
            link.run(link.connect())
            hb = link.telemetry.heartbeats
            mode = link.telemetry.custom_mode
            # forged, unsigned HEARTBEATs "from the autopilot" to the companion's port
            forged = FrameTx(1, 1).frame(0, mav2.MAVLink_heartbeat_message.unpacker.pack(
                6 << 16, 2, 12, 1 | 128, 4, 3))
            bad_key = FrameTx(1, 1, __import__("logs.mavframe").mavframe.Signer(bytes(32)))
            forged_signed = bad_key.frame(0, mav2.MAVLink_heartbeat_message.unpacker.pack(
                6 << 16, 2, 12, 1 | 128, 4, 3))
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            for _ in range(5):
                sock.sendto(forged, ("127.0.0.1", s.remote(0)))
                sock.sendto(forged_signed, ("127.0.0.1", s.remote(0)))
            link.spin(1.0)
            assert link.telemetry.heartbeats > hb                 # the real, signed ones still count
            assert link.telemetry.custom_mode == mode and not link.telemetry.armed
            assert link.rejected == {"unsigned": 5, "bad_signature": 5}
        finally:
            link.close()


class FakeTcpAutopilot(threading.Thread):
    """Accepts one TCP client at a time and sends it HEARTBEATs at 20 Hz."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(1)
        self.srv.settimeout(0.2)
        self.port = self.srv.getsockname()[1]
        self.accepted = 0
        self.drop = threading.Event()
        self.done = False

    def run(self) -> None:
        tx = FrameTx(1, 1)
        hb = mav2.MAVLink_heartbeat_message.unpacker.pack(0, 2, 12, 1, 3, 3)
        while not self.done:
            try:
                c, _ = self.srv.accept()
            except socket.timeout:
                continue
            self.accepted += 1
            while not self.done and not self.drop.is_set():
                try:
                    c.sendall(tx.frame(0, hb))
                except OSError:
                    break
                time.sleep(0.05)
            c.close()
            self.drop.clear()


def test_tcp_link_reconnects() -> None:
    ap = FakeTcpAutopilot()
    ap.start()
    link = Link(f"tcp:127.0.0.1:{ap.port}", target_sysid=1)
    try:
        link.spin(0.5)
        before = link.telemetry.heartbeats
        assert before >= 3 and ap.accepted == 1
        ap.drop.set()                                   # the autopilot side hangs up
        link.spin(3.0)
        assert ap.accepted == 2 and link.reconnects == 1
        after = link.telemetry.heartbeats
        link.spin(0.5)
        assert link.telemetry.heartbeats > after + 3          # heartbeats flow again
    finally:
        ap.done = True
        link.close()
        ap.join(2)

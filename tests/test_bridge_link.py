"""autopilot_bridge wire/link against pymavlink peers on 127.0.0.1."""
from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav

from autopilot_bridge import wire
from autopilot_bridge.link import (CMD_ARM_DISARM, MAV_COMP_ID_ONBOARD_COMPUTER,
                                   MAV_TYPE_ONBOARD_CONTROLLER, WANTED, CommandError,
                                   ConnectTimeout, Link, parse_url)
from autopilot_bridge.neighbours import NeighbourTable
from conftest import free_udp_port as free_port
from logs.framescan import scan_frames
from logs.geo import DEFAULT_HOME, geodetic_to_ned
from logs.identity import uas_id_of
from test_sitl_util import free_base


def test_parse_url_forms():
    assert str(parse_url("udpin:127.0.0.1:14540")) == "udpin:127.0.0.1:14540"
    assert parse_url("udp:0.0.0.0:14550").kind == "udpin"
    assert parse_url("127.0.0.1:14551").kind == "udpin"
    assert parse_url("udpout:localhost:14580").kind == "udpout"
    assert parse_url("tcp:127.0.0.1:5760").port == 5760
    for bad in ("serial:/dev/ttyUSB0:57600", "udpin:127.0.0.1", "udpin:h:99999", "udpin:h:x"):
        with pytest.raises(ValueError):
            parse_url(bad)


def test_frames_roundtrip_with_pymavlink():
    """Our packer's frames decode in pymavlink; pymavlink's frames decode in our scanner."""
    pk = wire.Packer(3, 191)
    frame = pk.message(wire.SET_POSITION_TARGET_LOCAL_NED, 1200, 0.0, 0.0, 0.0, 1.5, -2.0, 0.0,
                       0.0, 0.0, 0.0, 0.0, 0.0, 3527, 3, 1, 1)
    m = mav.MAVLink(None)
    msg = m.parse_char(frame)
    assert msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
    assert (msg.time_boot_ms, msg.vx, msg.vy, msg.type_mask) == (1200, 1.5, -2.0, 3527)
    assert (msg.get_srcSystem(), msg.get_srcComponent()) == (3, 191)
    src = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    buf = (src.local_position_ned_encode(400, 1.0, 2.0, -20.0, 0.5, 0.0, 0.0).pack(src)
           + b"\x00garbage" + src.heartbeat_encode(18, 12, 0, 6 << 16, 4).pack(src))
    got = scan_frames(buf, wanted=wire.STRUCTS, mavlink1=True).frames
    assert [g.msgid for g in got] == [wire.LOCAL_POSITION_NED, wire.HEARTBEAT]
    t_ms, x, y, z, *_ = wire.STRUCTS[got[0].msgid].unpack_from(got[0].payload)
    assert (t_ms, x, y, z) == (400, 1.0, 2.0, -20.0)
    broken = bytearray(buf)
    broken[12] ^= 0xFF                                       # CRC failure: frame skipped
    got = scan_frames(bytes(broken), wanted=wire.STRUCTS, mavlink1=True).frames
    assert [g.msgid for g in got] == [wire.HEARTBEAT]


def test_signing_matches_pymavlink():
    key = bytes(range(32))
    pk = wire.Packer(2, 191, signing_key=key)
    frame = pk.message(wire.HEARTBEAT, 0, 18, 8, 0, 4, 3)
    m = mav.MAVLink(None)
    m.signing.secret_key = key
    m.signing.allow_unsigned_callback = lambda *a: False
    msg = m.parse_char(frame)
    assert msg is not None and msg.get_type() == "HEARTBEAT" and msg.get_signed()


def test_utm_wire_quantisation():
    """pos → UTM_GLOBAL_POSITION → neighbour table: within the wire quantisation."""
    a = Link(f"udpin:127.0.0.1:{free_port()}", target_sysid=1)
    b_port = free_port()
    b = Link(f"udpin:127.0.0.1:{b_port}", target_sysid=2)
    try:
        a.peer = ("127.0.0.1", b_port)
        a.telemetry.t_ms, a.telemetry.unix_base_us = 1000, 1_700_000_000_000_000
        pos, vel, tgt = [123.456, -78.9, -20.0], [3.21, -1.23, 0.0], [50.0, 60.0, -20.0]
        a.neighbours.broadcast(pos, vel, tgt)
        time.sleep(0.05)
        b.telemetry.t_ms = 1000
        b.on_readable()
        p, v, n = b.neighbours.current(1000, 200)
        assert n == 1
        assert np.allclose(p[0], pos, atol=0.012) and np.allclose(v[0], vel, atol=0.005)
        assert np.allclose(b.neighbours.targets()[uas_id_of(0)], tgt, atol=0.012)
        # the same conversion as logs.geo, up to quantisation
        lla = np.array([DEFAULT_HOME[0] + 123.456 / (math.radians(1) * 6371000.0), DEFAULT_HOME[1], 488.0])
        assert abs(geodetic_to_ned(lla, DEFAULT_HOME)[0] - 123.456) < 1e-6
    finally:
        a.close()
        b.close()


def test_neighbour_timeout_and_ordering():
    nb = NeighbourTable()
    for sid in (5, 6, 7):
        nb.update(sid, 10, 1000, *([float(sid)] * 9))
    assert nb.current(1000, 200)[2] == 3
    assert nb.current(1400, 200)[2] == 3                     # heard 2 periods ago: kept
    assert nb.current(1600, 200)[2] == 0                     # 3 periods: dropped
    nb.update(5, 5, 1600, *([0.0] * 9))                      # older broadcast: ignored
    assert nb.rows[nb.slot[5]][0] == 5.0


class FakeAutopilot(threading.Thread):
    """A minimal pymavlink 'autopilot' answering on udpout to the link's udpin port."""

    def __init__(self, port: int, arm_result: int = 0) -> None:
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                               source_component=1)
        self.arm_result = arm_result
        self.seen: list = []
        self.running = True

    def run(self) -> None:
        c = self.conn
        t = 0
        while self.running:
            c.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, 0, 4 << 16 | 3 << 24, 3)
            c.mav.home_position_send(int(DEFAULT_HOME[0] * 1e7), int(DEFAULT_HOME[1] * 1e7),
                                     int(DEFAULT_HOME[2] * 1e3), 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
            c.mav.local_position_ned_send(t, 1.0, 2.0, -0.0, 0, 0, 0)
            t += 200
            deadline = time.time() + 0.1
            while time.time() < deadline:
                m = c.recv_match(blocking=True, timeout=0.02)
                if m is None:
                    continue
                self.seen.append(m)
                if m.get_type() == "COMMAND_LONG" and m.command == CMD_ARM_DISARM:
                    c.mav.command_ack_send(m.command, self.arm_result)


def test_link_connects_identifies_and_reports_refusal():
    port = free_port()
    ap = FakeAutopilot(port, arm_result=mav.MAV_RESULT_DENIED)
    link = Link(f"udpin:127.0.0.1:{port}")
    ap.start()
    try:
        link.run(link.connect(5.0))
        assert link.target == 1 and link.flavour == "px4"
        assert link.telemetry.pos[:2] == [1.0, 2.0]
        with pytest.raises(CommandError) as exc:
            link.run(link.action.arm())
        assert exc.value.result == mav.MAV_RESULT_DENIED and "DENIED" in str(exc.value)
        link.spin(0.3)
        hb = [m for m in ap.seen if m.get_type() == "HEARTBEAT"]
        assert hb and hb[0].type == MAV_TYPE_ONBOARD_CONTROLLER
        assert hb[0].get_srcComponent() == MAV_COMP_ID_ONBOARD_COMPUTER
        assert hb[0].autopilot == mav.MAV_AUTOPILOT_INVALID
    finally:
        ap.running = False
        ap.join(2)
        link.close()


def test_link_gives_up_on_silent_port():
    link = Link(f"udpin:127.0.0.1:{free_port()}")
    t = time.monotonic()
    try:
        with pytest.raises(ConnectTimeout, match="no autopilot heartbeat"):
            link.run(link.connect(0.5))
    finally:
        link.close()
    assert time.monotonic() - t < 2.0


def test_mavsdk_shaped_flight_against_the_sitl(tmp_path):
    """connect → arm → takeoff → offboard (streamed setpoint) → move → land, on our SITL."""
    import subprocess
    import sys
    base = free_base(1)
    ready = tmp_path / "ready"
    sitl = subprocess.Popen([sys.executable, "-m", "uavtraffic", "sitl", "--n", "1", "--speed", "5",
                             "--base-port", str(base), "--no-gcs", "--quiet", "--ready-file", str(ready)],
                            stderr=subprocess.DEVNULL)
    link = Link(f"udpin:127.0.0.1:{base - 40}")
    try:
        link.run(link.connect(20.0))
        assert link.flavour == "px4" and link.target == 1
        link.run(link.action.arm())
        link.run(link.action.takeoff(5.0))
        assert link.telemetry.pos[2] < -4.0
        link.offboard.set_velocity_ned(2.0, 0.0, 0.0)
        link.run(link.offboard.start())
        assert link.offboard.is_active()
        n0 = link.telemetry.pos[0]
        link.spin(1.0)                                   # 5 s of vehicle time
        assert link.telemetry.pos[0] - n0 > 4.0
        link.offboard.stop()
        link.run(link.action.land())
        z0 = link.telemetry.pos[2]
        link.spin(0.6)
        assert link.telemetry.pos[2] > z0 + 1.0                # descending
    finally:
        link.close()
        sitl.terminate()
        sitl.wait(10)


def test_tcp_frame_split_across_reads_is_kept():
    """A frame cut in two TCP reads is decoded once the rest arrives (tail kept)."""
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    link = Link(f"tcp:127.0.0.1:{srv.getsockname()[1]}")
    peer, _ = srv.accept()
    try:
        src = mav.MAVLink(None, srcSystem=1, srcComponent=1)
        hb = src.heartbeat_encode(2, 12, 0, 0, 3).pack(src)
        buf = hb + hb
        cut = len(hb) + 7
        assert scan_frames(buf[:cut], wanted=WANTED).tail == len(hb)
        assert scan_frames(buf, wanted=WANTED).tail == len(buf)
        for chunk in (buf[:cut], buf[cut:]):
            peer.sendall(chunk)
            deadline = time.monotonic() + 2.0
            before = link.frames_in
            while link.frames_in == before and time.monotonic() < deadline:
                link.on_readable()
                time.sleep(0.01)
        assert link.frames_in == 2 and link.telemetry.heartbeats == 2 and link.target == 1
    finally:
        link.close()
        peer.close()
        srv.close()


def test_a_listen_port_held_by_another_program_names_base_port():
    """A ground station holding 14550 clashes with companion 10's port: the error says what to do."""
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", 0))
    port = holder.getsockname()[1]
    try:
        with pytest.raises(ValueError, match=r"already in use.*another --base-port"):
            Link(f"udpin:127.0.0.1:{port}")
    finally:
        holder.close()

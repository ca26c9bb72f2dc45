"""Bad input and faults: junk, truncated, CRC-broken, MAVLink 1, wrong sysid, NaN
setpoints, a vanished offboard client, a taken port, a junk flood, signing."""
from __future__ import annotations

import math
import os
import socket
import subprocess
import time

from pymavlink import mavutil
from pymavlink.dialects.v10 import common as mav1
from pymavlink.dialects.v20 import common as mav2

from test_sitl_util import PY, command, connect, free_base, latest, send_velocity, sitl

M = mavutil.mavlink
SPEED = 4.0
HERE = os.path.dirname(__file__)


def _px4_offboard(m, vel=(2.0, 0.0, 0.0)) -> None:
    """pymavlink drives a PX4 vehicle: arm, takeoff, setpoint stream, OFFBOARD."""
    _px4_offboard_all([m], [vel])


def _px4_offboard_all(ms, vels) -> None:
    for m in ms:
        assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert command(m, M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7)) == M.MAV_RESULT_ACCEPTED
    t0 = time.monotonic()
    for m in ms:
        while latest(m, "LOCAL_POSITION_NED").z > -2.0:
            assert time.monotonic() - t0 < 15
    for _ in range(5):
        for m, vel in zip(ms, vels):
            send_velocity(m, *vel)
        time.sleep(0.02)
    for m in ms:
        assert command(m, M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED
        for m2, vel in zip(ms, vels):
            send_velocity(m2, *vel)


def _stream(ms, vels, seconds: float, skip=()) -> dict:
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        for i, m in enumerate(ms):
            if i not in skip and vels[i] is not None:
                send_velocity(m, *vels[i])
        time.sleep(0.05)
    return {i: latest(m, "LOCAL_POSITION_NED") for i, m in enumerate(ms)}


def _frame(msg, src: int = 255, v1: bool = False) -> bytes:
    mod = mav1 if v1 else mav2
    return msg.pack(mod.MAVLink(None, srcSystem=src, srcComponent=190))


def test_bad_frames_counted_per_vehicle_others_unaffected() -> None:
    with sitl(2, "--speed", str(SPEED)) as s:
        m0, m1 = connect(s.remote(0)), connect(s.remote(1))
        _px4_offboard(m1, (0.0, 2.0, 0.0))
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        dst = ("127.0.0.1", s.base)          # vehicle 1's offboard port (sysid 1)
        good = _frame(mav2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0xFF
        junk = [b"hello world", os.urandom(300), b"\xfd\x05", good[:-5], bytes(bad_crc),
                _frame(mav1.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
                       v1=True),
                _frame(mav2.MAVLink_command_long_message(9, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))]
        for _ in range(3):
            for j in junk:
                raw.sendto(j, dst)
            pos = _stream([m0, m1], [None, (0.0, 2.0, 0.0)], 0.3)
        # vehicle 1 is still not armed (no junk got through) and still answers
        assert not m0.motors_armed()
        assert command(m0, M.MAV_CMD_REQUEST_MESSAGE, 148) == M.MAV_RESULT_ACCEPTED
        pos = _stream([m0, m1], [None, (0.0, 2.0, 0.0)], 1.0)
        assert abs(pos[1].vy - 2.0) < 1.4
        summary = s.stop()
    r0, r1 = summary["rejected_per_vehicle"]
    for kind in ("garbage", "truncated", "crc", "mavlink1", "wrong_target"):
        assert r0[kind] >= 3, (kind, r0)
    assert sum(r1.values()) == 0


def test_nan_and_absurd_setpoints_hold_with_statustext() -> None:
    with sitl(1, "--speed", str(SPEED)) as s:
        m = connect(s.remote(0))
        _px4_offboard(m)
        _stream([m], [(2.0, 0.0, 0.0)], 5.0 / SPEED)
        bad = [(math.nan, 0.0, 0.0), (math.inf, 0.0, 0.0), (1e6, 0.0, 0.0)]
        texts = []

        def send_bad(seconds: float) -> None:
            t0 = time.monotonic()
            while time.monotonic() - t0 < seconds:
                send_velocity(m, *bad[int(time.monotonic() * 20) % 3])
                st = m.recv_match(type="STATUSTEXT", blocking=False)
                if st is not None:
                    texts.append(st.text)
                time.sleep(0.03)
        send_bad(0.4 / SPEED)               # < COM_OF_LOSS_T: holding, still in OFFBOARD
        while m.recv_match(blocking=False) is not None:
            pass
        assert m.messages["HEARTBEAT"].custom_mode == 6 << 16
        send_bad(8.0 / SPEED)               # only bad input for > COM_OF_LOSS_T: failsafe Hold
        a = latest(m, "LOCAL_POSITION_NED")
        send_bad(3.0 / SPEED)
        b = latest(m, "LOCAL_POSITION_NED")
        assert math.hypot(b.x - a.x, b.y - a.y) < 2.0          # holding (flying: ~6 m)
        assert any("setpoint rejected" in t for t in texts), texts
        assert latest(m, "HEARTBEAT").custom_mode == (4 << 16) | (3 << 24)
        for _ in range(3):                                       # PX4: setpoints before OFFBOARD
            send_velocity(m, 0.0, 2.0, 0.0)
        assert command(m, M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED
        _stream([m], [(0.0, 2.0, 0.0)], 4.0 / SPEED)             # valid again: flies on
        assert latest(m, "LOCAL_POSITION_NED").vy > 0.5
        summary = s.stop()
    assert summary["rejected_per_vehicle"][0]["bad_setpoint"] >= 5


def test_px4_offboard_loss_failsafe_while_others_fly() -> None:
    with sitl(2, "--speed", str(SPEED)) as s:
        ms = [connect(s.remote(i)) for i in range(2)]
        _px4_offboard_all(ms, [(2.0, 0.0, 0.0)] * 2)
        _stream(ms, [(2.0, 0.0, 0.0)] * 2, 3.0 / SPEED)
        texts = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 3.0 / SPEED:      # client 2 vanished
            send_velocity(ms[0], 2.0, 0.0, 0.0)
            st = ms[1].recv_match(type="STATUSTEXT", blocking=False)
            if st is not None:
                texts.append(st.text)
            time.sleep(0.05)
        _stream(ms, [(2.0, 0.0, 0.0), None], 0.5)
        hb0, hb1 = (latest(m, "HEARTBEAT") for m in ms)
        assert hb0.custom_mode == 6 << 16                       # OFFBOARD
        assert hb1.custom_mode == (4 << 16) | (3 << 24)          # AUTO.LOITER (Hold)
        assert any("Failsafe" in t for t in texts), texts
        assert latest(ms[0], "LOCAL_POSITION_NED").vx > 0.5


def test_port_in_use_is_one_line_exit_2() -> None:
    base = free_base(2)
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", base + 1))
    try:
        p = subprocess.run([PY, "-m", "uavtraffic", "sitl", "--n", "2", "--base-port", str(base),
                            "--duration", "1"], capture_output=True, text=True, timeout=60)
    finally:
        blocker.close()
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "in use" in lines[0] and str(base + 1) in lines[0], p.stderr
    assert f"--base-port {base + 100}" in lines[0], lines[0]         # what to do about it


def test_bad_arguments_exit_2() -> None:
    for args in (["--n", "0"], ["--signing-key", "abcd"], ["--home", "x"]):
        p = subprocess.run([PY, "-m", "uavtraffic", "sitl", *args], capture_output=True,
                           text=True, timeout=60)
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, (args, p.stderr)


FLOOD = r"""
import os, socket, sys, time
dst = ("127.0.0.1", int(sys.argv[1])); rate = 10000; secs = float(sys.argv[2])
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
junk = [os.urandom(n) for n in (8, 40, 120, 280)] + [b"\xfd" + os.urandom(60)]
t0 = time.monotonic(); sent = 0
while time.monotonic() - t0 < secs:
    target = int((time.monotonic() - t0) * rate)
    while sent < target:
        s.sendto(junk[sent % len(junk)], dst); sent += 1
    time.sleep(0.001)
print(sent)
"""


def test_junk_flood_does_not_stop_the_others() -> None:
    """10,000 junk datagrams/s for 10 s at vehicle 1 (real time) while 2 and 3 track."""
    with sitl(3) as s:
        ms = [connect(s.remote(i)) for i in (1, 2)]
        _px4_offboard_all(ms, [(1.5, 0.0, 0.0), (0.0, 1.5, 0.0)])
        _stream(ms, [(1.5, 0.0, 0.0), (0.0, 1.5, 0.0)], 4.0)
        flood = subprocess.Popen([PY, "-c", FLOOD, str(s.base), "10"], stdout=subprocess.PIPE,
                                 text=True)
        vels = [(1.5, 0.0, 0.0), (0.0, 1.5, 0.0)]
        errs = []
        t0 = time.monotonic()
        while flood.poll() is None and time.monotonic() - t0 < 30:
            if len(errs) == 4:                    # change the commands mid-flood
                vels = [(0.0, -1.5, 0.0), (1.5, 0.0, 0.0)]
            pos = _stream(ms, vels, 1.0)
            errs.append(max(((p.vx - v[0]) ** 2 + (p.vy - v[1]) ** 2) ** 0.5
                            for p, v in zip(pos.values(), vels)))
        sent = int(flood.communicate(timeout=10)[0])
        summary = s.stop()
    # velocity error |dv| of either vehicle (outer noise: ~0.45 m/s per axis), skipping the
    # two samples right after the command change (tau = 1 s)
    assert max(errs[:4] + errs[6:]) < 1.8, errs
    assert sent >= 90_000
    r = summary["rejected_per_vehicle"]
    over = summary["dropped_per_vehicle"][0]["input_datagrams"]   # past vehicle 1's budget
    assert sum(r[0].values()) + over >= 0.9 * sent
    assert sum(r[1].values()) == 0 and sum(r[2].values()) == 0
    assert summary["overruns"] == 0


KEY = bytes(range(32))


def test_signing_accepts_signed_rejects_unsigned_and_wrong_key() -> None:
    with sitl(1, "--signing-key", KEY.hex(), "--speed", str(SPEED)) as s:
        m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{s.remote(0)}", source_system=255,
                                       source_component=190, dialect="common")
        m.wait_heartbeat(timeout=10)   # pymavlink switches to MAVLink 2 here (a new parser)
        m.setup_signing(KEY, sign_outgoing=True)   # also rejects unsigned/forged telemetry
        latest(m, "HEARTBEAT")
        assert m.mav.signing.goodsig_count > 0 and m.mav.signing.badsig_count == 0
        assert command(m, M.MAV_CMD_REQUEST_MESSAGE, 148) == M.MAV_RESULT_ACCEPTED
        # unsigned command: no ACK, counted
        u = mavutil.mavlink_connection(f"udpout:127.0.0.1:{s.base}", source_system=254,
                                       dialect="common")
        u.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        # wrong key
        w = mavutil.mavlink_connection(f"udpout:127.0.0.1:{s.base}", source_system=253,
                                       dialect="common")
        w.setup_signing(bytes(32), sign_outgoing=True)
        w.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        time.sleep(0.5)
        assert not latest(m, "HEARTBEAT").base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        summary = s.stop()
    r = summary["rejected_per_vehicle"][0]
    assert r["unsigned"] >= 1 and r["bad_signature"] >= 1

"""Setpoint frames and fields users send (BODY_NED, position, yaw), and the radio's range
and loss as seen on the wire."""
from __future__ import annotations

import json
import math
import time

from pymavlink import mavutil

from test_sitl_ardupilot import _guided_airborne
from test_sitl_util import connect, latest, sitl

M = mavutil.mavlink
SPEED = 4.0
VEL_YAW_MASK = 0b1001_1100_0111          # velocity + yaw (ignore pos, accel, yaw rate)
POS_MASK = 0b0000_1101_1111_1000          # position only (ignore vel, accel, yaw, yaw rate)
BODY_VEL_MASK = 0b0000_1111_1100_0111     # velocity only


def _stream(m, seconds: float, frame: int, mask: int, x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0,
            vz=0.0, yaw=0.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        m.mav.set_position_target_local_ned_send(0, m.target_system, 1, frame, mask, x, y, z,
                                                 vx, vy, vz, 0, 0, 0, yaw, 0)
        m.recv_match(blocking=False)
        time.sleep(0.05)
    return latest(m, "LOCAL_POSITION_NED"), latest(m, "ATTITUDE")


def test_body_ned_velocity_follows_commanded_yaw_and_position_setpoints() -> None:
    with sitl(1, "--flavour", "ardupilot", "--speed", str(SPEED)) as s:
        m = connect(s.remote(0))
        _guided_airborne(m)
        # hover facing east (yaw = 90°), then "forward" in BODY_NED means east
        _, att = _stream(m, 3.0 / SPEED, M.MAV_FRAME_LOCAL_NED, VEL_YAW_MASK, yaw=math.pi / 2)
        assert abs(att.yaw - math.pi / 2) < 0.05
        p0, _ = _stream(m, 3.0 / SPEED, M.MAV_FRAME_BODY_NED, BODY_VEL_MASK, vx=2.0)  # speed up
        p, _ = _stream(m, 5.0 / SPEED, M.MAV_FRAME_BODY_NED, BODY_VEL_MASK, vx=2.0)
        # the mean velocity over ~5 s of vehicle time, not one noisy sample (~0.45 m/s per axis)
        dt = (p.time_boot_ms - p0.time_boot_ms) / 1000.0
        assert dt > 3.0, (p0, p)
        vn, ve = (p.x - p0.x) / dt, (p.y - p0.y) / dt
        assert abs(ve - 2.0) < 0.6 and abs(vn) < 0.6, (vn, ve)
        # a position setpoint: fly to (20, 5) at 5 m altitude and stop there
        p, _ = _stream(m, 40.0 / SPEED, M.MAV_FRAME_LOCAL_NED, POS_MASK, x=20.0, y=5.0, z=-5.0)
        home = latest(m, "HOME_POSITION", timeout=10.0)
        assert home is not None
        assert math.hypot(p.x - 20.0, p.y - 5.0) < 1.5 and abs(p.z + 5.0) < 1.0, p
        assert math.hypot(p.vx, p.vy) < 1.3          # holding (outer noise: ~0.45 m/s per axis)


def _utm(m, lat: int) -> bytes:
    msg = m.mav.utm_global_position_encode(
        time=0, uas_id=bytes(18), lat=lat, lon=85455940, alt=491000, relative_alt=3000,
        vx=0, vy=0, vz=0, h_acc=0, v_acc=0, vel_acc=0, next_lat=lat, next_lon=85455940,
        next_alt=491000, update_rate=20, flight_state=2, flags=0)
    return bytes(msg.pack(m.mav))


def _heard(ms, seconds: float) -> dict:
    got = {i: 0 for i in range(len(ms))}
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        for i, m in enumerate(ms):
            msg = m.recv_match(type="UTM_GLOBAL_POSITION", blocking=False)
            if msg is not None:
                got[i] += 1
        time.sleep(0.002)
    return got


def test_radio_range_and_loss_on_the_wire(tmp_path) -> None:
    spawn = tmp_path / "spawn.json"
    # vehicle 0 at the origin; 1 at 40 m (in range); 2 at 79 m (edge); 3 at 120 m (out)
    spawn.write_text(json.dumps({"pos_ned_m": [[0, 0, 0], [40, 0, 0], [79, 0, 0], [120, 0, 0]]}))
    with sitl(4, "--speed", str(SPEED), "--spawn", str(spawn), "--t-del", "0.4",
              "--loss-ratio", "1.0", "--loss-distance", "80", "--seed", "3") as s:
        ms = [connect(s.remote(i)) for i in range(4)]
        frame = _utm(ms[0], 473977420)
        sends = 400
        for _ in range(sends):
            ms[0].write(frame)
            time.sleep(0.002)
        got = _heard(ms, 2.0)
    assert got[0] == 0                       # no echo to the sender
    assert got[3] == 0                       # beyond r_c = 80 m
    # loss p = d²/80²: 25 % at 40 m, 97.5 % at 79 m
    assert abs(got[1] / sends - 0.75) < 0.1, got
    assert got[2] / sends < 0.08, got

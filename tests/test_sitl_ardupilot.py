"""pymavlink's mavutil flies simulated ArduPilot Copters in GUIDED; wrong-state NACKs;
the GUIDED timeout stops a vehicle whose client vanished while the other flies on."""
from __future__ import annotations

import math
import time

from pymavlink import mavutil

from test_sitl_util import ack, command, connect, latest, send_velocity, sitl

M = mavutil.mavlink
SPEED = 4.0


def _guided_airborne(m, alt: float = 5.0) -> None:
    assert m.mode_mapping()["GUIDED"] == 4
    m.set_mode("GUIDED")                       # COMMAND_LONG DO_SET_MODE, as MAVProxy's "mode"
    assert ack(m, M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
    m.arducopter_arm()
    assert ack(m, M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_ACCEPTED
    m.motors_armed_wait()
    assert command(m, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == M.MAV_RESULT_ACCEPTED
    t0 = time.monotonic()
    while time.monotonic() - t0 < 20:
        g = latest(m, "GLOBAL_POSITION_INT")
        if g.relative_alt > (alt - 0.3) * 1000:
            return
    raise AssertionError("no takeoff")


def _track(ms, cmds, seconds: float, skip=()) -> dict:
    """Stream velocity setpoints at 10 Hz (wall) to each client not in ``skip``."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        for i, m in enumerate(ms):
            if i not in skip:
                send_velocity(m, *cmds[i])
            m.recv_match(blocking=False)
        time.sleep(0.1 / SPEED * 2)
    return {i: latest(m, "LOCAL_POSITION_NED") for i, m in enumerate(ms)}


def _track_for(ms, cmds, vehicle_s: float, skip=()) -> dict:
    """Stream setpoints (as :func:`_track`) until ``vehicle_s`` of vehicle time have passed
    on every vehicle's clock (time_boot_ms), however slowly the machine runs."""
    start = {i: latest(m, "LOCAL_POSITION_NED").time_boot_ms for i, m in enumerate(ms)}
    t0 = time.monotonic()
    while True:
        pos = _track(ms, cmds, 0.5 / SPEED, skip)
        if all(p.time_boot_ms - start[i] >= 1000 * vehicle_s for i, p in pos.items()):
            return pos
        assert time.monotonic() - t0 < 20 * vehicle_s / SPEED + 10, "vehicle time stalled"


def _mean_velocity(a, b) -> tuple[float, float, float]:
    """Mean horizontal velocity between two LOCAL_POSITION_NED samples, and the vehicle time."""
    dt = (b.time_boot_ms - a.time_boot_ms) / 1000
    return (b.x - a.x) / dt, (b.y - a.y) / dt, dt


def test_pymavlink_flies_ardupilot_guided_and_timeout_stops_one() -> None:
    """Judged in vehicle time with margins the outer noise cannot break: velocity std
    0.45 m/s per axis with a 1 s correlation time makes a hovering vehicle wander about
    1.4 m (1 sigma per axis) in 6 s, while a flying one covers 2.2 m/s x 6 s = 13 m."""
    cmds = {0: (2.0, 1.0, 0.0), 1: (-1.0, 2.0, 0.0)}
    with sitl(2, "--flavour", "ardupilot", "--speed", str(SPEED)) as s:
        ms = [connect(s.remote(i)) for i in range(2)]
        for m in ms:
            hb = m.messages["HEARTBEAT"]
            assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == M.MAV_TYPE_QUADROTOR
            assert m.flightmode == "STABILIZE"
            _guided_airborne(m)
        a = _track_for(ms, cmds, 5.0)             # reach speed (tau = 1 s)
        b = _track_for(ms, cmds, 6.0)
        for i in a:
            vn, ve, _ = cmds[i]
            mvn, mve, _ = _mean_velocity(a[i], b[i])   # noise of a 6 s mean: ~0.25 m/s
            assert abs(mvn - vn) < 1.0 and abs(mve - ve) < 1.0, (i, mvn, mve)
            assert abs(b[i].z + 5.0) < 1.0
        # client 1 goes silent: after GUID_TIMEOUT (3 s) vehicle 2 stops, vehicle 1 flies on
        a = _track_for(ms, cmds, 6.0, skip=(1,))  # 3 s timeout + 3 tau of braking
        b = _track_for(ms, cmds, 6.0, skip=(1,))
        speed = {i: math.hypot(*_mean_velocity(a[i], b[i])[:2]) for i in a}
        assert speed[0] > 0.6 * math.hypot(*cmds[0][:2]), speed      # flies on (2.2 m/s)
        assert speed[1] < 0.5 * math.hypot(*cmds[1][:2]), speed      # stopped: noise only
        assert ms[1].flightmode == "GUIDED"
        # land
        for m in ms:
            m.set_mode("LAND")
            assert ack(m, M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
        for m in ms:
            t0 = time.monotonic()
            while m.motors_armed() and time.monotonic() - t0 < 20:
                m.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
            assert not m.motors_armed()
        summary = s.stop()
    assert sum(summary["rejected_total"].values()) == 0


def test_ardupilot_wrong_state_nacks() -> None:
    with sitl(1, "--flavour", "ardupilot", "--speed", str(SPEED)) as s:
        m = connect(s.remote(0))
        # takeoff while disarmed / not in GUIDED -> FAILED (Copter's do_user_takeoff)
        assert command(m, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == M.MAV_RESULT_FAILED
        m.set_mode("LAND")
        assert ack(m, M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
        # LAND is not an armable mode
        assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
        m.set_mode("GUIDED")
        assert ack(m, M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
        assert command(m, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5) == M.MAV_RESULT_FAILED
        # SET_MODE message (older clients) is acked with command = SET_MODE's id
        m.mav.set_mode_send(m.target_system, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 77)
        assert ack(m, M.MAVLINK_MSG_ID_SET_MODE) == M.MAV_RESULT_FAILED
        assert command(m, M.MAV_CMD_DO_FLIGHTTERMINATION, 1) == M.MAV_RESULT_UNSUPPORTED
        assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert command(m, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3) == M.MAV_RESULT_ACCEPTED
        time.sleep(0.5)
        # a second takeoff while flying, and disarm in the air, are refused
        assert command(m, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3) == M.MAV_RESULT_FAILED
        assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_FAILED


def test_px4_wrong_state_nacks_and_params() -> None:
    with sitl(1, "--speed", str(SPEED)) as s:
        m = connect(s.remote(0))
        assert m.messages["HEARTBEAT"].autopilot == M.MAV_AUTOPILOT_PX4
        assert m.flightmode in ("LOITER", "HOLD", "AUTO")
        # OFFBOARD without a setpoint stream -> TEMPORARILY_REJECTED (PX4 commander)
        assert command(m, M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED
        st = m.recv_match(type="STATUSTEXT", blocking=True, timeout=3)
        assert st is not None and "Offboard" in st.text
        # POSCTL needs manual control, which SITL has none of
        assert command(m, M.MAV_CMD_DO_SET_MODE, 1, 3, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED
        assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert command(m, M.MAV_CMD_NAV_TAKEOFF, *([float("nan")] * 7)) == M.MAV_RESULT_ACCEPTED
        time.sleep(0.5)
        assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_TEMPORARILY_REJECTED
        assert command(m, 31000, 0) == M.MAV_RESULT_UNSUPPORTED
        # parameters: read, set, list
        m.mav.param_request_read_send(m.target_system, 1, b"COM_OF_LOSS_T", -1)
        pv = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=3)
        assert pv.param_id == "COM_OF_LOSS_T" and abs(pv.param_value - 1.0) < 1e-6
        m.mav.param_set_send(m.target_system, 1, b"MIS_TAKEOFF_ALT", 7.5, M.MAV_PARAM_TYPE_REAL32)
        pv = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=3)
        assert pv.param_id == "MIS_TAKEOFF_ALT" and abs(pv.param_value - 7.5) < 1e-6
        m.mav.param_request_list_send(m.target_system, 1)
        names = set()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 3:
            pv = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if pv is None:
                break
            names.add(pv.param_id)
            if len(names) == pv.param_count:
                break
        assert {"COM_OF_LOSS_T", "MIS_TAKEOFF_ALT", "SIM_V_MAX"} <= names
        # AUTOPILOT_VERSION on request, message interval, timesync
        assert command(m, M.MAV_CMD_REQUEST_MESSAGE, 148) == M.MAV_RESULT_ACCEPTED
        av = m.recv_match(type="AUTOPILOT_VERSION", blocking=True, timeout=3)
        assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert command(m, M.MAV_CMD_SET_MESSAGE_INTERVAL, 24, -1) == M.MAV_RESULT_ACCEPTED
        m.mav.timesync_send(0, 12345)
        ts = m.recv_match(type="TIMESYNC", blocking=True, timeout=3)
        assert ts.ts1 == 12345 and ts.tc1 > 0


def test_ardupilot_force_arm_2989_as_mavproxy_sends() -> None:
    """MAVProxy's ``arm throttle force`` sends param2 = 2989 (ArduPilot's
    magic_force_arm_value): it arms past the mode check, as 21196 does."""
    with sitl(1, "--flavour", "ardupilot", "--speed", str(SPEED)) as s:
        m = connect(s.remote(0))
        m.set_mode("LAND")                                 # not an armable mode
        assert ack(m, M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
        assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
        assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 2989) == M.MAV_RESULT_ACCEPTED
        assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == M.MAV_RESULT_ACCEPTED
        assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == M.MAV_RESULT_ACCEPTED

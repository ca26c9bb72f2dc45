"""Missions and guided navigation with the real clients: MAVSDK uploads, downloads and flies
a 4-waypoint mission and goto_location (PX4); pymavlink's mavwp loads a QGC WPL 110 file
and flies it in ArduPilot AUTO; SET_POSITION_TARGET_GLOBAL_INT; mission vehicles are heard
on the radio by companions."""
from __future__ import annotations

import asyncio
import math
import time

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission import MissionAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.mission import MissionItem, MissionPlan
from mavsdk.plugins.telemetry import FlightMode
from pymavlink import mavutil, mavwp
from pymavlink.dialects.v20 import common as M2

from autopilot_bridge.link import Link
from logs.geo import DEFAULT_HOME, geodetic_to_ned, ned_to_geodetic
from logs.identity import uas_id_of
from sitl import flavours as fl
from test_sitl_util import ack, command, connect, latest, sitl

import numpy as np

M = mavutil.mavlink
SPEED = 4.0
WAYPOINTS_NED = [(20.0, 0.0, -8.0), (20.0, 20.0, -8.0), (0.0, 20.0, -10.0), (5.0, 5.0, -6.0)]


def _lla(ned) -> tuple[float, float, float]:
    lat, lon, alt = ned_to_geodetic(np.array([ned], dtype=float), DEFAULT_HOME)[0]
    return float(lat), float(lon), float(alt)


def _item(ned) -> MissionItem:
    lat, lon, _ = _lla(ned)
    return MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=-ned[2],
                       speed_m_s=6.0, is_fly_through=True, gimbal_pitch_deg=math.nan,
                       gimbal_yaw_deg=math.nan, camera_action=MissionItem.CameraAction.NONE,
                       loiter_time_s=math.nan, camera_photo_interval_s=math.nan,
                       acceptance_radius_m=2.0, yaw_deg=math.nan,
                       camera_photo_distance_m=math.nan,
                       vehicle_action=MissionItem.VehicleAction.NONE)


async def _until(pred, timeout: float, what: str):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = await pred()
        if v:
            return v
        await asyncio.sleep(0.05)
    raise AssertionError(f"timeout waiting for {what}")


async def _mavsdk_mission_and_goto(port: int) -> dict:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    out: dict = {}
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await m.first_autopilot(timeout_s=10.0)
        tel, act, mis = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)

        async def healthy():
            h = await tel.health()
            return h.is_global_position_ok and h.is_home_position_ok and h.is_armable
        await _until(healthy, 10, "health")
        await mis.upload_mission(MissionPlan([_item(w) for w in WAYPOINTS_NED]))
        got = await mis.download_mission()
        out["downloaded"] = [(it.latitude_deg, it.longitude_deg, it.relative_altitude_m)
                             for it in got.mission_items]
        await act.arm()
        await mis.start_mission()
        await _until(mis.is_mission_finished, 60, "mission finished")
        pv = await tel.position_velocity_ned()
        out["end"] = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
        # goto_location: 15 m north-east of the last waypoint, 12 m above home
        lat, lon, amsl = _lla((20.0, 20.0, -12.0))
        await act.goto_location(lat, lon, amsl, math.nan)

        async def arrived():
            p = (await tel.position_velocity_ned()).position
            return math.hypot(p.north_m - 20.0, p.east_m - 20.0) < 2.0 and abs(p.down_m + 12) < 1.2
        await _until(arrived, 40, "goto_location arrival")
        out["mode_after_goto"] = await tel.flight_mode()
        await act.set_current_speed(2.0)
        await ParamAsync(system).set_param_float("RTL_RETURN_ALT", 12.0)   # no climb first
        await act.return_to_launch()

        async def landed():
            return not await tel.in_air()
        await _until(landed, 60, "RTL landing")
        pv = await tel.position_velocity_ned()
        out["home"] = (pv.position.north_m, pv.position.east_m)
    return out


def test_mavsdk_flies_4_waypoint_mission_and_goto_location() -> None:
    with sitl(1, "--speed", str(SPEED)) as s:
        r = asyncio.run(asyncio.wait_for(_mavsdk_mission_and_goto(s.remote(0)), 150))
        summary = s.stop()
    assert len(r["downloaded"]) == 4
    for (lat, lon, rel), w in zip(r["downloaded"], WAYPOINTS_NED):
        wl = _lla(w)
        assert abs(lat - wl[0]) < 1e-6 and abs(lon - wl[1]) < 1e-6 and abs(rel + w[2]) < 1e-3
    # ended at the last waypoint (acceptance radius 2 m plus GPS noise)
    n, e, d = r["end"]
    last = WAYPOINTS_NED[-1]
    assert math.hypot(n - last[0], e - last[1]) < 4.0 and abs(d - last[2]) < 1.5, r["end"]
    assert r["mode_after_goto"] == FlightMode.HOLD
    assert math.hypot(*r["home"]) < 3.0
    assert summary["handler_errors"] == 0


def _wpl_file(path, home) -> None:
    """A QGC WPL 110 file as MAVProxy writes it: home first, then the items."""
    lines = ["QGC WPL 110",
             f"0\t1\t0\t16\t0\t0\t0\t0\t{home[0]:.7f}\t{home[1]:.7f}\t{home[2]:.2f}\t1",
             "1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t6.0\t1",
             "2\t0\t3\t178\t1\t4.0\t-1\t0\t0\t0\t0\t1"]
    for k, w in enumerate(WAYPOINTS_NED[:3]):
        lat, lon, _ = _lla(w)
        lines.append(f"{3 + k}\t0\t3\t16\t0\t2\t0\t0\t{lat:.7f}\t{lon:.7f}\t{-w[2]:.2f}\t1")
    lat, lon, _ = _lla((10.0, 10.0, 0.0))
    lines.append(f"6\t0\t3\t19\t2\t0\t0\t0\t{lat:.7f}\t{lon:.7f}\t7.0\t1")
    lines.append("7\t0\t3\t21\t0\t0\t0\t0\t0\t0\t0\t1")
    path.write_text("\n".join(lines) + "\n")


def _upload(m, wp: mavwp.MAVWPLoader) -> int:
    """The mission protocol as MAVProxy's wp module drives it: answer each request."""
    m.waypoint_count_send(wp.count())
    t0 = time.monotonic()
    while time.monotonic() - t0 < 10:
        msg = m.recv_match(type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"],
                           blocking=True, timeout=0.5)
        if msg is None:
            continue
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        m.mav.send(wp.wp(msg.seq))
    raise AssertionError("upload did not finish")


def test_mavwp_wpl_file_flies_in_ardupilot_auto(tmp_path) -> None:
    with sitl(1, "--speed", str(SPEED), "--flavour", "ardupilot") as s:
        m = connect(s.remote(0))
        f = tmp_path / "mission.txt"
        _wpl_file(f, DEFAULT_HOME)
        wp = mavwp.MAVWPLoader(target_system=1, target_component=1)
        assert wp.load(str(f)) == 8
        assert _upload(m, wp) == M.MAV_MISSION_ACCEPTED
        m.waypoint_request_list_send()                  # download: what was stored
        cnt = m.recv_match(type="MISSION_COUNT", blocking=True, timeout=3)
        assert cnt.count == 8
        m.mav.mission_request_int_send(1, 1, 3)
        it = m.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=3)
        assert it.command == 16 and abs(it.x - _lla(WAYPOINTS_NED[0])[0] * 1e7) < 50  # float32
        m.set_mode("GUIDED")
        assert ack(m, M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
        m.arducopter_arm()
        assert ack(m, M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_ACCEPTED
        m.set_mode("AUTO")                              # MAVProxy's "mode AUTO"
        assert ack(m, M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
        reached, t0 = set(), time.monotonic()
        while 7 not in reached and time.monotonic() - t0 < 60:
            msg = m.recv_match(type=["MISSION_ITEM_REACHED", "HEARTBEAT"], blocking=True,
                               timeout=0.5)
            if msg is not None and msg.get_type() == "MISSION_ITEM_REACHED":
                reached.add(msg.seq)
        assert reached == set(range(1, 8)), reached
        assert m.flightmode == "AUTO"
        gp = latest(m, "GLOBAL_POSITION_INT")
        assert gp.relative_alt < 300                    # landed (mm)
        n, e, _ = geodetic_to_ned(np.array([gp.lat * 1e-7, gp.lon * 1e-7, 0.0]), DEFAULT_HOME)
        assert math.hypot(n - 10.0, e - 10.0) < 3.0     # where the loiter item was
        t0 = time.monotonic()
        while m.motors_armed() and time.monotonic() - t0 < 10:
            m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        assert not m.motors_armed()                     # ArduPilot disarms after the mission
        summary = s.stop()
    assert summary["handler_errors"] == 0


def test_global_setpoint_and_mission_vehicle_heard_on_the_radio() -> None:
    """Vehicle 1 flies SET_POSITION_TARGET_GLOBAL_INT through a companion-side Link (PX4
    offboard); vehicle 2 flies a pymavlink mission with no companion, and vehicle 1's Link
    hears it on the radio like any other participant."""
    with sitl(2, "--speed", str(SPEED), "--t-del", "0.2") as s:
        m1 = connect(s.remote(1))
        wp = mavwp.MAVWPLoader(target_system=2, target_component=1)
        for k, w in enumerate([(30.0, 30.0, -5.0), (40.0, 5.0, -5.0)]):
            la, lo, _ = _lla(w)
            wp.add(M2.MAVLink_mission_item_int_message(
                2, 1, k, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, 0, 1, 0, 5.0, 0, 0,
                round(la * 1e7), round(lo * 1e7), -w[2]))
        assert _upload(m1, wp) == M.MAV_MISSION_ACCEPTED
        assert command(m1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert command(m1, M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_ACCEPTED
        link = Link(f"udpin:127.0.0.1:{s.remote(0)}", target_sysid=1)
        try:
            link.run(link.connect())
            link.run(link.action.arm())
            link.run(link.action.takeoff(3.0))
            lat, lon, _ = _lla((15.0, -10.0, 0.0))
            enc = M2.MAVLink(None, srcSystem=1, srcComponent=191)

            def spt():
                link.send(bytes(M2.MAVLink_set_position_target_global_int_message(
                    max(link.telemetry.t_ms, 0), 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                    0b0000_1111_1111_1000, round(lat * 1e7), round(lon * 1e7), 6.0,
                    0, 0, 0, 0, 0, 0, 0, 0).pack(enc)))
            for _ in range(6):
                spt()
                link.spin(0.03)
            link.run(link.action.set_mode(6))
            t0 = time.monotonic()
            while time.monotonic() - t0 < 14 / SPEED:
                spt()
                link.spin(0.05)
            p = list(link.telemetry.pos)
            heard = dict(link.neighbours.slot)
        finally:
            link.close()
        summary = s.stop()
    assert math.hypot(p[0] - 15.0, p[1] + 10.0) < 2.5 and abs(p[2] + 6.0) < 1.2, p
    assert uas_id_of(1) in heard, "the mission vehicle was not heard on the radio"
    assert summary["utm_broadcast"] > 0 and summary["handler_errors"] == 0


def test_mavproxy_wp_load_and_mode_auto_on_the_gcs_port(tmp_path) -> None:
    """Unmodified MAVProxy on the GCS port: `wp load` of a QGC WPL 110 file, `mode GUIDED`,
    `arm throttle`, `mode AUTO`; the mission flies to its end.  With MAVProxy's default
    modules (fence, ftp, ...) loaded: no "fence breach", no FTP time-outs."""
    import shutil
    import subprocess
    import threading
    exe = shutil.which("mavproxy.py")
    assert exe, "MAVProxy (a test dependency) is not installed"
    f = tmp_path / "mission.txt"
    _wpl_file(f, DEFAULT_HOME)
    with sitl(1, "--speed", str(SPEED), "--flavour", "ardupilot") as s:
        p = subprocess.Popen([exe, f"--master=udpin:127.0.0.1:{s.base - 30}",
                              f"--state-basedir={tmp_path}"],        # default modules
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
        lines: list[str] = []
        threading.Thread(target=lambda: lines.extend(iter(p.stdout.readline, "")),
                         daemon=True).start()

        def wait(needle: str, timeout: float = 30.0) -> None:
            t0 = time.monotonic()
            while not any(needle in ln for ln in lines):
                assert time.monotonic() - t0 < timeout and p.poll() is None, \
                    f"MAVProxy never printed {needle!r}:\n" + "".join(lines[-30:])
                time.sleep(0.05)
        try:
            wait(f"Received {len(fl.AP_PARAMS) + len(fl.SIM_PARAMS)} parameters")
            for cmd, needle in ((f"wp load {f}", "TYPE_MISSION: ACCEPTED"),
                                ("mode GUIDED", "Mode GUIDED"),
                                ("arm throttle", "COMPONENT_ARM_DISARM: ACCEPTED"),
                                ("mode AUTO", "Mode AUTO"), ("", "mission complete"),
                                ("", "DISARMED")):
                if cmd:
                    p.stdin.write(cmd + "\n")
                    p.stdin.flush()
                wait(needle, 60.0)
        finally:
            p.terminate()
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        summary = s.stop()
    out = "".join(lines)
    assert "Loaded 8 waypoints" in out and "Sent all 8 waypoints" in out
    assert "fence breach" not in out.lower() and "timed out" not in out.lower()
    assert summary["handler_errors"] == 0

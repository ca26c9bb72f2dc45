"""RTL climbs first: PX4 to RTL_RETURN_ALT (m), ArduPilot to RTL_ALT (cm) above home,
then flies home at that altitude and lands (it used to fly home at the current altitude)."""
from __future__ import annotations

import math
import time

import pytest
from pymavlink import mavutil

from logs.geo import DEFAULT_HOME, ned_to_geodetic
from test_sitl_util import ack, command, connect, latest, sitl

M = mavutil.mavlink
SPEED = 4.0


def _set_param(m, name: str, value: float, ptype: int) -> None:
    if ptype == M.MAV_PARAM_TYPE_INT32:          # PX4 bytewise / ArduPilot C cast differ:
        value = float(value)                     # RTL_ALT is an ArduPilot int (C cast)
    m.mav.param_set_send(m.target_system, 1, name.encode(), value, ptype)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 5:
        p = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if p is not None and p.param_id == name:
            assert abs(p.param_value - value) < 1e-3, p
            return
    raise AssertionError(f"no PARAM_VALUE for {name}")


def _fly_out(m, px4: bool) -> None:
    """Airborne at 3 m above home, then 15 m north (DO_REPOSITION)."""
    if px4:
        assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert command(m, M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 6),
                       DEFAULT_HOME[2] + 3.0) == M.MAV_RESULT_ACCEPTED
    else:
        m.set_mode("GUIDED")
        assert ack(m, M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
        assert command(m, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert command(m, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == M.MAV_RESULT_ACCEPTED
    t0 = time.monotonic()
    while latest(m, "LOCAL_POSITION_NED").z > -2.7:
        assert time.monotonic() - t0 < 20, "no takeoff"
    time.sleep(1.0)                              # takeoff complete -> hold
    lat, lon, _ = ned_to_geodetic([15.0, 0.0, 0.0], DEFAULT_HOME)
    assert command(m, M.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, float(lat), float(lon),
                   DEFAULT_HOME[2] + 3.0) == M.MAV_RESULT_ACCEPTED
    t0 = time.monotonic()
    while latest(m, "LOCAL_POSITION_NED").x < 13.5:
        assert time.monotonic() - t0 < 20, "no reposition"


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_rtl_climbs_to_return_altitude_then_flies_home(flavour: str) -> None:
    px4 = flavour == "px4"
    with sitl(1, "--flavour", flavour, "--speed", str(SPEED)) as s:
        m = connect(s.remote(0))
        if px4:
            _set_param(m, "RTL_RETURN_ALT", 10.0, M.MAV_PARAM_TYPE_REAL32)
        else:
            _set_param(m, "RTL_ALT", 1000, M.MAV_PARAM_TYPE_INT32)       # cm
        _fly_out(m, px4)
        assert command(m, M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED
        track = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 40:
            p = m.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1)
            if p is None:
                continue
            track.append((p.x, p.y, -p.z))
            if -p.z < 0.05 and math.hypot(p.x, p.y) < 2.0:
                break
    top = max(a for _, _, a in track)
    assert 9.0 < top < 11.0, top                              # climbed to 10 m
    climbing = [(x, y) for x, y, a in track if a < 8.5 and x > 10.0]
    assert climbing and min(x for x, _ in climbing) > 12.5, climbing  # not homewards yet
    at_top = [x for x, _, a in track if a > 9.0]
    assert max(at_top) > 12.0 and min(at_top) < 2.0           # flew home at that height
    x, y, a = track[-1]
    assert a < 0.2 and math.hypot(x, y) < 2.0, track[-1]      # and landed at home

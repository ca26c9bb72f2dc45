"""The Link's param and mission parts against the SITL on 127.0.0.1: a parameter read and
written (REAL32 and a PX4 bytewise INT32); a mission uploaded, cleared (MISSION_START
then refused), uploaded again and flown after MISSION_START."""
from __future__ import annotations

import math

import pytest

from autopilot_bridge.actions import CommandError
from autopilot_bridge.link import Link
from autopilot_bridge.mission import MissionItem
from autopilot_bridge.params import INT32, REAL32
from logs.geo import DEFAULT_HOME
from sitl import flavours as fl
from test_sitl_util import sitl

M_PER_DEG = math.radians(1.0) * 6371000.0


def test_param_get_and_set_on_the_sitl() -> None:
    with sitl(1, "--speed", "2") as s:
        link = Link(f"udpin:127.0.0.1:{s.remote(0)}", target_sysid=1)
        try:
            link.run(link.connect())
            link.run(link.param.get("MIS_TAKEOFF_ALT"))
            assert link.param.value("MIS_TAKEOFF_ALT") == pytest.approx(2.5)
            link.run(link.param.set("MPC_XY_CRUISE", 7.5, REAL32))
            assert link.param.value("MPC_XY_CRUISE") == 7.5
            link.run(link.param.set("COM_OBL_RC_ACT", 5, INT32))       # PX4: int32 bytes
            link.run(link.param.get("COM_OBL_RC_ACT"))
            assert link.param.value("COM_OBL_RC_ACT") == 5
        finally:
            link.close()


def test_mission_upload_clear_and_flight_on_the_sitl() -> None:
    north_m = 30.0
    item = MissionItem(DEFAULT_HOME[0] + north_m / M_PER_DEG, DEFAULT_HOME[1], 5.0)
    with sitl(1, "--speed", "5") as s:
        link = Link(f"udpin:127.0.0.1:{s.remote(0)}", target_sysid=1)
        try:
            link.run(link.connect())
            link.run(link.mission.upload([item, item]))
            link.run(link.mission.clear())
            with pytest.raises(CommandError, match="mission start"):
                link.run(link.mission.start())               # nothing to fly: refused
            link.run(link.mission.upload([item]))
            link.run(link.action.arm())
            link.run(link.mission.start())
            mode = link.telemetry.custom_mode
            assert ((mode >> 16) & 0xFF, mode >> 24) == (fl.PX4_MAIN_AUTO, fl.PX4_SUB_MISSION)
            link.spin(2.0)                                   # 10 s of vehicle time
            assert link.telemetry.pos[0] > 10.0 and link.telemetry.pos[2] < -2.0
        finally:
            link.close()

"""The companion's tick contract against a raw-socket 'autopilot' on 127.0.0.1:
answer LOCAL_POSITION_NED t_k with UTM_GLOBAL_POSITION then a setpoint stamped t_k,
answer a re-asked tick again, and keep a neighbour exactly 3 periods."""
from __future__ import annotations

import socket
import time

import numpy as np
from pymavlink.dialects.v20 import common as mav

from autopilot_bridge import wire
from autopilot_bridge.companion import POSITION, SCENARIO, Companion
from autopilot_bridge.link import Link
from logs.geo import DEFAULT_HOME, ned_to_geodetic
from traffic_algos.algorithms.params import default_params
from traffic_algos.sim.scenarios import Scenario, TargetSchedule


def _setup():
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap.bind(("127.0.0.1", 0))
    ap.settimeout(1.0)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    link = Link(f"udpin:127.0.0.1:{port}", target_sysid=1)
    sc = Scenario(n=4, mfp_m=30.0)
    comp = Companion(0, link, default_params("cv"), sc, TargetSchedule(sc, 0, agents=[0]),
                     np.array([0.0, 0.0, -20.0]), start_s=0.4, speed=None)
    comp._action = None                       # skip connect/arm: already flying in offboard
    comp.phase, comp.streaming = POSITION, True
    link.telemetry.offset, link.flavour = (0.0, 0.0, 0.0), "px4"
    return ap, link, comp, ("127.0.0.1", port)


def _send(ap, dst, packer, msgid, *fields):
    ap.sendto(packer.message(msgid, *fields), dst)


def _pump(link, seconds=0.1):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        link.on_readable()
        time.sleep(0.005)


def _received(ap) -> list:
    parser = mav.MAVLink(None)
    out = []
    ap.settimeout(0.2)
    try:
        while True:
            data, _ = ap.recvfrom(65536)
            for b in data:
                m = parser.parse_char(bytes([b]))
                if m is not None:
                    out.append(m)
    except socket.timeout:
        pass
    return out


def test_tick_answer_order_reask_and_neighbour_timeout():
    ap, link, comp, dst = _setup()
    auto = wire.Packer(1, 1)
    try:
        _send(ap, dst, auto, wire.LOCAL_POSITION_NED, 200, 0.0, 0.0, -20.0, 0.0, 0.0, 0.0)
        _pump(link)
        msgs = [m for m in _received(ap) if m.get_type() != "HEARTBEAT"]
        assert [m.get_type() for m in msgs] == ["SET_POSITION_TARGET_LOCAL_NED"]   # before t0
        assert msgs[0].time_boot_ms == 200
        # a neighbour's broadcast relayed before the telemetry of tick 400
        nb = wire.Packer(5, 191)
        lat, lon, alt = ned_to_geodetic(np.array([30.0, 0.0, -20.0]), DEFAULT_HOME)
        _send(ap, dst, nb, wire.UTM_GLOBAL_POSITION, 1, round(lat * 1e7), round(lon * 1e7),
              round(alt * 1000), 20000, 0, 0, 0, -400, 0, 0, 0, 0, 0, 20, b"x", 3, 255)
        _send(ap, dst, auto, wire.LOCAL_POSITION_NED, 400, 0.0, 0.0, -20.0, 0.0, 0.0, 0.0)
        _pump(link)
        msgs = [m for m in _received(ap) if m.get_type() != "HEARTBEAT"]
        assert [m.get_type() for m in msgs] == ["UTM_GLOBAL_POSITION", "SET_POSITION_TARGET_LOCAL_NED"]
        assert comp.phase == SCENARIO and msgs[1].time_boot_ms == 400
        utm = msgs[0]
        assert utm.flags & mav.UTM_DATA_AVAIL_FLAGS_NEXT_WAYPOINT_AVAILABLE
        tgt = ned_to_geodetic(comp.target, DEFAULT_HOME)
        assert abs(utm.next_lat - tgt[0] * 1e7) <= 1 and abs(utm.next_lon - tgt[1] * 1e7) <= 1
        assert link.neighbours.current(400, 200)[2] == 1
        # the same tick asked again (lockstep re-ask): the same setpoint, no second broadcast
        _send(ap, dst, auto, wire.LOCAL_POSITION_NED, 400, 0.0, 0.0, -20.0, 0.0, 0.0, 0.0)
        _pump(link)
        again = [m for m in _received(ap) if m.get_type() != "HEARTBEAT"]
        assert [m.get_type() for m in again] == ["SET_POSITION_TARGET_LOCAL_NED"]
        assert (again[0].vx, again[0].vy) == (msgs[1].vx, msgs[1].vy)
        # received at tick 400: seen at 400, 600, 800, gone at 1000 (3 periods)
        assert link.neighbours.current(800, 200)[2] == 1 and link.neighbours.current(1000, 200)[2] == 0
    finally:
        ap.close()
        link.close()

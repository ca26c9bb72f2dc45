"""Mission protocol deviations from PX4, fixed: an unflyable waypoint is refused, PX4's
MIS_DIST_1WP makes a plan invalid, and an upload in progress is not taken over by a
second partner's MISSION_COUNT nor cleared by MISSION_CLEAR_ALL (PX4 answers busy)."""
from __future__ import annotations

import time

from pymavlink import mavutil

from logs.geo import DEFAULT_HOME, ned_to_geodetic
from test_sitl_util import GCS_REMOTE_OFFSET, command, connect, sitl

M = mavutil.mavlink


def _wait(m, types, timeout: float = 5.0, pred=lambda msg: True):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        msg = m.recv_match(type=types, blocking=True, timeout=0.2)
        if msg is not None and pred(msg):
            return msg
    return None


def _item(m, seq: int, lat: float, lon: float, alt: float = 10.0) -> None:
    m.mav.mission_item_int_send(1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 2, 0, 0,
                                int(round(lat * 1e7)), int(round(lon * 1e7)), alt, 0)


def _upload(m, points) -> int:
    """Upload waypoints [(lat, lon)], answering each request; the MISSION_ACK result."""
    m.mav.mission_count_send(1, 1, len(points), 0)
    while True:
        msg = _wait(m, ["MISSION_REQUEST_INT", "MISSION_ACK"])
        assert msg is not None, "no answer"
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        _item(m, msg.seq, *points[msg.seq])


def _count(m) -> int:
    m.mav.mission_request_list_send(1, 1, 0)
    return _wait(m, "MISSION_COUNT").count


def _lla(n: float, e: float) -> tuple[float, float]:
    lat, lon, _ = ned_to_geodetic([n, e, 0.0], DEFAULT_HOME)
    return float(lat), float(lon)


def test_far_waypoints_refused_or_invalid_as_px4() -> None:
    with sitl(1, "--speed", "4") as s:
        m = connect(s.remote(0))
        assert _upload(m, [_lla(10, 10)]) == M.MAV_MISSION_ACCEPTED
        # 16,000 km away: not flown as "here", the plan is refused, the old one kept
        assert _upload(m, [(-47.0, -171.0)]) == M.MAV_MISSION_INVALID_PARAM5_X
        assert _count(m) == 1
        # 5 km: stored (PX4's mission manager acks) but MIS_DIST_1WP (900 m) invalidates it
        assert _upload(m, [_lla(5000, 0)]) == M.MAV_MISSION_ACCEPTED
        t = _wait(m, "STATUSTEXT", pred=lambda x: "too far" in x.text)
        assert t is not None and "5000 m > 900 m" in t.text
        assert command(m, M.MAV_CMD_MISSION_START) == M.MAV_RESULT_TEMPORARILY_REJECTED
        m.mav.param_set_send(1, 1, b"MIS_DIST_1WP", 10000.0, M.MAV_PARAM_TYPE_REAL32)
        assert _wait(m, "PARAM_VALUE", pred=lambda p: p.param_id == "MIS_DIST_1WP").param_value == 10000
        assert _upload(m, [_lla(5000, 0)]) == M.MAV_MISSION_ACCEPTED
        assert command(m, M.MAV_CMD_MISSION_START) == M.MAV_RESULT_ACCEPTED


def test_upload_in_progress_answers_busy() -> None:
    with sitl(1, "--speed", "4") as s:
        a = connect(s.remote(0))                                    # offboard link
        b = mavutil.mavlink_connection(f"udpin:127.0.0.1:{s.base + GCS_REMOTE_OFFSET}",
                                       source_system=254, source_component=190,
                                       dialect="common")   # GCS link, another partner
        b.wait_heartbeat(timeout=10)
        points = [_lla(10, 10), _lla(20, 0)]
        a.mav.mission_count_send(1, 1, 2, 0)
        req = _wait(a, "MISSION_REQUEST_INT")
        assert req is not None and req.seq == 0
        b.mav.mission_count_send(1, 1, 1, 0)                        # take over? no: busy
        nack = _wait(b, "MISSION_ACK", pred=lambda x: x.target_system == 254)
        assert nack is not None and nack.type == M.MAV_MISSION_ERROR
        b.mav.mission_clear_all_send(1, 1, 0)                       # clear? no: busy
        busy = _wait(b, "STATUSTEXT", pred=lambda x: "Busy" in x.text)
        assert busy is not None and "IGN CLEAR CMD" in busy.text
        assert _wait(b, "MISSION_ACK", timeout=1.0, pred=lambda x: x.target_system == 254) is None
        _item(a, 0, *points[0])                                     # A's upload goes on
        req = _wait(a, "MISSION_REQUEST_INT", pred=lambda x: x.seq == 1)   # (seq 0 repeats)
        assert req is not None
        _item(a, 1, *points[1])
        done = _wait(a, "MISSION_ACK")
        assert done is not None and done.type == M.MAV_MISSION_ACCEPTED
        assert _count(a) == 2
        b.mav.mission_clear_all_send(1, 1, 0)                       # idle: cleared and acked
        ok = _wait(b, "MISSION_ACK", pred=lambda x: x.target_system == 254)
        assert ok is not None and ok.type == M.MAV_MISSION_ACCEPTED
        assert _count(a) == 0

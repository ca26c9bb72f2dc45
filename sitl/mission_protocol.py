"""The MAVLink mission protocol on the autopilot side (upload, download, clear, set-current).

Upload: MISSION_COUNT → the vehicle asks for each item with MISSION_REQUEST_INT (MAVLink 2
clients answer with MISSION_ITEM_INT; legacy MISSION_ITEM is accepted too) → MISSION_ACK.
A request not answered within 1 s (wall) is repeated, five times at most, then the transfer
ends with MAV_MISSION_OPERATION_CANCELLED; a new MISSION_COUNT restarts it.  Every item is
checked as it arrives: unsupported command → MAV_MISSION_UNSUPPORTED, unsupported frame →
MAV_MISSION_UNSUPPORTED_FRAME, non-finite/absurd coordinates → MAV_MISSION_INVALID_PARAM5_X…;
the stored mission changes only when the whole upload succeeded.  A position more than
100 km from home (not flyable in a run) → MAV_MISSION_INVALID_PARAM5_X.  PX4 also checks
MIS_DIST_1WP (first waypoint within that distance of home, 0 disables) as its navigator's
feasibility check does: the upload is acknowledged (as PX4's mission manager does) but the
plan is invalid: STATUSTEXT "Mission rejected: 1st WP too far: D m > MAX m", and the
mission mode is refused.  While an upload runs, PX4 answers a MISSION_COUNT from another
partner MISSION_ACK MAV_MISSION_ERROR (the upload goes on) and MISSION_CLEAR_ALL only with
the STATUSTEXT "WPM: IGN CLEAR CMD: Busy" (no ACK, nothing cleared); both flavours do so here.  Download:
MISSION_REQUEST_LIST → MISSION_COUNT, then items on MISSION_REQUEST_INT / MISSION_REQUEST.
MISSION_CLEAR_ALL → MISSION_ACK (when no upload runs).  Geofence and rally plans are not implemented: uploading
one is answered MAV_MISSION_UNSUPPORTED (clearing or downloading one: an empty plan).
"""
from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mav

from sitl import mission as ms

ITEM_INT = mav.MAVLink_mission_item_int_message.unpacker
ITEM_F = mav.MAVLink_mission_item_message.unpacker
COUNT = mav.MAVLink_mission_count_message.unpacker
REQ = struct.Struct("<HBBB")         # MISSION_REQUEST(_INT): seq, target sys/comp, mission_type
ACK = mav.MAVLink_mission_ack_message.unpacker
CURRENT = mav.MAVLink_mission_current_message.unpacker
REACHED = mav.MAVLink_mission_item_reached_message.unpacker
RETRY_S, RETRIES = 1.0, 5
MAX_ABS_ALT_M = 1.0e5
Reply = tuple        # (msgid, payload)
ToNed = Callable[[int, float, float, float], np.ndarray]   # frame, lat deg, lon deg, alt


@dataclass
class Transfer:
    """One vehicle's mission transfer with one partner (sysid, compid)."""

    partner: tuple = (0, 0)
    count: int = 0
    next_seq: int = -1                 # upload: the item asked for; −1 = idle
    items: list = field(default_factory=list)
    asked_wall: float = 0.0
    retries: int = 0
    use_int: bool = True


def ack(partner: tuple, result: int, mission_type: int = 0) -> Reply:
    return (mav.MAVLINK_MSG_ID_MISSION_ACK, ACK.pack(partner[0], partner[1], result, mission_type))


def request(tr: Transfer) -> Reply:
    tr.asked_wall = time.monotonic()
    mid = mav.MAVLINK_MSG_ID_MISSION_REQUEST_INT if tr.use_int else mav.MAVLINK_MSG_ID_MISSION_REQUEST
    return (mid, REQ.pack(tr.next_seq, tr.partner[0], tr.partner[1], 0))


def on_count(tr: Transfer, partner: tuple, count: int, mission_type: int) -> tuple[list, bool]:
    """MISSION_COUNT → (replies, cleared): count 0 clears at once."""
    if mission_type != mav.MAV_MISSION_TYPE_MISSION:
        res = mav.MAV_MISSION_ACCEPTED if count == 0 else mav.MAV_MISSION_UNSUPPORTED
        return [ack(partner, res, mission_type)], False
    if tr.next_seq >= 0 and partner != tr.partner:
        # busy: PX4 answers another partner MAV_MISSION_ERROR and keeps the upload going
        # (mavlink_mission.cpp handle_mission_count, "Request from another partner")
        return [ack(partner, mav.MAV_MISSION_ERROR)], False
    tr.partner, tr.items, tr.retries = partner, [], 0
    if count == 0:
        tr.next_seq = -1
        return [ack(partner, mav.MAV_MISSION_ACCEPTED)], True
    if count > ms.MAX_ITEMS:
        tr.next_seq = -1
        return [ack(partner, mav.MAV_MISSION_NO_SPACE)], False
    tr.count, tr.next_seq, tr.use_int = count, 0, True
    return [request(tr)], False


def check_item(command: int, frame: int, params: tuple, lat: float, lon: float,
               alt: float) -> int:
    """MAV_MISSION_RESULT of one item (ACCEPTED if this autopilot can fly it)."""
    if command not in ms.SUPPORTED_ITEMS:
        return mav.MAV_MISSION_UNSUPPORTED
    if command in ms.NAV_ITEMS:
        if frame not in ms.ABS_FRAMES + ms.REL_FRAMES:
            return mav.MAV_MISSION_UNSUPPORTED_FRAME
        if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
            return mav.MAV_MISSION_INVALID_PARAM5_X
        if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
            return mav.MAV_MISSION_INVALID_PARAM6_Y
        if not (math.isfinite(alt) and abs(alt) < MAX_ABS_ALT_M):
            return mav.MAV_MISSION_INVALID_PARAM7
    elif frame not in ms.ABS_FRAMES + ms.REL_FRAMES + (mav.MAV_FRAME_MISSION,):
        return mav.MAV_MISSION_UNSUPPORTED_FRAME
    if command in (ms.NAV_WAYPOINT, ms.NAV_LOITER_TIME) and not math.isfinite(params[0]):
        return mav.MAV_MISSION_INVALID_PARAM1
    if command == ms.DO_CHANGE_SPEED and not math.isfinite(params[1]):
        return mav.MAV_MISSION_INVALID_PARAM2
    return mav.MAV_MISSION_ACCEPTED


def on_item(tr: Transfer, partner: tuple, f: tuple, is_int: bool,
            to_ned: ToNed) -> tuple[list, list | None]:
    """MISSION_ITEM(_INT) fields (wire order) → (replies, completed item list or None)."""
    p1, p2, p3, p4, x, y, z, seq, command, _ts, _tc, frame, current, autoc, mtype = f
    if tr.next_seq < 0 or partner != tr.partner or mtype != 0:
        return [], None                      # not in an upload with this partner: ignore
    if seq != tr.next_seq:
        return ([request(tr)] if seq < tr.next_seq else
                [ack(partner, mav.MAV_MISSION_INVALID_SEQUENCE)]), None
    if is_int:
        lat, lon = x * 1e-7, y * 1e-7
        xi, yi = int(x), int(y)
    else:
        lat, lon = float(x), float(y)
        ok = math.isfinite(lat) and math.isfinite(lon)
        xi = int(round(lat * 1e7)) if ok and abs(lat) <= 90 else 0
        yi = int(round(lon * 1e7)) if ok and abs(lon) <= 180 else 0
    res = check_item(command, frame, (p1, p2, p3, p4), lat, lon, z)
    if res != mav.MAV_MISSION_ACCEPTED:
        tr.next_seq = -1
        return [ack(partner, res)], None
    target = np.full(3, np.nan)
    if command in ms.NAV_ITEMS:
        here = xi == 0 and yi == 0
        target = to_ned(frame, math.nan if here else lat, math.nan if here else lon, z)
        if not here and np.isnan(target[:2]).any():
            tr.next_seq = -1                 # too far to fly (not "here"): refuse the plan
            return [ack(partner, mav.MAV_MISSION_INVALID_PARAM5_X)], None
    tr.items.append(ms.MissionItem(seq, frame, command, current, autoc, (p1, p2, p3, p4),
                                   xi, yi, float(z), target))
    tr.next_seq += 1
    tr.retries = 0
    if tr.next_seq < tr.count:
        return [request(tr)], None
    tr.next_seq = -1
    return [ack(partner, mav.MAV_MISSION_ACCEPTED)], tr.items


def service(tr: Transfer, now: float) -> list:
    """Re-ask for a missing item; give up after RETRIES."""
    if tr.next_seq < 0 or now - tr.asked_wall < RETRY_S:
        return []
    tr.retries += 1
    if tr.retries > RETRIES:
        tr.next_seq = -1
        return [ack(tr.partner, mav.MAV_MISSION_OPERATION_CANCELLED)]
    return [request(tr)]


def count_reply(plan: ms.MissionPlan, partner: tuple, mission_type: int) -> Reply:
    n = len(plan.items) if mission_type == mav.MAV_MISSION_TYPE_MISSION else 0
    return (mav.MAVLINK_MSG_ID_MISSION_COUNT,
            COUNT.pack(n, partner[0], partner[1], mission_type))


def item_reply(plan: ms.MissionPlan, partner: tuple, seq: int, as_int: bool,
               mission_type: int) -> Reply | None:
    """The stored item ``seq`` as MISSION_ITEM_INT (or MISSION_ITEM); out of range → NACK."""
    if mission_type != mav.MAV_MISSION_TYPE_MISSION or not 0 <= seq < len(plan.items):
        return ack(partner, mav.MAV_MISSION_INVALID_SEQUENCE, mission_type)
    it = plan.items[seq]
    cur = int(seq == plan.seq)
    if as_int:
        return (mav.MAVLINK_MSG_ID_MISSION_ITEM_INT,
                ITEM_INT.pack(*it.params, it.x, it.y, it.z, seq, it.command, partner[0],
                              partner[1], it.frame, cur, it.autocontinue, 0))
    return (mav.MAVLINK_MSG_ID_MISSION_ITEM,
            ITEM_F.pack(*it.params, it.x * 1e-7, it.y * 1e-7, it.z, seq, it.command, partner[0],
                        partner[1], it.frame, cur, it.autocontinue, 0))


def current_payload(plan: ms.MissionPlan, in_mission_mode: bool) -> bytes:
    """MISSION_CURRENT: seq, total, mission_state, mission_mode."""
    return CURRENT.pack(plan.seq, len(plan.items), plan.state, 1 if in_mission_mode else 2)


def reached_payload(seq: int) -> bytes:
    return REACHED.pack(seq)


def busy(tr: Transfer) -> bool:
    """An upload is under way (PX4's MAVLINK_WPM_STATE_GETLIST)."""
    return tr.next_seq >= 0


def first_wp_too_far(items: list, home_ned_m: np.ndarray, max_m: float) -> str | None:
    """PX4's MIS_DIST_1WP check: the STATUSTEXT if the first item with a position lies
    farther than ``max_m`` (horizontally) from home; None if fine or ``max_m`` <= 0."""
    if max_m <= 0:
        return None
    for it in items:
        if it.command in ms.NAV_ITEMS and not np.isnan(it.target_ned_m[:2]).any():
            d = float(np.hypot(*(it.target_ned_m[:2] - home_ned_m[:2])))
            if d > max_m:
                return f"Mission rejected: 1st WP too far: {d:.0f} m > {max_m:.0f} m"
            return None
    return None

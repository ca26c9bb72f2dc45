"""The link's mission part (``link.mission``, MAVSDK's Mission plugin): upload a plan of
waypoints with the MAVLink mission protocol (MISSION_COUNT, then MISSION_ITEM_INT per
MISSION_REQUEST(_INT), until MISSION_ACK), clear it, start it."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge import wire
from autopilot_bridge.actions import Action, Actions, CommandError, Wait
from autopilot_bridge.connection import Connection

MISSION = mavlink.MAV_MISSION_TYPE_MISSION
ACCEPTED = mavlink.MAV_MISSION_ACCEPTED
RESEND_S = 1.0                    # nothing heard: send the last message again
TRANSFER_TIMEOUT_S = 10.0


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One waypoint: latitude/longitude (deg), altitude above home (m)."""

    lat_deg: float
    lon_deg: float
    rel_alt_m: float
    command: int = mavlink.MAV_CMD_NAV_WAYPOINT
    hold_s: float = 0.0


class Mission:
    """State: the sequence number the autopilot asked for last (−1: none), and its
    MISSION_ACK result (None: none yet)."""

    __slots__ = ("_link", "_action", "requested", "ack")

    def __init__(self, link: Connection, action: Actions) -> None:
        self._link = link
        self._action = action
        self.requested = -1
        self.ack: int | None = None

    def on_request(self, f: tuple) -> None:
        """MISSION_REQUEST / MISSION_REQUEST_INT (wire order: seq, system, component, type)."""
        seq, _sys, _comp, mission_type = f
        if mission_type == MISSION:
            self.requested = seq

    def on_ack(self, f: tuple) -> None:
        """MISSION_ACK (wire order: system, component, result, type)."""
        _sys, _comp, result, mission_type = f
        if mission_type == MISSION:
            self.ack = result

    def _item(self, seq: int, it: MissionItem) -> bytes:
        ln = self._link
        return ln.packer.message(
            wire.MISSION_ITEM_INT, it.hold_s, 0.0, 0.0, math.nan,
            round(it.lat_deg * 1e7), round(it.lon_deg * 1e7), float(it.rel_alt_m), seq,
            it.command, ln.target, mavlink.MAV_COMP_ID_AUTOPILOT1,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0, 1, MISSION)

    def _until_answer(self, last: int, resend: bytes, what: str) -> Action:
        """Wait for a new request or an ACK, sending ``resend`` again while silent."""
        ln = self._link
        end = time.monotonic() + TRANSFER_TIMEOUT_S
        nxt = [time.monotonic() + RESEND_S]

        def answered() -> bool:
            if self.ack is not None or self.requested != last:
                return True
            if time.monotonic() > nxt[0]:
                nxt[0] = time.monotonic() + RESEND_S
                ln.send(resend)
            return False
        yield Wait(answered, end, f"{what}: the autopilot stopped answering")

    def upload(self, items: list[MissionItem]) -> Action:
        """Replace the autopilot's mission with ``items``; raises :class:`CommandError`
        (with the MAV_MISSION_RESULT) if it refuses the plan."""
        ln = self._link
        if ln.packer is None:
            raise CommandError(wire.MISSION_COUNT, -1, "mission upload: no autopilot yet")
        self.requested, self.ack = -1, None
        frame = ln.packer.message(wire.MISSION_COUNT, len(items), ln.target,
                                  mavlink.MAV_COMP_ID_AUTOPILOT1, MISSION)
        ln.send(frame)
        last = -1
        while True:
            yield from self._until_answer(last, frame, "mission upload")
            if self.ack is not None:
                break
            last = self.requested
            if not 0 <= last < len(items):
                continue
            frame = self._item(last, items[last])
            ln.send(frame)
        if self.ack != ACCEPTED:
            raise CommandError(wire.MISSION_COUNT, self.ack, "mission upload")

    def clear(self) -> Action:
        """MISSION_CLEAR_ALL, until the autopilot acknowledges."""
        ln = self._link
        self.requested, self.ack = -1, None
        frame = ln.packer.message(wire.MISSION_CLEAR_ALL, ln.target,
                                  mavlink.MAV_COMP_ID_AUTOPILOT1, MISSION)
        ln.send(frame)
        yield from self._until_answer(-1, frame, "mission clear")
        if self.ack != ACCEPTED:
            raise CommandError(wire.MISSION_CLEAR_ALL, self.ack, "mission clear")

    def start(self) -> Action:
        """MAV_CMD_MISSION_START from the first item (the vehicle must be armed)."""
        yield from self._action.command(mavlink.MAV_CMD_MISSION_START, 0.0, 0.0,
                                        what="mission start")

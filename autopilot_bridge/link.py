"""Companion-side MAVLink link to one autopilot, organised as MAVSDK is.

A :class:`Link` is a :class:`~autopilot_bridge.connection.Connection` (the transport:
one non-blocking socket from a mavutil connection string, the packer of everything it
sends) plus the frame scan (:mod:`logs.framescan`) and dispatch.  What the frames mean
lives in its parts, each with its own declared state, as MAVSDK's plugins:

- ``link.telemetry`` (:class:`~autopilot_bridge.telemetry.Telemetry`): the autopilot's state;
- ``link.action`` (:class:`~autopilot_bridge.actions.Actions`): commands, arm, takeoff, land;
- ``link.offboard`` (:class:`~autopilot_bridge.offboard.Offboard`): velocity setpoints;
- ``link.param`` (:class:`~autopilot_bridge.params.Params`): read and write parameters;
- ``link.mission`` (:class:`~autopilot_bridge.mission.Mission`): upload, clear, start;
- ``link.neighbours`` (:class:`~autopilot_bridge.neighbours.Neighbours`): the neighbour
  table from relayed UTM_GLOBAL_POSITION, and the own broadcast.

Actions (``link.connect``, ``link.action.arm``, ``link.offboard.start``…) are generators
of :class:`Wait` steps: :class:`autopilot_bridge.runner.Runner` drives many of them from one
selector; :meth:`Link.run` drives one with a private loop.  Positions are SI in the shared
NED frame about ``home``; MAVLink units appear only at the wire.
"""
from __future__ import annotations

import select
import time
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge import wire
from autopilot_bridge.actions import (CMD_ARM_DISARM, CMD_NAV_LAND,  # noqa: F401 (re-exported)
                                      CMD_REQUEST_MESSAGE, CMD_SET_MESSAGE_INTERVAL, MAV_RESULT,
                                      Action, ActionTimeout, Actions, CommandError,
                                      CommandTimeout, ConnectTimeout, LinkError, Wait)
from autopilot_bridge.connection import (MAV_COMP_ID_ONBOARD_COMPUTER, Connection,  # noqa: F401
                                         Endpoint, parse_url)
from autopilot_bridge.mission import Mission
from autopilot_bridge.neighbours import Neighbours
from autopilot_bridge.offboard import Offboard
from autopilot_bridge.params import Params
from logs.framescan import scan_frames
from logs.geo import DEFAULT_HOME
from logs.identity import UAS_ID_LEN
from logs.mavframe import Signer

MAV_TYPE_ONBOARD_CONTROLLER = mavlink.MAV_TYPE_ONBOARD_CONTROLLER
MAV_AUTOPILOT_INVALID = mavlink.MAV_AUTOPILOT_INVALID
MAV_AUTOPILOT_ARDUPILOTMEGA = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
MAV_COMP_ID_AUTOPILOT1 = mavlink.MAV_COMP_ID_AUTOPILOT1
UNUSED_STREAMS = (mavlink.MAVLINK_MSG_ID_GPS_RAW_INT, mavlink.MAVLINK_MSG_ID_ATTITUDE,
                  mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
HB_AUTOPILOT = mavlink.MAVLink_heartbeat_message.ordered_fieldnames.index("autopilot")
HEARTBEAT_PERIOD_S = 1.0
SIGNATURE_KINDS = {"unsigned": "unsigned", "bad_signature": "bad_signature",
                   "future_timestamp": "bad_signature"}

WANTED = {k: wire.STRUCTS[k] for k in (
    wire.HEARTBEAT, wire.SYS_STATUS, wire.SYSTEM_TIME, wire.LOCAL_POSITION_NED,
    wire.COMMAND_ACK, wire.HOME_POSITION, wire.STATUSTEXT, wire.UTM_GLOBAL_POSITION,
    wire.PARAM_VALUE, wire.MISSION_REQUEST, wire.MISSION_REQUEST_INT, wire.MISSION_ACK)}

UTM = wire.UTM_GLOBAL_POSITION
UTM_STRUCT = WANTED[UTM]
UTM_UAS_ID = 15                       # the uas_id field's place in UTM_STRUCT
NO_UAS_ID = bytes(UAS_ID_LEN)

__all__ = ["Link", "Endpoint", "parse_url", "Wait", "Action", "LinkError", "ConnectTimeout",
           "CommandError", "CommandTimeout", "ActionTimeout", "MAV_RESULT", "WANTED"]


class Link(Connection):
    """One companion's connection to one autopilot (see module docstring)."""

    __slots__ = ("trim_streams", "rejected", "on_position", "_verifier", "_next_hb",
                 "action", "offboard", "param", "mission", "neighbours", "uas_id")

    def __init__(self, url: str, *, target_sysid: int | None = None,
                 compid: int = MAV_COMP_ID_ONBOARD_COMPUTER, home: tuple = DEFAULT_HOME,
                 signing_key: bytes | None = None, f_s_hz: float = 5.0,
                 trim_streams: bool = True, uas_id: bytes | None = None) -> None:
        super().__init__(url, target_sysid, compid, home, signing_key, f_s_hz)
        self.uas_id = uas_id          # radio identity (default: from the sysid, up to 250)
        self.trim_streams = trim_streams
        self.rejected = {"unsigned": 0, "bad_signature": 0}
        self.on_position: Callable[[int], None] | None = None   # called per LOCAL_POSITION_NED
        self._verifier = Signer(signing_key) if signing_key else None
        self._next_hb = 0.0
        self.action = Actions(self)
        self.offboard = Offboard(self, self.action)
        self.param = Params(self)
        self.mission = Mission(self, self.action)
        self.neighbours = Neighbours(self)

    # --------------------------------------------------------------- receive
    def on_readable(self) -> int:
        """Drain the socket and handle every frame; returns the number of datagrams."""
        count = 0
        sock = self.sock
        while True:
            try:
                if self.ep.kind == "tcp":
                    if self._tcp_state != "up":
                        return count
                    try:
                        data = sock.recv(65536)
                    except (ConnectionResetError, ConnectionRefusedError, TimeoutError):
                        data = b""
                    if not data:                 # autopilot closed the connection: reconnect
                        self._tcp_lost()
                        return count
                    data = self._tcp_buf + data
                else:
                    data, addr = sock.recvfrom(65536)
                    if self.ep.kind == "udpin":
                        self.peer = addr
            except (BlockingIOError, InterruptedError):
                return count
            except ConnectionRefusedError:
                return count
            count += 1
            tail = self.handle(data)
            if self.ep.kind == "tcp":
                self._tcp_buf = data[tail:]        # keep a frame split across reads

    def handle(self, data: bytes) -> int:
        """Handle one datagram (possibly several frames); returns where a truncated last
        frame starts (``len(data)`` if none)."""
        scan = scan_frames(data, self._verifier, self._count_reject, wanted=WANTED,
                           mavlink1=True, keep_raw=False)
        on_utm = self.neighbours.on_utm
        own = self.neighbours.own_id()
        for msgid, sysid, compid, payload, _ in scan.frames:
            self.frames_in += 1
            if msgid == UTM:                     # the many: neighbours' broadcasts
                f = UTM_STRUCT.unpack_from(payload)
                uid = f[UTM_UAS_ID]
                if uid != NO_UAS_ID:             # radio identity: its uas_id
                    if uid != own:
                        on_utm(uid, f)
                elif sysid != self.target:       # a sender without one: its sysid
                    on_utm(sysid, f)
            else:
                self._dispatch(msgid, sysid, compid, WANTED[msgid].unpack_from(payload))
        return scan.tail

    def _dispatch(self, msgid: int, sysid: int, compid: int, f: tuple) -> None:
        """One wanted frame (fields in wire order) of the autopilot to the part it concerns."""
        tgt = self.target
        if tgt is None and msgid == wire.HEARTBEAT and f[HB_AUTOPILOT] != MAV_AUTOPILOT_INVALID:
            self.set_target(sysid)
            tgt = sysid
        if sysid != tgt or compid != MAV_COMP_ID_AUTOPILOT1:
            return
        tel = self.telemetry
        tel.last_rx = time.monotonic()
        if msgid == wire.LOCAL_POSITION_NED:
            if tel.on_local_position(f) and self.on_position is not None:
                self.on_position(tel.t_ms)
        elif msgid == wire.HEARTBEAT:
            tel.on_heartbeat(f)
            if self.flavour is None:
                self.flavour = ("ardupilot" if f[HB_AUTOPILOT] == MAV_AUTOPILOT_ARDUPILOTMEGA
                                else "px4")
        elif msgid == wire.COMMAND_ACK:
            self.action.on_ack(f)
        elif msgid == wire.HOME_POSITION:
            tel.on_home_position(f)
        elif msgid == wire.SYS_STATUS:
            tel.on_sys_status(f)
        elif msgid == wire.SYSTEM_TIME:
            tel.on_system_time(f)
        elif msgid == wire.STATUSTEXT:
            tel.on_statustext(f)
        elif msgid == wire.PARAM_VALUE:
            self.param.on_value(f)
        elif msgid == wire.MISSION_REQUEST_INT or msgid == wire.MISSION_REQUEST:
            self.mission.on_request(f)
        elif msgid == wire.MISSION_ACK:
            self.mission.on_ack(f)

    def _count_reject(self, kind: str) -> None:
        """Signature rejections are counted; other bad input is dropped silently."""
        key = SIGNATURE_KINDS.get(kind)
        if key is not None:
            self.rejected[key] += 1

    # ------------------------------------------------------------- periodic
    def service(self, now: float) -> None:
        """Periodic duties: own HEARTBEAT at 1 Hz (wall); the offboard setpoint stream
        at 20 Hz (wall), as MAVSDK's offboard plugin does; a dropped TCP connection is
        re-established every TCP_RECONNECT_S."""
        if self.ep.kind == "tcp" and self._tcp_state != "up":
            self._tcp_service(now)
        self.offboard.service(now)
        if now >= self._next_hb and self.packer is not None and self.peer is not None:
            self._next_hb = now + HEARTBEAT_PERIOD_S
            self.send(self.packer.message(wire.HEARTBEAT, 0, MAV_TYPE_ONBOARD_CONTROLLER,
                                          MAV_AUTOPILOT_INVALID, 0, mavlink.MAV_STATE_ACTIVE,
                                          3))

    def connect(self, timeout_s: float = 10.0) -> Action:
        """Wait for a heartbeat, the home position and a local position (MAVSDK's
        "wait for health"): raises :class:`ConnectTimeout` with one clear line."""
        deadline = time.monotonic() + timeout_s
        tel = self.telemetry
        yield Wait(lambda: tel.heartbeats > 0, deadline,
                   f"no autopilot heartbeat on {self.ep} within {timeout_s:g} s", ConnectTimeout)
        asked = [0.0]

        def ready() -> bool:
            now = time.monotonic()
            if tel.offset is None and now > asked[0]:
                asked[0] = now + 1.0
                self.action.send_command(CMD_REQUEST_MESSAGE, float(wire.HOME_POSITION))
            return tel.offset is not None and tel.t_ms >= 0 and tel.gps_healthy is not False
        yield Wait(ready, deadline, f"autopilot on {self.ep} not healthy (home/local position) "
                   f"within {timeout_s:g} s", ConnectTimeout)
        if self.trim_streams:
            for msgid in UNUSED_STREAMS:       # fewer frames on both sides; acks ignored
                self.action.send_command(CMD_SET_MESSAGE_INTERVAL, float(msgid), -1.0)

    # ----------------------------------------------------------- blocking use
    def run(self, action: Action) -> None:
        """Drive one action to completion with a private select loop (standalone use)."""
        for step in action:
            while not step.until():
                now = time.monotonic()
                if now > step.deadline:
                    raise step.error(step.what)
                self.service(now)
                r, _, _ = select.select([self.sock], [], [], min(0.05, max(0.0, step.deadline - now)))
                if r:
                    self.on_readable()

    def spin(self, seconds: float) -> None:
        """Keep the link serviced for ``seconds`` (handles telemetry and callbacks)."""
        end = time.monotonic() + seconds
        self.run(iter([Wait(lambda: time.monotonic() >= end, end + 60.0, "spin")]))

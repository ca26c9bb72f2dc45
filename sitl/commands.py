"""Commands to the simulated vehicles (a part of :class:`sitl.server.SitlServer`):
COMMAND_LONG / COMMAND_INT, SET_MODE, TIMESYNC and MAVLink FTP (NAKed).  What a command
does to the airframe is :meth:`sitl.autopilot.Vehicle.command`; stream and message
intervals go to :class:`sitl.streams.TelemetryStreams`."""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mav

from sitl import mavwire as mw
from sitl import mission_protocol as mp
from sitl.context import Context
from sitl.offboard import global_to_ned
from sitl.replies import Replies
from sitl.streams import TelemetryStreams
from sitl.telemetry import STREAMABLE, autopilot_version
from sitl.transport import UdpLink


FTP_NAK, FTP_ERR_UNKNOWN_COMMAND = 129, 9
MSGID_END = 1 << 24
# the older requests that name one message
REQUESTED_BY = {mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                mav.MAV_CMD_GET_HOME_POSITION: mav.MAVLINK_MSG_ID_HOME_POSITION}
TIMESYNC = mw.PACKERS[mav.MAVLINK_MSG_ID_TIMESYNC]
FTP = mw.PACKERS[mav.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL]


class Commands:
    """Stateless: commands act on the vehicles' state and on the other parts."""

    __slots__ = ("ctx", "replies", "telemetry")

    def __init__(self, ctx: Context, replies: Replies, telemetry: TelemetryStreams) -> None:
        self.ctx = ctx
        self.replies = replies
        self.telemetry = telemetry

    def on_command(self, i: int, link: UdpLink, fr: mw.Frame, msg) -> None:
        """COMMAND_LONG / COMMAND_INT: the ACK first, then what was requested (framed in
        that order: signing stamps)."""
        if fr.msgid == mav.MAVLINK_MSG_ID_COMMAND_LONG:
            prm = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                   msg.param7)
            frame = None
        else:
            prm = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7,
                   msg.z)
            frame = msg.frame
        replies = self.replies
        replies.hold(link)
        try:
            res = self.command(i, link, msg.command, prm, frame)
        finally:
            later = replies.release()
        replies.ack(i, link, fr, msg.command, res)
        replies.send_all(i, link, later)

    def command(self, i: int, link: UdpLink, cmd: int, prm: tuple, frame: int | None) -> int:
        """One COMMAND_LONG / COMMAND_INT (``frame`` None for LONG; then x/y are degrees)."""
        ctx = self.ctx
        v = ctx.vehicles[i]
        af = ctx.airframes
        p_est = af.p_est[i]
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self.telemetry.set_interval(link, prm[0], prm[1])
        if cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            mid = prm[0]
            ok = math.isfinite(mid) and 0 <= mid < MSGID_END
            return self.send_requested(i, link, int(mid) if ok else -1)
        if cmd in REQUESTED_BY:
            return self.send_requested(i, link, REQUESTED_BY[cmd])
        if cmd == mav.MAV_CMD_DO_REPOSITION:
            speed, flags, _p3, _yaw, lat, lon, alt = prm
            target = global_to_ned(ctx.cfg.home, af.homes[i],
                                   frame if frame is not None else mav.MAV_FRAME_GLOBAL,
                                   lat, lon, alt)
            if target is None:
                return mav.MAV_RESULT_DENIED
            return v.reposition(target, speed, flags, p_est)
        return v.command(cmd, prm, ctx.t, ctx.tg(), p_est)

    def send_requested(self, i: int, link: UdpLink, mid: int) -> int:
        """MAV_CMD_REQUEST_MESSAGE (and the older requests that name one message)."""
        v = self.ctx.vehicles[i]
        if mid == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self.replies.reply(i, link, mid, autopilot_version(v))
        elif mid in STREAMABLE:
            self.replies.reply(i, link, mid, self.telemetry.payload(i, mid))
        elif mid == mav.MAVLINK_MSG_ID_MISSION_CURRENT:
            self.replies.reply(i, link, mid, mp.current_payload(v.mission, v.in_mission_mode()))
        else:
            return mav.MAV_RESULT_UNSUPPORTED
        return mav.MAV_RESULT_ACCEPTED

    def on_set_mode(self, i: int, link: UdpLink, fr: mw.Frame, msg) -> None:
        ctx = self.ctx
        v = ctx.vehicles[i]
        if v.px4:
            prm = (float(msg.base_mode), float((msg.custom_mode >> 16) & 0xFF),
                   float((msg.custom_mode >> 24) & 0xFF), 0.0, 0.0, 0.0, 0.0)
        else:
            prm = (float(msg.base_mode), float(msg.custom_mode), 0.0, 0.0, 0.0, 0.0, 0.0)
        res = v.command(mav.MAV_CMD_DO_SET_MODE, prm, ctx.t, ctx.tg(), ctx.airframes.p_est[i])
        self.replies.ack(i, link, fr, mav.MAVLINK_MSG_ID_SET_MODE, res)

    def on_timesync(self, i: int, link: UdpLink, fr: mw.Frame, msg) -> None:
        if msg.tc1 == 0:
            self.replies.reply(i, link, mav.MAVLINK_MSG_ID_TIMESYNC,
                                   TIMESYNC.pack(self.ctx.t_ms * 1_000_000, msg.ts1))

    def on_ftp(self, i: int, link: UdpLink, fr: mw.Frame, msg) -> None:
        """MAVLink FTP is not implemented: NAK every request at once (clients fall back)."""
        req = bytes(msg.payload)
        seq = (req[0] | (req[1] << 8)) + 1
        body = bytes((seq & 0xFF, (seq >> 8) & 0xFF, req[2], FTP_NAK, 1, req[3], 0, 0)) + \
            req[8:12] + bytes((FTP_ERR_UNKNOWN_COMMAND,))
        self.replies.reply(i, link, mav.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL,
                               FTP.pack(0, fr.sysid, fr.compid, *body.ljust(251, b"\0")))

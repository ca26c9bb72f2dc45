"""The SITL server's replies (a part of :class:`sitl.server.SitlServer`): frames queued on
a link until the next send, COMMAND_ACK, rate-limited STATUSTEXT notices, and what a
vehicle's logic produced since it last ran (events, notices, mission progress).

While a command executes its replies on the command's link are held, so that the
COMMAND_ACK is framed first and what the command asked for follows (signing stamps and
sequence numbers in that order)."""
from __future__ import annotations

import time

from pymavlink.dialects.v20 import common as mav

from sitl import mavwire as mw
from sitl import mission_protocol as mp
from sitl.context import Context
from sitl.isolation import Budgets
from sitl.streams import TelemetryStreams
from sitl.telemetry import statustext
from sitl.transport import Transport, UdpLink


NOTICE_MIN_INTERVAL_S = 1.0
NOTICE_TABLE_MAX = 512
ACK = mw.PACKERS[mav.MAVLINK_MSG_ID_COMMAND_ACK]


class Replies:
    """State: the held replies of the command being executed (link, [(msgid, payload)])
    and the wall time each (vehicle, text) notice was last sent."""

    __slots__ = ("ctx", "transport", "budgets", "telemetry", "held", "notice_wall")

    def __init__(self, ctx: Context, transport: Transport, budgets: Budgets,
                 telemetry: TelemetryStreams) -> None:
        self.ctx = ctx
        self.transport = transport
        self.budgets = budgets
        self.telemetry = telemetry
        self.held: tuple[UdpLink, list] | None = None
        self.notice_wall: dict[tuple[int, str], float] = {}

    def reply(self, i: int, link: UdpLink, msgid: int, payload: bytes) -> None:
        """Queue one frame on ``link`` (dropped past the reply bound, sitl.isolation)."""
        h = self.held
        if h is not None and h[0] is link:
            h[1].append((msgid, payload))
            return
        if not self.budgets.reply_room(i, len(link.out)):
            return
        self.transport.queue(i, link, link.tx.frame(msgid, payload))

    def to_all(self, i: int, msgid: int, payload: bytes) -> None:
        """One frame on every link of vehicle ``i``."""
        for link in self.transport.links[i]:
            self.reply(i, link, msgid, payload)

    def send_all(self, i: int, link: UdpLink, replies: list) -> None:
        for msgid, payload in replies:
            self.reply(i, link, msgid, payload)

    def hold(self, link: UdpLink) -> None:
        self.held = (link, [])

    def release(self) -> list:
        """Stop holding; returns the held (msgid, payload) in order."""
        _, later = self.held
        self.held = None
        return later

    def ack(self, i: int, link: UdpLink, fr: mw.Frame, cmd: int, result: int) -> None:
        self.reply(i, link, mav.MAVLINK_MSG_ID_COMMAND_ACK,
                   ACK.pack(cmd, result, 0, 0, fr.sysid, fr.compid))

    def notice(self, i: int, severity: int, text: str) -> None:
        """STATUSTEXT to both links of vehicle i, each text at most once a second.  The
        table of recent texts is pruned, so distinct texts cannot grow memory."""
        now = time.monotonic()
        key = (i, text)
        table = self.notice_wall
        if now - table.get(key, -10.0) < NOTICE_MIN_INTERVAL_S:
            return
        if len(table) >= NOTICE_TABLE_MAX:
            for k in [k for k, t in table.items() if now - t >= NOTICE_MIN_INTERVAL_S]:
                del table[k]
            if len(table) >= NOTICE_TABLE_MAX:
                return                  # a flood of distinct texts within one second
        table[key] = now
        self.to_all(i, mav.MAVLINK_MSG_ID_STATUSTEXT, statustext(severity, text))

    def drain_vehicle(self, i: int) -> None:
        """Vehicle events → log; STATUSTEXT notices → both links (rate-limited per text);
        mission progress → MISSION_ITEM_REACHED / MISSION_CURRENT on both links."""
        ctx = self.ctx
        v = ctx.vehicles[i]
        if v.events:
            if any(kind in ("mode", "arming") for kind, _ in v.events):
                hb = self.telemetry.payload(i, mav.MAVLINK_MSG_ID_HEARTBEAT)  # announce at once
                self.to_all(i, mav.MAVLINK_MSG_ID_HEARTBEAT, hb)
            if ctx.log is not None:
                for kind, text in v.events:
                    ctx.log.event(ctx.t, i, kind, text)
            v.events.clear()
        if v.notices:
            for sev, text in v.notices:
                self.notice(i, sev, text)
            v.notices.clear()
        plan = v.mission
        if plan.reached or plan.current_dirty:
            for seq in plan.reached:
                self.to_all(i, mav.MAVLINK_MSG_ID_MISSION_ITEM_REACHED, mp.reached_payload(seq))
            plan.reached.clear()
            plan.current_dirty = False
            self.to_all(i, mav.MAVLINK_MSG_ID_MISSION_CURRENT,
                        mp.current_payload(plan, v.in_mission_mode()))

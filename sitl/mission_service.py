"""The mission protocol of the simulated vehicles (a part of
:class:`sitl.server.SitlServer`): uploads, downloads, clear and set-current, over the
transfer state machines of :mod:`sitl.mission_protocol`; the plan itself lives in each
vehicle's :class:`sitl.mission.MissionPlan`."""
from __future__ import annotations

import time

import numpy as np
from pymavlink.dialects.v20 import common as mav

from sitl import mavwire as mw
from sitl import mission_protocol as mp
from sitl.context import Context
from sitl.offboard import global_to_ned
from sitl.replies import Replies
from sitl.transport import UdpLink



def _partner(fr: mw.Frame) -> tuple[int, int]:
    return (fr.sysid, fr.compid)


class MissionService:
    """State per vehicle: its upload transfer and the link the transfer talks on."""

    __slots__ = ("ctx", "replies", "transfers", "transfer_links")

    def __init__(self, ctx: Context, replies: Replies) -> None:
        n = ctx.cfg.n
        self.ctx = ctx
        self.replies = replies
        self.transfers = [mp.Transfer() for _ in range(n)]
        self.transfer_links: list[UdpLink | None] = [None] * n

    def service(self) -> None:
        """Repeat unanswered mission item requests (mission protocol time-outs)."""
        now = time.monotonic()
        for i, tr in enumerate(self.transfers):
            link = self.transfer_links[i]
            if tr.next_seq >= 0 and link is not None:
                for mid, payload in mp.service(tr, now):
                    self.replies.reply(i, link, mid, payload)

    def on_count(self, i: int, link: UdpLink, fr: mw.Frame, msg) -> None:
        replies, cleared = mp.on_count(self.transfers[i], _partner(fr), msg.count,
                                       msg.mission_type)
        if cleared:
            self.store(i, [])
        if self.transfers[i].partner == _partner(fr):    # not when refused as busy
            self.transfer_links[i] = link
        self.replies.send_all(i, link, replies)

    def on_item(self, i: int, link: UdpLink, fr: mw.Frame, msg) -> None:
        ctx = self.ctx
        is_int = fr.msgid == mav.MAVLINK_MSG_ID_MISSION_ITEM_INT
        f = (mp.ITEM_INT if is_int else mp.ITEM_F).unpack(fr.payload)
        why = None
        replies, items = mp.on_item(self.transfers[i], _partner(fr), f, is_int,
                                    lambda frame, la, lo, al: self._target(i, frame, la, lo, al))
        if items is not None:
            v = ctx.vehicles[i]
            why = (mp.first_wp_too_far(items, ctx.airframes.homes[i], v.p("MIS_DIST_1WP"))
                   if v.px4 else None)
            self.store(i, items, why)
        self.replies.send_all(i, link, replies)
        if items is not None and why is not None:       # after the ACK, as PX4's navigator
            self.replies.notice(i, mav.MAV_SEVERITY_CRITICAL, why)

    def _target(self, i: int, frame: int, lat: float, lon: float, alt: float) -> np.ndarray:
        got = global_to_ned(self.ctx.cfg.home, self.ctx.airframes.homes[i], frame, lat, lon, alt)
        return np.full(3, np.nan) if got is None else got

    def store(self, i: int, items: list, invalid: str | None = None) -> None:
        ctx = self.ctx
        v = ctx.vehicles[i]
        v.mission.replace(items, v.px4, invalid)
        v.mission_replaced(ctx.airframes.p_est[i])
        if ctx.log is not None:
            ctx.log.event(ctx.t, i, "mission", f"mission of {len(items)} items stored")

    def on_request_list(self, i: int, link: UdpLink, fr: mw.Frame, msg) -> None:
        self.replies.reply(i, link, *mp.count_reply(self.ctx.vehicles[i].mission,
                                                        _partner(fr), msg.mission_type))

    def on_request(self, i: int, link: UdpLink, fr: mw.Frame, msg) -> None:
        as_int = fr.msgid == mav.MAVLINK_MSG_ID_MISSION_REQUEST_INT
        self.replies.reply(i, link, *mp.item_reply(self.ctx.vehicles[i].mission,
                                                       _partner(fr), msg.seq, as_int,
                                                       msg.mission_type))

    def on_clear(self, i: int, link: UdpLink, fr: mw.Frame, msg) -> None:
        if mp.busy(self.transfers[i]):          # PX4: STATUSTEXT only, nothing cleared
            self.replies.notice(i, mav.MAV_SEVERITY_CRITICAL, "WPM: IGN CLEAR CMD: Busy")
            return
        if msg.mission_type == mav.MAV_MISSION_TYPE_MISSION:
            self.store(i, [])
        self.replies.reply(i, link, *mp.ack(_partner(fr), mav.MAV_MISSION_ACCEPTED,
                                           msg.mission_type))

    def on_set_current(self, i: int, link: UdpLink, fr: mw.Frame, msg) -> None:
        ctx = self.ctx
        v = ctx.vehicles[i]
        res = v.command(mav.MAV_CMD_DO_SET_MISSION_CURRENT, (float(msg.seq), 0, 0, 0, 0, 0, 0),
                        ctx.t, ctx.tg(), ctx.airframes.p_est[i])
        if res != mav.MAV_RESULT_ACCEPTED:
            self.replies.notice(i, mav.MAV_SEVERITY_WARNING, "mission: no such item")
        v.mission.current_dirty = True

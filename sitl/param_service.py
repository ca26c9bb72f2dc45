"""The parameter protocol of the simulated vehicles (a part of
:class:`sitl.server.SitlServer`; the values live in each vehicle's
:class:`sitl.params.ParamStore`).

PARAM_REQUEST_LIST starts (a repeated one restarts) one stream per link that sends
``PARAM_BURST`` PARAM_VALUE per tick, as PX4's MavlinkParametersManager sends at most 20
per pass of its loop on UDP links and restarts its list when asked again.  PARAM_SET
answers with the new value on both links, as the firmwares broadcast it."""
from __future__ import annotations


from pymavlink.dialects.v20 import common as mav

from sitl import mavwire as mw
from sitl.context import Context
from sitl.params import PARAM_SET_RAW, SEVERITY_PARAM_REFUSED, SEVERITY_PARAM_UNKNOWN, param_name
from sitl.replies import Replies
from sitl.transport import UdpLink


PARAM_BURST = 20
PARAM_VALUE = mav.MAVLINK_MSG_ID_PARAM_VALUE
READ_ID = slice(4, 20)           # PARAM_REQUEST_READ wire order: index, sys, comp, id[16]


class ParamService:
    """State: the paced list streams, (vehicle, link name) → [link, next index]."""

    __slots__ = ("ctx", "replies", "streams")

    def __init__(self, ctx: Context, replies: Replies) -> None:
        self.ctx = ctx
        self.replies = replies
        self.streams: dict[tuple[int, str], list] = {}

    def service(self) -> None:
        """Send the next slice of every parameter stream (once per tick)."""
        reply = self.replies.reply
        for key, st in list(self.streams.items()):
            i, (link, k) = key[0], st
            store = self.ctx.vehicles[i].params
            end = min(k + PARAM_BURST, len(store.names))
            for name in store.names[k:end]:
                reply(i, link, PARAM_VALUE, store.value_payload(name))
            if end >= len(store.names):
                del self.streams[key]
            else:
                st[1] = end

    def on_list(self, i: int, link: UdpLink, fr: mw.Frame, msg) -> None:
        """PARAM_REQUEST_LIST: (re)start this link's paced stream at index 0."""
        self.streams[(i, link.name)] = [link, 0]

    def on_read(self, i: int, link: UdpLink, fr: mw.Frame, msg) -> None:
        ctx = self.ctx
        store = ctx.vehicles[i].params
        name = param_name(fr.payload[READ_ID])
        if msg.param_index >= 0:
            name = store.names[msg.param_index] if msg.param_index < len(store.names) else ""
        payload = store.value_payload(name)
        if payload is not None:
            self.replies.reply(i, link, PARAM_VALUE, payload)
        elif ctx.vehicles[i].px4:
            self.replies.notice(i, SEVERITY_PARAM_UNKNOWN, f"[pm] unknown param: {name}")

    def on_set(self, i: int, link: UdpLink, fr: mw.Frame, msg) -> None:
        ctx = self.ctx
        v = ctx.vehicles[i]
        raw4, _ts, _tc, pid, ptype = PARAM_SET_RAW.unpack(fr.payload)
        name = param_name(pid)
        payload, text, changed = v.params.set(name, raw4, ptype)
        if payload is not None:
            self.replies.to_all(i, PARAM_VALUE, payload)
        if text is not None:
            self.replies.notice(i, SEVERITY_PARAM_UNKNOWN if payload is None
                               else SEVERITY_PARAM_REFUSED, text)
        if changed and ctx.log is not None:
            ctx.log.event(ctx.t, i, "param", f"{name} = {v.params[name]:g}")

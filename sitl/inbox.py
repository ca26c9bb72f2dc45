"""Input of the SITL server (a part of :class:`sitl.server.SitlServer`): every datagram is
split within the vehicle's budget (:mod:`sitl.isolation`), every frame dispatched to the
part that handles its id (``SitlServer.HANDLERS``) behind one guard.

An exception in a handler is counted (``handler_errors`` in the run summary, per kind
``MSGNAME: ExceptionType``), reported once per kind (STATUSTEXT on the link, an ``error``
log event, the traceback on stderr) and the frame is dropped — no input can end the
process.  Replies go to the address a valid frame last came from.  Only the offboard link
feeds the radio: UTM_GLOBAL_POSITION arriving on the GCS link is not relayed.
"""
from __future__ import annotations

import sys
import traceback
from typing import Callable

from pymavlink.dialects.v20 import common as mav

from sitl import mavwire as mw
from sitl.context import Context
from sitl.isolation import Budgets, Rejections
from sitl.offboard import Offboard
from sitl.relay import RadioRelay
from sitl.replies import Replies
from sitl.signing import Signing
from sitl.telemetry import statustext
from sitl.transport import UdpLink


MAX_ERROR_KINDS = 64
OUR_COMPONENTS = (0, mav.MAV_COMP_ID_AUTOPILOT1)     # 0: broadcast


Handler = Callable[[int, UdpLink, mw.Frame, object], None]


class Inbox:
    """State: frames taken in, handler failures (count, per kind), and the handler of
    each decoded message id (``SitlServer.HANDLERS``, bound by the server)."""

    __slots__ = ("ctx", "budgets", "signing", "rejections", "replies", "offboard", "relay",
                 "handlers", "frames_in", "handler_errors", "handler_error_kinds")

    def __init__(self, ctx: Context, budgets: Budgets, signing: Signing, rejections: Rejections,
                 replies: Replies, offboard: Offboard, relay: RadioRelay) -> None:
        self.ctx = ctx
        self.budgets = budgets
        self.signing = signing
        self.rejections = rejections
        self.replies = replies
        self.offboard = offboard
        self.relay = relay
        self.handlers: dict[int, Handler] = {}
        self.frames_in = 0
        self.handler_errors = 0
        self.handler_error_kinds: dict[str, int] = {}

    def datagram(self, i: int, link: UdpLink, data: bytes, addr: tuple) -> None:
        try:                                         # sitl.isolation: bounded per tick
            frames = self.budgets.split(i, data, self.signing.signers[i],
                                        lambda kind: self.rejections.reject(i, kind))
        except Exception as exc:                     # the splitter itself: count, go on
            self.fault(i, link, "datagram", exc)
            return
        for fr in frames:
            try:
                self.frame(i, link, fr, addr)
            except Exception as exc:
                name = getattr(mav.mavlink_map.get(fr.msgid), "msgname", str(fr.msgid))
                self.fault(i, link, name, exc)

    def fault(self, i: int, link: UdpLink, what: str, exc: Exception) -> None:
        """One guarded handler failed: count it, report its kind once, carry on."""
        ctx = self.ctx
        kind = f"{what}: {type(exc).__name__}"
        kinds = self.handler_error_kinds
        if kind not in kinds and len(kinds) >= MAX_ERROR_KINDS:
            kind = "other"
        self.handler_errors += 1
        kinds[kind] = kinds.get(kind, 0) + 1
        if kinds[kind] > 1:
            return
        try:                             # the report itself must not raise out of run()
            self.replies.reply(i, link, mav.MAVLINK_MSG_ID_STATUSTEXT,
                              statustext(mav.MAV_SEVERITY_ERROR, f"SITL error: {kind}"))
        except Exception:
            pass
        if ctx.log is not None:
            ctx.log.event(ctx.t, i, "error", f"handler error {kind}: {exc}")
        sys.stderr.write(f"uavtraffic sitl: vehicle {i + 1}: handler error {kind} (reported "
                         f"once, input dropped):\n{traceback.format_exc()}")
        sys.stderr.flush()

    def frame(self, i: int, link: UdpLink, fr: mw.Frame, addr: tuple) -> None:
        """One validated frame: the two hot ids without pymavlink, the rest decoded."""
        ctx = self.ctx
        self.frames_in += 1
        if ctx.log is not None:
            ctx.log.mavlink(ctx.t, i, link.name, "in", fr.raw)
        if fr.msgid == mw.MSG_SPT:
            self.offboard.on_local_setpoint(i, link, fr, addr)
            return
        if fr.msgid == mw.MSG_UTM:
            self.relay.on_utm(i, link, fr, addr)
            return
        try:
            msg = mw.decode(fr)
        except Exception:
            self.rejections.reject(i, "garbage")
            return
        if getattr(msg, "target_system", 0) not in (0, ctx.vehicles[i].sysid):
            self.rejections.reject(i, "wrong_target")
            return
        if getattr(msg, "target_component", 0) not in OUR_COMPONENTS:
            return      # for another component of this system: not ours to answer
        link.remote = addr
        handler = self.handlers.get(fr.msgid)
        if handler is not None:
            handler(i, link, fr, msg)
        self.replies.drain_vehicle(i)

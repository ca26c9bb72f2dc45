"""The SITL server's telemetry (a part of :class:`sitl.server.SitlServer`): the fleet's
payloads, computed once per tick; the streams each link sends at its rates, with
LOCAL_POSITION_NED every tick to a vehicle under control (the lockstep question); and
SET_MESSAGE_INTERVAL (:mod:`sitl.telemetry` packs the payloads)."""
from __future__ import annotations

import math
import time

from pymavlink.dialects.v20 import common as mav

from sitl.context import Context
from sitl.telemetry import DEFAULT_RATES_HZ, STREAMABLE, FleetTelemetry, period_ticks
from sitl.transport import Transport, UdpLink


LOCAL_POSITION_NED = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED


class TelemetryStreams:
    """State: the fleet's packed telemetry and the tick it was computed for."""

    __slots__ = ("ctx", "transport", "tel", "tel_k")

    def __init__(self, ctx: Context, transport: Transport) -> None:
        self.ctx = ctx
        self.transport = transport
        self.tel = FleetTelemetry(ctx.cfg.home, time.time(), ctx.airframes.homes)
        self.tel_k = -1

    def refresh(self) -> FleetTelemetry:
        """The telemetry of the current tick (computed at most once per tick)."""
        ctx = self.ctx
        if self.tel_k != ctx.k:
            self.tel.update(ctx.t_ms, ctx.airframes.p_est, ctx.airframes.v_est)
            self.tel_k = ctx.k
        return self.tel

    def payload(self, i: int, msgid: int) -> bytes:
        """Streamable ``msgid``'s payload for vehicle ``i`` now."""
        return self.refresh().payload(i, msgid, self.ctx.vehicles[i])

    def send_tick(self, force: tuple = ()) -> None:
        """Every link: the streams due at this tick (and the ids in ``force``), after the
        radio deliveries and replies waiting on it."""
        ctx = self.ctx
        tel = self.refresh()
        tr = self.transport
        tr.pending = []                # every link's .out is sent below
        k = ctx.k
        t = ctx.t
        for i, pair in enumerate(tr.links):
            v = ctx.vehicles[i]
            ctl = v.under_control(t)
            cache: dict[int, bytes] = {}
            for li, link in enumerate(pair):
                out = link.out
                for mid, per in link.rates.items():
                    if (per and (k + i) % per == 0) or (li == 0 and ctl and mid == LOCAL_POSITION_NED) \
                            or mid in force:
                        pl = cache.get(mid)
                        if pl is None:
                            pl = cache[mid] = tel.payload(i, mid, v)
                        out.append(link.tx.frame(mid, pl))
                if out or link.relay:
                    tr.send(i, link, out)
                    link.out = []

    def send_only(self, msgid: int) -> None:
        """Just ``msgid`` (e.g. HEARTBEAT) on every link now, outside the tick's streams."""
        tel = self.refresh()
        for i, pair in enumerate(self.transport.links):
            if pair:
                pl = tel.payload(i, msgid, self.ctx.vehicles[i])
                for link in pair:
                    self.transport.send(i, link, [link.tx.frame(msgid, pl)])

    def set_interval(self, link: UdpLink, mid: float, us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL on ``link``: 0 µs = default, < 0 = off."""
        if not (math.isfinite(mid) and math.isfinite(us)):
            return mav.MAV_RESULT_DENIED
        if int(mid) not in STREAMABLE:
            return mav.MAV_RESULT_UNSUPPORTED
        mid = int(mid)
        T = self.ctx.cfg.period_s
        if us == 0:
            link.rates[mid] = period_ticks(DEFAULT_RATES_HZ[mid], T)
        elif us < 0:
            link.rates[mid] = 0
        else:
            link.rates[mid] = period_ticks(1e6 / us, T)
        return mav.MAV_RESULT_ACCEPTED

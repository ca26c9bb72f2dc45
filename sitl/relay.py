"""The simulated radio inside the SITL server (a part of :class:`sitl.server.SitlServer`):
UTM_GLOBAL_POSITION frames heard on a vehicle's offboard link are sent at the tick they
arrived in (range/loss drawn by :func:`sitl.radio.receivers_of` on true positions, in
sender order) and delivered ``t_del`` later; vehicles flying a mission without a
broadcasting companion have the server broadcast for them.  Each sender's announced
targets are kept for the log."""
from __future__ import annotations

import math
from collections import deque

import numpy as np
from pymavlink.dialects.v20 import common as mav

from logs.geo import geodetic_to_ned
from sitl import flavours as fl
from sitl import mavwire as mw
from sitl import mission as ms
from sitl.context import Context
from sitl.isolation import Budgets
from sitl.radio import receivers_of
from sitl.signing import RADIO_LINK_ID, Signing
from sitl.streams import TelemetryStreams
from sitl.telemetry import utm_payload
from sitl.transport import Transport, UdpLink


UTM_COMPANION_HOLD_S = 1.0      # a companion's broadcast silences the server's for this long
UTM = mav.MAVLINK_MSG_ID_UTM_GLOBAL_POSITION


class RadioRelay:
    """State: frames heard this tick, frames in flight (due time, sender, frame,
    receivers), when each vehicle's companion last broadcast, the server's own packers,
    the targets each sender announced, and the counters."""

    __slots__ = ("ctx", "budgets", "telemetry", "transport", "rngs", "pending", "in_flight",
                 "heard_t", "utm_tx", "targets_last", "targets_next", "next_raw", "relayed",
                 "broadcast")

    def __init__(self, ctx: Context, budgets: Budgets, signing: Signing,
                 telemetry: TelemetryStreams, transport: Transport,
                 seed: np.random.SeedSequence) -> None:
        n = ctx.cfg.n
        self.ctx = ctx
        self.budgets = budgets
        self.telemetry = telemetry
        self.transport = transport
        # each sender draws its losses from a stream of its own, so who hears a frame does
        # not depend on the other senders, nor on which shard of a split world sends it
        self.rngs = [np.random.default_rng(s) for s in seed.spawn(n)]
        self.pending: list[tuple[int, bytes]] = []
        self.in_flight: deque = deque()
        self.heard_t = np.full(n, -math.inf)      # vehicle time of a companion's UTM
        self.utm_tx = [signing.frame_tx(i, RADIO_LINK_ID) for i in range(n)]
        self.targets_last = np.full((n, 3), np.nan)
        self.targets_next = np.full((n, 3), np.nan)
        self.next_raw: list = [None] * n          # last raw (lat, lon, alt) of next per vehicle
        self.relayed = 0
        self.broadcast = 0

    def on_utm(self, i: int, link: UdpLink, fr: mw.Frame, addr: tuple) -> None:
        """A companion's UTM_GLOBAL_POSITION: only the offboard link feeds the radio."""
        ctx = self.ctx
        link.remote = addr
        if link.name == "offboard" and self.budgets.radio_room(i):
            self.pending.append((i, fr.raw))
            self.heard_t[i] = ctx.t
            self._note_target(i, mw.UTM.unpack(fr.payload))

    def _note_target(self, i: int, f: tuple) -> None:
        (_t, lat, lon, alt, _rel, nlat, nlon, nalt, *_) = f
        raw = (nlat, nlon, nalt)
        if raw == self.next_raw[i]:
            return
        self.next_raw[i] = raw
        home = self.ctx.cfg.home
        nxt = geodetic_to_ned(np.array([nlat * 1e-7, nlon * 1e-7, nalt * 1e-3]), home)
        if not np.isfinite(nxt).all():
            return
        if np.isnan(self.targets_next[i]).all() or np.abs(nxt - self.targets_next[i]).max() > 1e-3:
            self.targets_last[i] = self.targets_next[i]
            self.targets_next[i] = nxt
            if np.isnan(self.targets_last[i]).all():   # before the first target: where the
                self.targets_last[i] = geodetic_to_ned(  # sender was (the fast path's rule)
                    np.array([lat * 1e-7, lon * 1e-7, alt * 1e-3]), home)

    def broadcast_autonomous(self) -> None:
        """UTM_GLOBAL_POSITION on behalf of mission vehicles without a broadcasting companion."""
        ctx = self.ctx
        t = ctx.t
        for v in ctx.vehicles:
            i = v.index
            if v.behaviour != fl.B_MISSION or t - self.heard_t[i] < UTM_COMPANION_HOLD_S:
                continue
            tel = self.telemetry.refresh()
            nxt = ms.next_target(v, ctx.airframes.p_est[i])
            raw = self.utm_tx[i].frame(UTM, utm_payload(tel, i, v, nxt))
            self.pending.append((i, raw))
            self.broadcast += 1

    def send_pending(self) -> list[tuple[int, bytes, np.ndarray]]:
        """The frames heard at this tick go on the air: who receives each is drawn now.
        Returns (sender, frame, receivers) in sender order, arrival order kept."""
        if not self.pending:
            return []
        ctx = self.ctx
        pend = sorted(self.pending, key=lambda p: p[0])   # stable: arrival order kept
        self.pending = []
        out = []
        for sender, raw in pend:
            rx = receivers_of(sender, ctx.airframes.pos, ctx.cfg.radio, self.rngs[sender])
            if rx.size:
                out.append((sender, raw, rx))
        return out

    def launch(self, sent: list[tuple[int, bytes, np.ndarray]]) -> None:
        """Frames sent at this tick (from every shard of a split world) fly t_del, in
        sender order as one process would send them."""
        due = self.ctx.t + self.ctx.cfg.radio.t_del_s
        for sender, raw, rx in sorted(sent, key=lambda e: e[0]):
            self.in_flight.append((due, sender, raw, rx))

    def deliver(self) -> None:
        """Frames due now join their receivers' offboard links (sent before telemetry)."""
        ctx = self.ctx
        q = self.in_flight
        t = ctx.t + 1e-9
        links = self.transport.links
        while q and q[0][0] <= t:
            _, sender, raw, rx = q.popleft()
            for r in rx.tolist():
                pair = links[r]
                if pair:
                    pair[0].relay.append(raw)
                    self.relayed += 1
                    if ctx.log is not None:
                        ctx.log.mavlink(ctx.t, r, "radio", "in", raw)

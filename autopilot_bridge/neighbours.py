"""The neighbour table a companion builds from relayed UTM_GLOBAL_POSITION frames, and
the link's part that fills it and broadcasts the own state (``link.neighbours``).

Newest broadcast per neighbour (by the frame's ``time`` field), in the shared NED frame
(SI), with the vehicle time it was received.  A neighbour not heard from for
``timeout_periods`` control periods is left out — the fast path's rule.  Wire units
(1e-7 deg, mm, cm/s) appear only in :class:`Neighbours`.
"""
from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge.connection import Connection
from logs.geo import EARTH_RADIUS_M
from logs.identity import uas_id_of


UTM_FLAGS_ALL = 0xFF
UTM_GROUND, UTM_AIRBORNE = mavlink.UTM_FLIGHT_STATE_GROUND, mavlink.UTM_FLIGHT_STATE_AIRBORNE


class NeighbourTable:
    """Rows (pos 3, vel 3, next target 3) per neighbour, kept as Python tuples: a frame
    costs a dict lookup and two list stores; arrays are built once per tick.  A neighbour
    is its UTM uas_id (bytes; unique past 250 vehicles), or its sysid (int) if it sent none."""

    __slots__ = ("slot", "rows", "rx_ms", "sent_us", "frames")

    def __init__(self) -> None:
        self.slot: dict[bytes | int, int] = {}
        self.rows: list[tuple] = []
        self.rx_ms: list[float] = []
        self.sent_us: list[int] = []
        self.frames = 0

    def update(self, who: bytes | int, sent_us: int, rx_ms: float, *row: float) -> None:
        """Store one broadcast of neighbour ``who`` unless an older copy of what we hold."""
        self.frames += 1
        s = self.slot.get(who)
        if s is None:
            self.slot[who] = len(self.rows)
            self.rows.append(row)
            self.rx_ms.append(rx_ms)
            self.sent_us.append(sent_us)
            return
        if sent_us and sent_us < self.sent_us[s]:
            return
        self.sent_us[s] = sent_us
        self.rows[s] = row
        self.rx_ms[s] = rx_ms

    def current(self, now_ms: float, period_ms: float, timeout_periods: int = 3
                ) -> tuple[np.ndarray, np.ndarray, int]:
        """(positions, velocities, count) of neighbours heard within the last
        ``timeout_periods`` periods (received at > now − timeout·period)."""
        lim = now_ms - timeout_periods * period_ms + 0.5
        rx = self.rx_ms
        rows = [r for r, t in zip(self.rows, rx) if t > lim]
        if not rows:
            return _EMPTY, _EMPTY, 0
        a = np.array(rows)
        return np.ascontiguousarray(a[:, 0:3]), np.ascontiguousarray(a[:, 3:6]), len(rows)

    def targets(self) -> dict[bytes | int, np.ndarray]:
        """Latest announced next target of each neighbour (by uas_id, else sysid)."""
        return {sid: np.array(self.rows[s][6:9]) for sid, s in self.slot.items()}


_EMPTY = np.zeros((0, 3))


class Neighbours(NeighbourTable):
    """The table of one link plus the conversions between the shared NED frame (SI) and
    UTM_GLOBAL_POSITION's wire units, about the link's home."""

    __slots__ = ("_link", "klat", "klon")

    def __init__(self, link: Connection) -> None:
        super().__init__()
        self._link = link
        self.klat = math.radians(1.0) * EARTH_RADIUS_M          # m per degree latitude
        self.klon = self.klat * math.cos(math.radians(link.home[0]))

    def own_id(self) -> bytes | None:
        """This link's radio identity: the uas_id it was given, else vehicle number =
        sysid's (the rule up to 250 vehicles), None before the autopilot is known."""
        ln = self._link
        if ln.uas_id is not None:
            return ln.uas_id
        return None if ln.target is None else uas_id_of(ln.target - 1)

    def on_utm(self, who: bytes | int, f: tuple) -> None:
        """Neighbour ``who``'s broadcast (fields in wire order): into the table, received
        at the link's current vehicle time plus one period."""
        (sent_us, lat, lon, alt, _rel, nlat, nlon, nalt, vx, vy, vz, _h_acc, _v_acc, _vel_acc,
         _rate, _uas_id, _state, _flags) = f
        ln = self._link
        h0, h1, h2 = ln.home
        kl, ko = self.klat, self.klon
        self.update(who, sent_us, ln.telemetry.t_ms + ln.period_ms,
                    (lat * 1e-7 - h0) * kl, (lon * 1e-7 - h1) * ko, h2 - alt * 1e-3,
                    vx * 0.01, vy * 0.01, vz * 0.01,
                    (nlat * 1e-7 - h0) * kl, (nlon * 1e-7 - h1) * ko, h2 - nalt * 1e-3)

    def broadcast(self, pos: np.ndarray | list, vel: np.ndarray | list,
                  target: np.ndarray | list, airborne: bool = True) -> None:
        """Own estimate and next target (shared NED, SI) as UTM_GLOBAL_POSITION."""
        ln = self._link
        if ln.packer is None:
            return
        h = ln.home
        tel = ln.telemetry
        t_us = (tel.unix_base_us or 0) + max(tel.t_ms, 0) * 1000
        home_alt = ln.home_amsl
        alt = h[2] - pos[2]
        kl, ko = self.klat, self.klon
        ln.send(ln.packer.message(
            mavlink.MAVLINK_MSG_ID_UTM_GLOBAL_POSITION, t_us,
            round((h[0] + pos[0] / kl) * 1e7), round((h[1] + pos[1] / ko) * 1e7),
            round(alt * 1000), round((alt - home_alt) * 1000),
            round((h[0] + target[0] / kl) * 1e7), round((h[1] + target[1] / ko) * 1e7),
            round((h[2] - target[2]) * 1000),
            _i16(vel[0] * 100), _i16(vel[1] * 100), _i16(vel[2] * 100), 0, 0, 0,
            ln.period_ms // 10, self.own_id() or b"",
            UTM_AIRBORNE if airborne else UTM_GROUND,
            UTM_FLAGS_ALL if tel.unix_base_us else UTM_FLAGS_ALL & ~1))


def _i16(x: float) -> int:
    v = round(x)
    return -32768 if v < -32768 else 32767 if v > 32767 else v

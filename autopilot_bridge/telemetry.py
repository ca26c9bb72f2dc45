"""The link's telemetry part (``link.telemetry``, MAVSDK's Telemetry plugin): the latest
autopilot state, SI, positions in the *shared* NED frame about the scenario home.

The own estimate is LOCAL_POSITION_NED shifted by the offset HOME_POSITION gives between
the vehicle's local frame and the shared one.  Each ``on_*`` takes a message's fields in
wire order (:data:`autopilot_bridge.wire.STRUCTS`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from pymavlink.dialects.v20 import common as mavlink

from logs.geo import geodetic_to_ned

SENSOR_GPS = mavlink.MAV_SYS_STATUS_SENSOR_GPS
OFFSET_SNAP_M = 0.02                            # HOME_POSITION lat/lon quantisation ~1 cm


@dataclass(slots=True)
class Telemetry:
    """Latest autopilot state (SI, shared NED frame for positions)."""

    home: tuple = (0.0, 0.0, 0.0)                          # the shared frame's origin (deg, deg, m)
    t_ms: int = -1                                         # time_boot_ms of LOCAL_POSITION_NED
    pos: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    vel: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    heartbeats: int = 0
    base_mode: int = 0
    custom_mode: int = 0
    home_lla: Optional[tuple] = None                       # deg, deg, m AMSL
    offset: Optional[tuple] = None                         # shared NED − local NED
    gps_healthy: Optional[bool] = None
    unix_base_us: Optional[int] = None                     # time_unix_usec − time_boot_ms·1000
    last_rx: float = 0.0                                   # monotonic wall time
    statustext: str = ""

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def home_amsl(self) -> float:
        """The autopilot's home altitude (m AMSL) once reported, else the shared origin's."""
        lla = self.home_lla
        return lla[2] if lla else self.home[2]

    def on_local_position(self, f: tuple) -> bool:
        """LOCAL_POSITION_NED; False (ignored) until HOME_POSITION gave the offset."""
        off = self.offset
        if off is None:
            return False
        t_ms, x, y, z, vx, vy, vz = f
        self.t_ms = t_ms
        pos, vel = self.pos, self.vel
        pos[0], pos[1], pos[2] = x + off[0], y + off[1], z + off[2]
        vel[0], vel[1], vel[2] = vx, vy, vz
        return True

    def on_heartbeat(self, f: tuple) -> None:
        custom_mode, _type, _autopilot, base_mode, _status, _version = f
        self.heartbeats += 1
        self.custom_mode, self.base_mode = custom_mode, base_mode

    def on_home_position(self, f: tuple) -> None:
        lat, lon, alt, x, y, z, *_ = f
        lla = (lat * 1e-7, lon * 1e-7, alt * 1e-3)
        self.home_lla = lla
        n, e, d = geodetic_to_ned(lla, self.home).tolist()
        off = (n - x, e - y, d - z)
        # our SITL reports local = shared frame; within wire quantisation call it 0
        self.offset = (0.0, 0.0, 0.0) if max(map(abs, off)) < OFFSET_SNAP_M else off

    def on_sys_status(self, f: tuple) -> None:
        present, _enabled, health, *_ = f
        if present & SENSOR_GPS:
            self.gps_healthy = bool(health & SENSOR_GPS)

    def on_system_time(self, f: tuple) -> None:
        unix_us, boot_ms = f
        if unix_us > 0:
            self.unix_base_us = unix_us - boot_ms * 1000

    def on_statustext(self, f: tuple) -> None:
        _severity, text = f
        self.statustext = text.rstrip(b"\0").decode("ascii", "replace")

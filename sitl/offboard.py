"""Offboard control of the simulated vehicles (a part of :class:`sitl.server.SitlServer`):
SET_POSITION_TARGET_LOCAL_NED (the hot path, unpacked without pymavlink) and
SET_POSITION_TARGET_GLOBAL_INT (converted to the local path, same rules), and which
vehicles under control have not yet answered the current tick (the lockstep clock)."""
from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mav

from logs.geo import geodetic_to_ned
from sitl import mavwire as mw
from sitl import mission_protocol as mp
from sitl.context import Context
from sitl.isolation import Rejections
from sitl.replies import Replies
from sitl.transport import UdpLink


GLOBAL_SPT = mav.MAVLink_set_position_target_global_int_message.unpacker
GLOBAL_ABS = (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT)
GLOBAL_REL = (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
              mav.MAV_FRAME_GLOBAL_TERRAIN_ALT, mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
POS_IGNORE = (mav.POSITION_TARGET_TYPEMASK_X_IGNORE | mav.POSITION_TARGET_TYPEMASK_Y_IGNORE
              | mav.POSITION_TARGET_TYPEMASK_Z_IGNORE)


def global_to_ned(home: tuple, home_ned: np.ndarray, frame: int, lat: float, lon: float,
                  alt: float) -> np.ndarray | None:
    """A global position (deg, deg, m) in ``frame`` → shared NED about ``home`` (relative
    altitudes above the vehicle's home ``home_ned``); NaN keeps a component (lat/lon both
    0 too, for missions); None if out of range or of an unsupported frame."""
    rel = frame in GLOBAL_REL
    if not rel and frame not in GLOBAL_ABS:
        return None
    out = np.full(3, np.nan)
    if math.isfinite(lat) and math.isfinite(lon):
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return None
        out[:2] = geodetic_to_ned(np.array([lat, lon, home[2]]), home)[:2]
        if (np.abs(out[:2]) > mp.MAX_ABS_ALT_M).any():
            return None         # farther than any vehicle can fly in a run
    elif math.isfinite(lat) or math.isfinite(lon):
        return None
    if math.isfinite(alt):
        if abs(alt) >= mp.MAX_ABS_ALT_M:
            return None
        amsl = home[2] - float(home_ned[2]) + alt if rel else alt
        out[2] = min(home[2] - amsl, 0.0)
    return out


class Offboard:
    """Stateless beyond the vehicles' own setpoint state (:class:`sitl.autopilot.Vehicle`)."""

    __slots__ = ("ctx", "rejections", "replies")

    def __init__(self, ctx: Context, rejections: Rejections, replies: Replies) -> None:
        self.ctx = ctx
        self.rejections = rejections
        self.replies = replies

    def on_local_setpoint(self, i: int, link: UdpLink, fr: mw.Frame, addr: tuple) -> None:
        """SET_POSITION_TARGET_LOCAL_NED, before any pymavlink decode."""
        ctx = self.ctx
        v = ctx.vehicles[i]
        (stamp, x, y, z, vx, vy, vz, ax, ay, az, yaw, yaw_rate, mask, target_system,
         target_component, frame) = f = mw.SPT.unpack(fr.payload)
        if target_system not in (0, v.sysid):
            self.rejections.reject(i, "wrong_target")
            return
        link.remote = addr
        af = ctx.airframes
        if v.setpoint(f, ctx.t, ctx.tg(), af.p_est[i], af.v_est[i]) is not None:
            self.rejections.reject(i, "bad_setpoint")
        self.replies.drain_vehicle(i)

    def on_global_setpoint(self, i: int, link: UdpLink, fr: mw.Frame, msg) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT → the local setpoint path (same rules)."""
        ctx = self.ctx
        v = ctx.vehicles[i]
        af = ctx.airframes
        (stamp, lat, lon, alt, vx, vy, vz, ax, ay, az, yaw, yr, mask, _ts, _tc,
         frame) = GLOBAL_SPT.unpack(fr.payload)
        why = None
        ned = np.zeros(3)
        if frame not in GLOBAL_ABS + GLOBAL_REL:
            why = f"unsupported frame {frame}"
        elif mask & POS_IGNORE != POS_IGNORE:      # some position component used
            got = global_to_ned(ctx.cfg.home, af.homes[i], frame, lat * 1e-7, lon * 1e-7, alt)
            if got is None or np.isnan(got).any():
                why = "global position out of range"
            else:
                ned = got
        if why is not None:
            v.reject_setpoint(why, af.p_est[i], af.v_est[i])
            self.rejections.reject(i, "bad_setpoint")
            return
        local = (stamp, *ned.tolist(), vx, vy, vz, ax, ay, az, yaw, yr, mask, 0, 0,
                 mav.MAV_FRAME_LOCAL_NED)
        if v.setpoint(local, ctx.t, ctx.tg(), af.p_est[i], af.v_est[i]) is not None:
            self.rejections.reject(i, "bad_setpoint")

    def waiting_for(self) -> list[int]:
        """Vehicles under control that have not answered the current tick."""
        ctx = self.ctx
        t_ms, t = ctx.t_ms, ctx.t
        return [v.index for v in ctx.vehicles if v.under_control(t) and v.sp_stamp_ms < t_ms]

"""Telemetry of the simulated autopilots: default stream rates and payload packing.

Rates are PX4-like defaults (Hz), applied per vehicle and link, changeable with
SET_MESSAGE_INTERVAL and quantised to the control period (telemetry is produced at
control ticks, so the highest rate is 1/T = 5 Hz by default).  Payloads are packed with
``struct`` from fleet-wide arrays computed once per tick (MAVLink units only here).
"""
from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mav

from logs.geo import ned_to_geodetic
from logs.identity import uas_id_of
from sitl import flavours as fl
from sitl import mission_protocol as mp
from sitl.mavwire import PACKERS

DEFAULT_RATES_HZ: dict[int, float] = {
    mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 5.0,
    mav.MAVLINK_MSG_ID_ATTITUDE: 5.0,
    mav.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    mav.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mav.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    mav.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
}
STREAMABLE = tuple(DEFAULT_RATES_HZ)
_VERSION = PACKERS[mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION]
_UTM = PACKERS[mav.MAVLINK_MSG_ID_UTM_GLOBAL_POSITION]
_STATUSTEXT = PACKERS[mav.MAVLINK_MSG_ID_STATUSTEXT]
_SENSORS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mav.MAV_SYS_STATUS_SENSOR_3D_MAG | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mav.MAV_SYS_STATUS_SENSOR_GPS | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mav.MAV_SYS_STATUS_SENSOR_YAW_POSITION
            | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
            | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mav.MAV_SYS_STATUS_AHRS
            | mav.MAV_SYS_STATUS_SENSOR_BATTERY | mav.MAV_SYS_STATUS_PREARM_CHECK)
# no geofence is configured: present and healthy (never breached), not enabled -- a GCS
# (MAVProxy) reads a missing health bit as a fence breach
_GEOFENCE = mav.MAV_SYS_STATUS_GEOFENCE
UTM_AIRBORNE, UTM_GROUND = mav.UTM_FLIGHT_STATE_AIRBORNE, mav.UTM_FLIGHT_STATE_GROUND
UTM_FLAGS = 0xFF
_LANDED = {fl.B_GROUND: mav.MAV_LANDED_STATE_ON_GROUND, fl.B_TAKEOFF: mav.MAV_LANDED_STATE_TAKEOFF,
           fl.B_LAND: mav.MAV_LANDED_STATE_LANDING}


def period_ticks(rate_hz: float, period_s: float) -> int:
    """Ticks between two sends at ``rate_hz`` (0 = off)."""
    if rate_hz <= 0:
        return 0
    return max(1, int(round(1.0 / (rate_hz * period_s))))


def base_mode(v) -> int:
    """HEARTBEAT base_mode flags of vehicle ``v``."""
    m = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mav.MAV_MODE_FLAG_STABILIZE_ENABLED
    if v.armed:
        m |= mav.MAV_MODE_FLAG_SAFETY_ARMED
    if v.px4:
        if v.mode[0] == fl.PX4_MAIN_AUTO:
            m |= mav.MAV_MODE_FLAG_AUTO_ENABLED | mav.MAV_MODE_FLAG_GUIDED_ENABLED
        elif v.mode[0] == fl.PX4_MAIN_OFFBOARD:
            m |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
    elif v.mode in (fl.AP_GUIDED, fl.AP_AUTO, fl.AP_RTL, fl.AP_LAND, fl.AP_LOITER):
        m |= mav.MAV_MODE_FLAG_GUIDED_ENABLED
    return m


class FleetTelemetry:
    """Per-tick packed payloads ``payload(i, msgid)`` for every vehicle; the wire-unit
    lists are those of the last :meth:`update`."""

    __slots__ = ("home", "epoch_unix_s", "_P", "homes", "home_lla", "_home_d", "t_ms", "lat",
                 "lon", "alt_mm", "rel_mm", "vcm", "gs_cm", "cog_cd", "pos", "vel")

    def __init__(self, home: tuple[float, float, float], epoch_unix_s: float,
                 homes_ned: np.ndarray) -> None:
        self.t_ms = 0
        self.lat = self.lon = self.alt_mm = self.rel_mm = self.gs_cm = self.cog_cd = []
        self.vcm = self.pos = self.vel = []
        self.home = home
        self.epoch_unix_s = epoch_unix_s
        self._P = {k: PACKERS[k] for k in STREAMABLE}
        self.homes = homes_ned      # fixed for the run: converted once
        hl = ned_to_geodetic(homes_ned, home)
        self.home_lla = np.column_stack([np.round(hl[:, 0] * 1e7), np.round(hl[:, 1] * 1e7),
                                         np.round(hl[:, 2] * 1e3)]).astype(np.int64).tolist()
        self._home_d = homes_ned[:, 2]

    def update(self, t_ms: int, p_est: np.ndarray, v_est: np.ndarray) -> None:
        """Fleet-wide conversions to wire units, once per tick."""
        self.t_ms = int(t_ms)
        lla = ned_to_geodetic(p_est, self.home)
        self.lat = np.round(lla[:, 0] * 1e7).astype(np.int64).tolist()
        self.lon = np.round(lla[:, 1] * 1e7).astype(np.int64).tolist()
        self.alt_mm = np.round(lla[:, 2] * 1e3).astype(np.int64).tolist()
        self.rel_mm = np.round((self._home_d - p_est[:, 2]) * 1e3).astype(np.int64).tolist()
        vcm = np.clip(np.round(v_est * 100.0), -32767, 32767).astype(np.int64)
        self.vcm = vcm.tolist()
        gs = np.hypot(v_est[:, 0], v_est[:, 1])
        self.gs_cm = np.minimum(np.round(gs * 100), 65534).astype(np.int64).tolist()
        cog = np.degrees(np.arctan2(v_est[:, 1], v_est[:, 0])) % 360.0
        self.cog_cd = np.where(gs > 0.2, np.round(cog * 100) % 36000, 65535).astype(np.int64).tolist()
        self.pos = p_est.tolist()
        self.vel = v_est.tolist()

    def payload(self, i: int, msgid: int, v) -> bytes:
        """The packed payload of streamable message ``msgid`` for vehicle ``i`` (state ``v``)."""
        P = self._P[msgid]
        t = self.t_ms
        if msgid == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            x, y, z = self.pos[i]
            vx, vy, vz = self.vel[i]
            return P.pack(t, x, y, z, vx, vy, vz)
        if msgid == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            hdg = int(round(math.degrees(v.yaw_rad) * 100)) % 36000
            return P.pack(t, self.lat[i], self.lon[i], self.alt_mm[i], self.rel_mm[i],
                          *self.vcm[i], hdg)
        if msgid == mav.MAVLINK_MSG_ID_ATTITUDE:
            return P.pack(t, 0.0, 0.0, v.yaw_rad, 0.0, 0.0, 0.0)
        if msgid == mav.MAVLINK_MSG_ID_HEARTBEAT:
            state = (mav.MAV_STATE_ACTIVE if v.armed else
                     mav.MAV_STATE_EMERGENCY if v.behaviour == fl.B_FALL else mav.MAV_STATE_STANDBY)
            return P.pack(v.custom_mode(), mav.MAV_TYPE_QUADROTOR, v.flavour.autopilot,
                          base_mode(v), state, 3)
        if msgid == mav.MAVLINK_MSG_ID_SYS_STATUS:
            return P.pack(_SENSORS | _GEOFENCE, _SENSORS, _SENSORS | _GEOFENCE, 100, 16200, -1,
                          0, 0, 0, 0, 0, 0, 100, 0, 0, 0)
        if msgid == mav.MAVLINK_MSG_ID_MISSION_CURRENT:
            return mp.current_payload(v.mission, v.in_mission_mode())
        if msgid == mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            ls = _LANDED.get(v.behaviour, mav.MAV_LANDED_STATE_IN_AIR)
            return P.pack(mav.MAV_VTOL_STATE_UNDEFINED, ls)
        if msgid == mav.MAVLINK_MSG_ID_GPS_RAW_INT:
            return P.pack(t * 1000, self.lat[i], self.lon[i], self.alt_mm[i], 70, 100,
                          self.gs_cm[i], self.cog_cd[i], 3, 12, 0, 700, 1000, 100, 0, 0)
        if msgid == mav.MAVLINK_MSG_ID_HOME_POSITION:
            la, lo, al = self.home_lla[i]
            hx, hy, hz = (float(c) for c in self.homes[i])
            return P.pack(la, lo, al, hx, hy, hz, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, t * 1000)
        if msgid == mav.MAVLINK_MSG_ID_SYSTEM_TIME:
            return P.pack(int(self.epoch_unix_s * 1e6) + t * 1000, t)
        raise KeyError(msgid)


def autopilot_version(v) -> bytes:
    """AUTOPILOT_VERSION payload."""
    f = v.flavour
    uid = 0x5549_5400_0000_0000 | (v.index + 1)      # unique past 250 vehicles
    return _VERSION.pack(f.capabilities, uid, f.sw_version, 0, 0, 0, 0x26AC, 0x0011,
                         *([0] * 8), *([0] * 8), *([0] * 8), *([0] * 18))


def utm_payload(tel: FleetTelemetry, i: int, v, next_ned_m: np.ndarray) -> bytes:
    """UTM_GLOBAL_POSITION of vehicle ``i`` (own estimate, next = ``next_ned_m``), as a
    companion would broadcast it; ``tel`` must be updated for the current tick."""
    nl = ned_to_geodetic(np.asarray(next_ned_m, dtype=float).reshape(1, 3), tel.home)[0]
    vx, vy, vz = tel.vcm[i]
    t_us = int(tel.epoch_unix_s * 1e6) + tel.t_ms * 1000
    state = UTM_AIRBORNE if v.flying() else UTM_GROUND
    return _UTM.pack(t_us, tel.lat[i], tel.lon[i], tel.alt_mm[i], tel.rel_mm[i],
                     int(round(nl[0] * 1e7)), int(round(nl[1] * 1e7)),
                     int(round(nl[2] * 1e3)), vx, vy, vz, 0, 0, 0, 20,
                     *uas_id_of(v.index), state, UTM_FLAGS)


def statustext(severity: int, text: str) -> bytes:
    return _STATUSTEXT.pack(severity, text.encode()[:50], 0, 0)

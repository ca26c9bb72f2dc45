"""What the SITL's GCS link gives a ground station, rebuilt from a run log for replay.

A `run` log records the offboard link, on which the companions switch GLOBAL_POSITION_INT,
GPS_RAW_INT and ATTITUDE off, so a ground station (QGroundControl places vehicles by
GLOBAL_POSITION_INT) would see a frozen fleet.  :func:`gcs_augment` merges, per vehicle,
the recorded frames with the GCS stream the SITL would have sent:

* a message the recorded link carries at (at least half) the GCS rate is replayed as
  recorded;
* otherwise it is packed by the SITL's own telemetry code (:class:`FleetTelemetry`, the
  same geodesy) from the recorded fleet state (true position and velocity, interpolated),
  at the GCS link's rate on the SITL's telemetry tick, and any stray recorded copies are
  left out (they would go back in time).

Every replayed frame gets a fresh per-vehicle sequence number (CRC recomputed), so a ground
station counts no packet loss where recorded and rebuilt frames meet; signed frames are
sent as recorded.
"""
from __future__ import annotations

import heapq
import json
import math
from typing import TYPE_CHECKING, Iterator

import numpy as np
from pymavlink.dialects.v20 import common as mav

from logs.geo import DEFAULT_HOME
from logs.identity import sysid_of as wire_sysid
from logs.mavframe import CRC, CRC_EXTRA, IFLAG_SIGNED, PACKERS, STX2, FrameTx, crc16
from logs.reader import read_run
from logs.tlog import iter_frames
from sitl import flavours as fl
from sitl.telemetry import DEFAULT_RATES_HZ, FleetTelemetry, period_ticks

if TYPE_CHECKING:                   # the log reader loads only when a replay runs
    from logs.reader import RunLog

VFR_HUD = mav.MAVLINK_MSG_ID_VFR_HUD
TICK_S = 0.2                       # the SITL's telemetry tick (1/T at the default T)
VFR_HUD_HZ = 4.0                   # PX4's rate on a normal (GCS) link; the SITL streams no VFR_HUD
NAMES = {mav.MAVLINK_MSG_ID_HEARTBEAT: "HEARTBEAT", mav.MAVLINK_MSG_ID_SYS_STATUS: "SYS_STATUS",
         mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT",
         mav.MAVLINK_MSG_ID_GPS_RAW_INT: "GPS_RAW_INT", mav.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
         mav.MAVLINK_MSG_ID_VFR_HUD: "VFR_HUD"}
GCS_RATES_HZ: dict[int, float] = {m: DEFAULT_RATES_HZ.get(m, VFR_HUD_HZ) for m in NAMES}
_PX4_MODE = {fl.B_GROUND: (fl.PX4_MAIN_AUTO, fl.PX4_SUB_LOITER),
             fl.B_TAKEOFF: (fl.PX4_MAIN_AUTO, fl.PX4_SUB_TAKEOFF),
             fl.B_HOLD: (fl.PX4_MAIN_AUTO, fl.PX4_SUB_LOITER),
             fl.B_CONTROL: (fl.PX4_MAIN_OFFBOARD, 0), fl.B_LAND: (fl.PX4_MAIN_AUTO, fl.PX4_SUB_LAND),
             fl.B_RTL: (fl.PX4_MAIN_AUTO, fl.PX4_SUB_RTL),
             fl.B_MISSION: (fl.PX4_MAIN_AUTO, fl.PX4_SUB_MISSION),
             fl.B_FALL: (fl.PX4_MAIN_AUTO, fl.PX4_SUB_LOITER)}
_AP_MODE = {fl.B_GROUND: fl.AP_LOITER, fl.B_TAKEOFF: fl.AP_GUIDED, fl.B_HOLD: fl.AP_LOITER,
            fl.B_CONTROL: fl.AP_GUIDED, fl.B_LAND: fl.AP_LAND, fl.B_RTL: fl.AP_RTL,
            fl.B_MISSION: fl.AP_AUTO, fl.B_FALL: fl.AP_LOITER}


def stream_help() -> str:
    """The GCS stream as sent (rates on the SITL's telemetry tick), for ``replay --help``."""
    return ", ".join(f"{NAMES[m]} {1.0 / (period_ticks(r, TICK_S) * TICK_S):g} Hz"
                     for m, r in GCS_RATES_HZ.items())


class ReplayedVehicle:
    """The few autopilot attributes the SITL's packers read, from the recorded behaviour."""

    __slots__ = ("flavour", "behaviour", "yaw_rad", "armed", "mode")

    def __init__(self, flavour: fl.Flavour) -> None:
        self.flavour, self.behaviour, self.yaw_rad, self.armed = flavour, fl.B_GROUND, 0.0, False
        self.mode: object = None

    @property
    def px4(self) -> bool:
        return self.flavour.is_px4

    def set_behaviour(self, b: int) -> None:
        self.behaviour = b
        self.armed = b not in (fl.B_GROUND, fl.B_FALL)
        self.mode = (_PX4_MODE if self.px4 else _AP_MODE).get(b, _PX4_MODE[fl.B_HOLD] if self.px4
                                                              else fl.AP_LOITER)

    def custom_mode(self) -> int:
        return fl.px4_custom_mode(*self.mode) if self.px4 else int(self.mode)


def _msgid(frame: bytes) -> int:
    if frame[0] == STX2 and len(frame) >= 10:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    return frame[5] if len(frame) >= 6 else -1


def recorded_rates(path: str, sysid_of: dict[int, int], span_s: float) -> dict[tuple[int, int], float]:
    """(sysid, msgid) → mean recorded rate (Hz) of the GCS-stream messages."""

    counts: dict[tuple[int, int], int] = {}
    if sysid_of:
        for _, ch, f in iter_frames(path, set(sysid_of)):
            m = _msgid(f)
            if m in GCS_RATES_HZ:
                key = (sysid_of[ch], m)
                counts[key] = counts.get(key, 0) + 1
    return {k: c / max(span_s, 1e-9) for k, c in counts.items()}


def vfr_hud_payload(tel: FleetTelemetry, i: int, v: ReplayedVehicle) -> bytes:
    """VFR_HUD of vehicle ``i`` (no wind in the model: airspeed = ground speed)."""
    vx, vy, vz = tel.vel[i]
    gs = math.hypot(vx, vy)
    hdg = int(round(math.degrees(v.yaw_rad))) % 360
    return PACKERS[VFR_HUD].pack(math.sqrt(gs * gs + vz * vz), gs, tel.alt_mm[i] / 1000.0, -vz,
                                 hdg, 50 if v.armed else 0)


def _interp(t: np.ndarray, times: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``a`` (T, N, 3) linearly interpolated to ``t`` (K,) → (K, N, 3)."""
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 1)
    k1 = np.minimum(k + 1, len(times) - 1)
    dt = times[k1] - times[k]
    w = np.where(dt > 0, (t - times[k]) / np.where(dt > 0, dt, 1.0), 0.0)[:, None, None]
    return a[k] * (1 - w) + a[k1] * w


def synthesised(log: "RunLog", sysids: list[int], msgids: dict[int, set[int]],
                start_ns: int) -> Iterator[tuple[int, int, bytes]]:
    """(log_time_ns, sysid, frame) of the rebuilt messages ``msgids[sysid]``, at the GCS
    rates on the SITL's telemetry tick, over the recorded fleet state."""
    home = tuple(json.loads(log.metadata.get("home", "null")) or log.config.get("home")
                 or DEFAULT_HOME)
    flavour = fl.FLAVOURS.get(str(log.config.get("flavour", "px4")), fl.PX4)
    homes = log.pos_ned_m[0].copy()
    homes[:, 2] = 0.0                           # the ground below the first recorded position
    tel = FleetTelemetry(home, 0.0, homes)
    per = {m: period_ticks(r, TICK_S) for m, r in GCS_RATES_HZ.items()}
    times = log.times_s
    k0, k1 = int(math.ceil(times[0] / TICK_S - 1e-9)), int(math.floor(times[-1] / TICK_S + 1e-9))
    ticks = np.arange(k0, k1 + 1)
    grid = ticks * TICK_S
    pos, vel = _interp(grid, times, log.pos_ned_m), _interp(grid, times, log.vel_ned_m_s)
    mode_k = np.clip(np.searchsorted(times, grid + 1e-9, side="right") - 1, 0, len(times) - 1)
    modes = log.mode
    if log.metadata.get("source") == "sim":     # the fast path flies offboard throughout
        modes = np.full_like(modes, fl.B_CONTROL)
    veh = {s: ReplayedVehicle(flavour) for s in sysids}
    tx = {s: FrameTx(wire_sysid(s - 1), 1) for s in sysids}
    for j, k in enumerate(ticks.tolist()):
        due = [(s, m) for s in sysids for m in sorted(msgids[s]) if (k + s - 1) % per[m] == 0]
        if not due:
            continue
        tel.update(int(round(grid[j] * 1000)), pos[j], vel[j])
        ns = start_ns + int(round(grid[j] * 1e9))
        for s, m in due:
            v, i = veh[s], s - 1
            v.set_behaviour(int(modes[mode_k[j], i]))
            vx, vy = tel.vel[i][0], tel.vel[i][1]
            if vx * vx + vy * vy > 0.09:       # heading of motion; kept while hovering
                v.yaw_rad = math.atan2(vy, vx)
            pl = vfr_hud_payload(tel, i, v) if m == VFR_HUD else tel.payload(i, m, v)
            yield ns, s, tx[s].frame(m, pl)


def resequenced(frames: Iterator[tuple[int, int, bytes]]) -> Iterator[tuple[int, int, bytes]]:
    """Fresh per-sysid sequence numbers for unsigned MAVLink 2 frames (CRC recomputed)."""
    seq: dict[int, int] = {}
    for t, s, f in frames:
        if f[0] == STX2 and len(f) >= 12 and not f[2] & IFLAG_SIGNED:
            m = _msgid(f)
            extra = CRC_EXTRA.get(m)
            if extra is not None:
                n = seq.get(s, 0)
                seq[s] = (n + 1) & 0xFF
                b = bytearray(f)
                b[4] = n
                end = 10 + b[1]
                b[end:end + 2] = CRC.pack(crc16(bytes(b[1:end]), extra))
                f = bytes(b)
        yield t, s, f


def gcs_augment(vehicles: list[int] | None = None, rebuilt_count: dict[str, int] | None = None):
    """An ``augment`` for :func:`logs.replay.replay`: the recorded frames plus what the
    GCS link would carry and they lack (see the module docstring).  ``rebuilt_count``, if
    given, is filled with the number of rebuilt frames per message name as they are sent."""

    def counted(frames):
        for item in frames:
            if rebuilt_count is not None:
                name = NAMES[_msgid(item[2])]
                rebuilt_count[name] = rebuilt_count.get(name, 0) + 1
            yield item

    def augment(path: str, recorded, sysid_of: dict[int, int]):

        log = read_run(path)
        n = log.n_vehicles
        if vehicles is not None and any(v > n for v in vehicles):
            bad = ", ".join(str(v) for v in vehicles if v > n)
            raise ValueError(f"{path}: no vehicle {bad} (the log has sysids 1 … {n})")
        sysids = sorted(vehicles) if vehicles is not None else list(range(1, n + 1))
        start_ns = int(log.metadata.get("start_epoch_ns", 0))
        rates = recorded_rates(path, sysid_of, float(log.times_s[-1] - log.times_s[0]))
        rebuilt = {s: {m for m, r in GCS_RATES_HZ.items() if rates.get((s, m), 0.0) < 0.5 * r}
                   for s in sysids}
        kept = ((t, s, f) for t, s, f in recorded
                if s in rebuilt and _msgid(f) not in rebuilt[s])
        merged = heapq.merge(kept, counted(synthesised(log, sysids, rebuilt, start_ns)),
                             key=lambda x: x[0])
        return set(sysids), resequenced(merged)

    return augment

"""One MCAP file per run: compact fleet state, targets, events, Foxglove channels, raw MAVLink.

Layout (README, "Run logs"): ``/uavtraffic/fleet_state`` and ``/uavtraffic/targets`` hold one
message per sample with all vehicles as little-endian arrays behind a 24-byte header (message
encoding ``uavtraffic.raw``); ``/uavtraffic/events`` JSON; ``/tf`` (foxglove.FrameTransforms),
``/scene/vehicles`` and ``/scene/targets`` (foxglove.SceneUpdate), ``/map/v{sysid}``
(foxglove.LocationFix), ``/log`` (foxglove.Log); ``/mavlink/v{sysid}/{link}/{in|out}`` raw
frames (message encoding ``mavlink``).  Chunked, zstd, flushed at least every
``flush_interval_s`` of wall time so a killed run leaves a readable prefix; the compact
channels (fleet state, targets, events, metrics) in chunks of their own (:mod:`logs.chunks`).
"""
from __future__ import annotations

import colorsys
import json
import math
import struct
import sys
import time
from importlib import metadata as _md
from typing import Any, BinaryIO

import numpy as np
from foxglove_schemas_protobuf.ArrowPrimitive_pb2 import ArrowPrimitive
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LocationFix_pb2 import LocationFix
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp
from mcap_protobuf.schema import build_file_descriptor_set

from logs.chunks import BULK, COMPACT, GroupedWriter
from logs.foxwire import FoxWire
from logs.geo import DEFAULT_HOME, ned_to_geodetic
from logs.identity import sysid_of
from logs.live import LiveServer, SchemaSpec, live_every

FORMAT_VERSION = 1
STATE_TOPIC = "/uavtraffic/fleet_state"
TARGETS_TOPIC = "/uavtraffic/targets"
EVENTS_TOPIC = "/uavtraffic/events"
METRICS_TOPIC = "/uavtraffic/metrics"
RAW_ENCODING = "uavtraffic.raw"
MAVLINK_ENCODING = "mavlink"
RUN_METADATA = "uavtraffic.run"
SUMMARY_METADATA = "uavtraffic.summary"
STATE_MAGIC = b"UTFS"
TARGETS_MAGIC = b"UTTG"
# magic 4s | version u16 | itemsize u16 (4 or 8) | n u32 | reserved u32 | t_s f64
HEADER = struct.Struct("<4sHHIId")
LINKS = ("offboard", "gcs", "radio")
DIRECTIONS = ("in", "out")
_VERSIONED = ("uavtraffic", "numpy", "pymavlink", "mcap", "mcap-protobuf-support",
              "foxglove-schemas-protobuf", "protobuf", "zstandard", "numba", "scipy")

STATE_LAYOUT = """uavtraffic fleet state, one message per sample, little-endian, no padding:
header: magic 'UTFS' (4 bytes), version u16, itemsize u16 (4=float32, 8=float64), n u32,
reserved u32, t_s f64 (vehicle/simulation time, s);
pos_ned_m [n][3] float<itemsize>; vel_ned_m_s [n][3] float<itemsize>; mode [n] uint8."""
TARGETS_LAYOUT = """uavtraffic targets, one message per change, little-endian, no padding:
header: magic 'UTTG', version u16, itemsize u16, n u32, reserved u32, t_s f64;
last_ned_m [n][3] float<itemsize>; next_ned_m [n][3] float<itemsize>. Forward-fill."""
EVENTS_SCHEMA = json.dumps({"type": "object", "properties": {
    "t_s": {"type": "number"}, "vehicle": {"type": "integer"},
    "kind": {"type": "string"}, "text": {"type": "string"}}})
METRICS_SCHEMA = json.dumps({"type": "object", "title": "uavtraffic.FleetMetrics", "properties": {
    "t_s": {"type": "number"},
    "psi": {"type": "number", "description": "close-pair fraction (collision risk)"},
    "v_eff_m_s": {"type": "number", "description": "mean effective velocity"},
    "min_separation_m": {"type": ["number", "null"],
                         "description": "closest pair; null when no pair is within 12 m"}}})
# bulk chunks (Foxglove, MAVLink) grow with the fleet: their message indexes cost 16 B per
# message plus 15 B per channel and chunk, and a 1000-vehicle fleet has 4000 bulk channels
BULK_CHUNK_BYTES_PER_VEHICLE = 16 << 10
_LEVELS = {"collision": Log.WARNING, "rejected": Log.WARNING, "failsafe": Log.ERROR,
           "error": Log.ERROR}


def package_versions() -> dict[str, str]:
    """Installed versions of the packages a run depends on (plus Python)."""
    out = {"python": sys.version.split()[0]}
    for name in _VERSIONED:
        try:
            out[name] = _md.version(name)
        except _md.PackageNotFoundError:
            pass
    return out


def _stamp(ns: int) -> Timestamp:
    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


def heading_quaternions(vel_enu: np.ndarray) -> np.ndarray:
    """(N,3) velocities → (N,4) [x,y,z,w] rotating +x onto each velocity direction."""
    yaw = np.arctan2(vel_enu[:, 1], vel_enu[:, 0])
    pitch = -np.arctan2(vel_enu[:, 2], np.hypot(vel_enu[:, 0], vel_enu[:, 1]))
    cy, sy, cp, sp = np.cos(yaw / 2), np.sin(yaw / 2), np.cos(pitch / 2), np.sin(pitch / 2)
    return np.stack([-sy * sp, cy * sp, sy * cp, cy * cp], axis=-1)


def _ned_to_enu(a: np.ndarray) -> np.ndarray:
    return np.stack([a[:, 1], a[:, 0], -a[:, 2]], axis=-1)


def _color(i: int, n: int) -> Color:
    r, g, b = colorsys.hsv_to_rgb(i / max(n, 1), 0.8, 0.95)
    return Color(r=r, g=g, b=b, a=1.0)


class RunLogWriter:
    """Write one run's MCAP log.  Times ``t_s`` are simulation/vehicle seconds; log_time =
    ``start_epoch_ns`` + t_s, clamped so it never decreases."""

    def __init__(self, path: str, config: dict, n_vehicles: int, source: str,
                 state_rate_hz: float = 10.0, *, scene_rate_hz: float = 5.0,
                 map_rate_hz: float = 1.0, float_bytes: int = 8,
                 flush_interval_s: float = 0.9, chunk_size: int = 1 << 20,
                 bulk_chunk_size: int | None = None,
                 start_epoch_ns: int | None = None, mode_names: dict[int, str] | None = None,
                 foxglove: bool = True, live: LiveServer | None = None) -> None:
        if source not in ("sim", "sitl", "run"):
            raise ValueError(f"source must be 'sim', 'sitl' or 'run', got {source!r}")
        if float_bytes not in (4, 8):
            raise ValueError("float_bytes must be 4 or 8")
        if n_vehicles < 1:
            raise ValueError("n_vehicles must be >= 1")
        self.path = None if path is None else str(path)
        self._live = live
        self._live_of: dict[int, list[int]] = {}  # MCAP id → [live handle, every, count]
        self._schemas: dict[int, SchemaSpec] = {}
        self.n = int(n_vehicles)
        self.config = dict(config)
        self._dtype = np.dtype(f"<f{float_bytes}")
        self._itemsize = float_bytes
        self._scene_dt = 1.0 / scene_rate_hz if scene_rate_hz > 0 else math.inf
        self._map_dt = 1.0 / map_rate_hz if map_rate_hz > 0 else math.inf
        self._flush_interval = flush_interval_s
        self._start_ns = int(time.time_ns() if start_epoch_ns is None else start_epoch_ns)
        home = self.config.get("home") or DEFAULT_HOME
        self._home = (float(home[0]), float(home[1]), float(home[2]))
        self._r_marker = float(self.config.get("r_coll_m", 3.0))
        self._v_marker = float(self.config.get("v0_m_s", 4.0))
        self._foxglove = foxglove
        self._wire = FoxWire(self.n)
        self._colors = [_color(i, self.n) for i in range(self.n)]
        self._tgt_scene_dt = max(self._scene_dt, 1.0)
        self._file: BinaryIO = _Discard() if path is None else open(self.path, "wb")
        self._w = GroupedWriter(self._file, chunk_size, bulk_chunk_size or
                                max(chunk_size, BULK_CHUNK_BYTES_PER_VEHICLE * self.n))
        self._group_of: dict[int, int] = {}     # MCAP channel id → COMPACT or BULK
        self._w.start(profile="", library="uavtraffic.logs")
        self._last_ns = self._start_ns
        self._last_flush = time.monotonic()
        self._pending: dict[int, bytearray] = {}   # mavlink channel → frames at _last_ns
        self._mav_t: float | None = None            # t_s of the last mavlink() call
        self._mav_channels: dict[tuple[int, str, str], int] = {}
        self._last_targets: bytes | None = None
        self._scene_targets: tuple[np.ndarray, np.ndarray] | None = None
        self._scene_targets_dirty = False
        self._t_scene = self._t_map = self._t_tgt_scene = self._t_vehicles = -math.inf
        self._t_metrics = -math.inf
        self._t_end = 0.0
        self.counts = {"state": 0, "targets": 0, "events": 0, "mavlink": 0}
        self._closed = False
        self._register(source, state_rate_hz, scene_rate_hz, map_rate_hz, mode_names)
        if foxglove:
            _warm_metrics()            # load the numba kernels now, not at the first sample

    # ---------------------------------------------------------------- setup
    def _register(self, source: str, state_rate_hz: float, scene_rate_hz: float,
                  map_rate_hz: float, mode_names: dict[int, str] | None) -> None:
        w = self._w
        w.use(COMPACT)
        s_state = self._schema("uavtraffic.FleetState", "uavtraffic.layout", STATE_LAYOUT.encode())
        s_tgt = self._schema("uavtraffic.Targets", "uavtraffic.layout", TARGETS_LAYOUT.encode())
        s_ev = self._schema("uavtraffic.Event", "jsonschema", EVENTS_SCHEMA.encode())
        meta = {"n": str(self.n), "itemsize": str(self._itemsize)}
        self._ch_state = self._channel(STATE_TOPIC, RAW_ENCODING, s_state,
                                       dict(meta, rate_hz=str(state_rate_hz)))
        self._ch_tgt = self._channel(TARGETS_TOPIC, RAW_ENCODING, s_tgt, meta)
        self._ch_ev = self._channel(EVENTS_TOPIC, "json", s_ev)
        if self._foxglove:
            s_fm = self._schema("uavtraffic.FleetMetrics", "jsonschema", METRICS_SCHEMA.encode())
            self._ch_fm = self._channel(METRICS_TOPIC, "json", s_fm)
            w.use(BULK)
            ids = {cls: self._schema(cls.DESCRIPTOR.full_name, "protobuf",
                                     build_file_descriptor_set(cls).SerializeToString())
                   for cls in (FrameTransforms, SceneUpdate, LocationFix, Log)}
            self._ch_tf = self._channel("/tf", "protobuf", ids[FrameTransforms])
            self._ch_veh = self._channel("/scene/vehicles", "protobuf", ids[SceneUpdate])
            self._ch_tsc = self._channel("/scene/targets", "protobuf", ids[SceneUpdate])
            self._ch_log = self._channel("/log", "protobuf", ids[Log])
            self._ch_map = [self._channel(f"/map/v{i + 1}", "protobuf", ids[LocationFix],
                                          {"vehicle": str(i), "sysid": str(sysid_of(i))})
                            for i in range(self.n)]
        run = {"format_version": str(FORMAT_VERSION), "source": source,
               "n_vehicles": str(self.n), "state_rate_hz": str(state_rate_hz),
               "scene_rate_hz": str(scene_rate_hz), "map_rate_hz": str(map_rate_hz),
               "start_epoch_ns": str(self._start_ns), "seed": str(self.config.get("seed")),
               "home": json.dumps(list(self._home)),
               "config": json.dumps(self.config, default=_jsonable, sort_keys=True),
               "versions": json.dumps(package_versions(), sort_keys=True),
               "channels": json.dumps({STATE_TOPIC: self._ch_state,
                                       TARGETS_TOPIC: self._ch_tgt, EVENTS_TOPIC: self._ch_ev}),
               "mode_names": json.dumps({str(k): v for k, v in (mode_names or {}).items()})}
        w.add_metadata(RUN_METADATA, run)
        w.flush()
        self._file.flush()

    def _schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = self._w.register_schema(name, encoding, data)
        self._schemas[sid] = SchemaSpec(name, encoding, data)
        return sid

    def _channel(self, topic: str, encoding: str, schema_id: int,
                 metadata: dict[str, str] | None = None) -> int:
        """Register a channel in the file and, when serving live, on the live server: one
        channel table for both."""
        ch = self._w.register_channel(topic, encoding, schema_id, metadata or {})
        self._group_of[ch] = self._w.group
        every = None if self._live is None else live_every(topic, encoding, self.n)
        if every is not None:
            self._live_of[ch] = [self._live.add_channel(topic, encoding,
                                                        self._schemas.get(schema_id), metadata),
                                 every, 0]
        return ch

    def _add(self, ch: int, ns: int, data: bytes) -> None:
        self._w.use(self._group_of[ch])
        self._w.add_message(ch, ns, data, ns)
        if self._live is not None:
            live = self._live_of.get(ch)
            if live is not None:
                if live[2] % live[1] == 0:
                    self._live.publish(live[0], ns, data)
                live[2] += 1

    # ---------------------------------------------------------------- time
    def _time(self, t_s: float) -> int:
        """Clamped log_time for t_s; emits pending MAVLink frames when time advances."""
        ns = self._start_ns + int(round(float(t_s) * 1e9))
        if ns < self._last_ns:
            ns = self._last_ns
        if ns > self._last_ns:
            self._emit_pending()
            self._last_ns = ns
        self._t_end = max(self._t_end, float(t_s))
        return ns

    def _emit_pending(self) -> None:
        if self._pending:
            for ch, buf in self._pending.items():
                self._add(ch, self._last_ns, bytes(buf))
            self._pending.clear()

    def _maybe_flush(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= self._flush_interval:
            self.flush()

    def flush(self) -> None:
        """Finish the current chunk and push it to the OS (survives SIGKILL)."""
        self._emit_pending()
        self._w.flush()
        self._last_flush = time.monotonic()

    def _arr(self, a: Any, name: str) -> np.ndarray:
        arr = np.asarray(a, dtype=self._dtype)
        if arr.shape != (self.n, 3):
            raise ValueError(f"{name} must be shaped ({self.n}, 3), got {arr.shape}")
        return arr

    # ---------------------------------------------------------------- records
    def state(self, t_s: float, pos_ned_m: Any, vel_ned_m_s: Any, mode: Any) -> None:
        """One fleet-state sample (all vehicles)."""
        pos = self._arr(pos_ned_m, "pos_ned_m")
        vel = self._arr(vel_ned_m_s, "vel_ned_m_s")
        modes = np.asarray(mode, dtype=np.uint8).reshape(self.n)
        ns = self._time(t_s)
        head = HEADER.pack(STATE_MAGIC, FORMAT_VERSION, self._itemsize, self.n, 0, float(t_s))
        self._add(self._ch_state, ns, head + pos.tobytes() + vel.tobytes() + modes.tobytes())
        self.counts["state"] += 1
        if self._foxglove:
            t = float(t_s)
            if t - self._t_scene >= self._scene_dt - 1e-9:
                self._t_scene = t
                self._write_tf(ns, np.asarray(pos_ned_m, float), np.asarray(vel_ned_m_s, float))
            if t - self._t_vehicles >= 10.0:
                self._t_vehicles = t
                self._write_vehicle_markers(ns)
            if t - self._t_map >= self._map_dt - 1e-9:
                self._t_map = t
                self._write_map(ns, np.asarray(pos_ned_m, float), np.asarray(vel_ned_m_s, float))
            if t - self._t_metrics >= 1.0 - 1e-9:
                self._t_metrics = t
                self._write_metrics(ns, t, pos, vel)
        self._maybe_flush()

    def targets(self, t_s: float, last_ned_m: Any, next_ned_m: Any) -> None:
        """Each vehicle's last and next target; written only when they change."""
        last = self._arr(last_ned_m, "last_ned_m")
        nxt = self._arr(next_ned_m, "next_ned_m")
        body = last.tobytes() + nxt.tobytes()
        ns = self._time(t_s)
        if body != self._last_targets:
            self._last_targets = body
            head = HEADER.pack(TARGETS_MAGIC, FORMAT_VERSION, self._itemsize, self.n, 0,
                               float(t_s))
            self._add(self._ch_tgt, ns, head + body)
            self.counts["targets"] += 1
            self._scene_targets = (np.array(last, float), np.array(nxt, float))
            self._scene_targets_dirty = True
        if (self._foxglove and self._scene_targets_dirty
                and float(t_s) - self._t_tgt_scene >= self._tgt_scene_dt - 1e-9):
            self._t_tgt_scene = float(t_s)
            self._scene_targets_dirty = False
            self._write_target_scene(ns)
        self._maybe_flush()

    def event(self, t_s: float, vehicle: int, kind: str, text: str) -> None:
        """An event (collision, mode change, failsafe, rejected input…); vehicle -1 = fleet."""
        ns = self._time(t_s)
        rec = {"t_s": float(t_s), "vehicle": int(vehicle), "kind": str(kind), "text": str(text)}
        self._add(self._ch_ev, ns, json.dumps(rec).encode())
        self.counts["events"] += 1
        if self._foxglove:
            name = "fleet" if vehicle < 0 else f"v{vehicle + 1}"
            msg = Log(timestamp=_stamp(ns), level=_LEVELS.get(kind, Log.INFO),
                      message=f"[{kind}] {text}", name=name, file=kind)
            self._add(self._ch_log, ns, msg.SerializeToString())
        self._maybe_flush()

    def mavlink(self, t_s: float, vehicle: int, link: str, direction: str,
                frame: bytes) -> None:
        """One raw MAVLink frame; frames of one channel at the same log_time are
        concatenated into one message."""
        ch = self._mav_channels.get((vehicle, link, direction))
        if ch is None:
            ch = self._mav_channel(int(vehicle), link, direction)
        if t_s != self._mav_t:              # a radio tick logs ~30 frames per vehicle at one t
            self._time(t_s)
            self._mav_t = t_s
            self._maybe_flush()
        buf = self._pending.get(ch)
        if buf is None:
            self._pending[ch] = bytearray(frame)
        else:
            buf += frame
        self.counts["mavlink"] += 1

    def _mav_channel(self, vehicle: int, link: str, direction: str) -> int:
        if link not in LINKS or direction not in DIRECTIONS:
            raise ValueError(f"bad MAVLink link/direction {link!r}/{direction!r}")
        if not 0 <= vehicle < self.n:
            raise ValueError(f"vehicle {vehicle} out of range 0..{self.n - 1}")
        self._w.use(BULK)
        ch = self._channel(f"/mavlink/v{vehicle + 1}/{link}/{direction}", MAVLINK_ENCODING, 0,
                           {"vehicle": str(vehicle), "sysid": str(sysid_of(vehicle)), "link": link,
                            "direction": direction})
        self._mav_channels[(vehicle, link, direction)] = ch
        return ch

    # ---------------------------------------------------------------- foxglove
    def _write_tf(self, ns: int, pos: np.ndarray, vel: np.ndarray) -> None:
        data = self._wire.frame_transforms(ns, _ned_to_enu(pos),
                                           heading_quaternions(_ned_to_enu(vel)))
        self._add(self._ch_tf, ns, data)

    def _write_vehicle_markers(self, ns: int) -> None:
        """Frame-locked sphere + heading arrow + label per vehicle (re-sent every 10 s)."""
        ident = Pose(position=Vector3(), orientation=Quaternion(w=1.0))
        upd = SceneUpdate()
        d = self._r_marker
        for i in range(self.n):
            c = self._colors[i]
            upd.entities.append(SceneEntity(
                timestamp=_stamp(ns), frame_id=f"v{i + 1}", id=f"v{i + 1}", frame_locked=True,
                spheres=[SpherePrimitive(pose=ident, size=Vector3(x=d, y=d, z=d), color=c)],
                arrows=[ArrowPrimitive(pose=ident, shaft_length=0.75 * self._v_marker,
                                       shaft_diameter=0.3, head_length=0.25 * self._v_marker,
                                       head_diameter=0.8, color=c)],
                texts=[TextPrimitive(pose=Pose(position=Vector3(z=d), orientation=Quaternion(
                    w=1.0)), billboard=True, font_size=12, scale_invariant=True,
                    color=Color(r=1, g=1, b=1, a=1), text=f"v{i + 1}")]))
        self._add(self._ch_veh, ns, upd.SerializeToString())

    def _write_target_scene(self, ns: int) -> None:
        assert self._scene_targets is not None
        _, nxt = self._scene_targets
        p = _ned_to_enu(nxt)
        ent = SceneEntity(timestamp=_stamp(ns), frame_id="world", id="targets")
        for i in range(self.n):
            ent.cubes.append(CubePrimitive(
                pose=Pose(position=Vector3(x=p[i, 0], y=p[i, 1], z=p[i, 2]),
                          orientation=Quaternion(w=1.0)),
                size=Vector3(x=2.0, y=2.0, z=2.0), color=self._colors[i]))
        upd = SceneUpdate(entities=[ent])
        self._add(self._ch_tsc, ns, upd.SerializeToString())

    def _write_metrics(self, ns: int, t: float, pos: np.ndarray, vel: np.ndarray) -> None:
        """ψ, mean v_eff and the minimum separation of this sample (1 Hz), for Plot panels."""
        from logs.metrics import effective_velocity, separation_series

        psi, dmin = separation_series(pos[None].astype(float), self._r_marker)
        rec = {"t_s": t, "psi": float(psi[0]),
               "min_separation_m": None if math.isnan(dmin[0]) else float(dmin[0])}
        if self._scene_targets is not None:
            last, nxt = self._scene_targets
            rec["v_eff_m_s"] = float(effective_velocity(pos, vel, last, nxt).mean())
        self._add(self._ch_fm, ns, json.dumps(rec).encode())

    def _write_map(self, ns: int, pos: np.ndarray, vel: np.ndarray) -> None:
        lla = ned_to_geodetic(pos, self._home)
        heading = np.degrees(np.arctan2(vel[:, 1], vel[:, 0])) % 360.0
        for ch, data in zip(self._ch_map, self._wire.location_fixes(ns, lla, heading)):
            self._add(ch, ns, data)

    # ---------------------------------------------------------------- close
    def close(self, summary: dict | None = None) -> None:
        """Write the summary metadata, indexes and statistics; close the file."""
        if self._closed:
            return
        self._closed = True
        self._emit_pending()
        info = {"t_end_s": repr(self._t_end), "counts": json.dumps(self.counts),
                "summary": json.dumps(summary or {}, default=_jsonable, sort_keys=True)}
        self._w.add_metadata(SUMMARY_METADATA, info)
        self._w.finish()
        self._file.close()

    def __enter__(self) -> "RunLogWriter":
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        self.close({"error": repr(exc)} if exc is not None else None)


def _warm_metrics() -> None:
    """Run the /uavtraffic/metrics kernels once on two vehicles (loads numba's cache)."""
    from logs.metrics import effective_velocity, separation_series

    pos = np.array([[[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]]])
    separation_series(pos)
    effective_velocity(pos, pos, pos, pos + 1.0)


class _Discard:
    """A file that keeps nothing: the writer's channels served live without a log file."""

    def __init__(self) -> None:
        self._n = 0

    def write(self, data: bytes) -> int:
        self._n += len(data)
        return len(data)

    def tell(self) -> int:
        return self._n

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)

"""Companion-side MAVLink link to one autopilot, shaped like MAVSDK.

A :class:`Link` owns one non-blocking socket (from a mavutil connection string, parsed in
:func:`parse_url`), a telemetry cache of its autopilot, a neighbour table built from
relayed UTM_GLOBAL_POSITION frames, and the packers of everything it sends.  Actions
(``connect``, ``arm``, ``takeoff``, ``start_offboard``, ``land``) are generators of
:class:`Wait` steps: :class:`autopilot_bridge.runner.Runner` drives many of them from one
selector; the blocking methods (``link.arm()``…) drive one with a private loop.

Positions are SI in the *shared* NED frame about ``home`` (the scenario frame): the own
estimate is LOCAL_POSITION_NED shifted by the offset HOME_POSITION gives between the
vehicle's local frame and the shared one.  MAVLink units appear only at the wire.
"""
from __future__ import annotations

import errno
import math
import select
import socket
import time
from dataclasses import dataclass, field
from typing import Callable, Generator, Optional

import numpy as np

from autopilot_bridge import wire
from autopilot_bridge.neighbours import NeighbourTable
from autopilot_bridge.tcp_reconnect import TcpReconnect
from logs.geo import DEFAULT_HOME, EARTH_RADIUS_M, geodetic_to_ned
from sitl.mavframe import Signer

MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID, MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4 = 8, 3, 12
MAV_COMP_ID_AUTOPILOT1, MAV_COMP_ID_ONBOARD_COMPUTER = 1, 191
MAV_MODE_FLAG_SAFETY_ARMED, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 128, 1
MAV_FRAME_LOCAL_NED = 1
CMD_NAV_LAND, CMD_NAV_TAKEOFF, CMD_DO_SET_MODE, CMD_ARM_DISARM = 21, 22, 176, 400
CMD_SET_MESSAGE_INTERVAL, CMD_REQUEST_MESSAGE = 511, 512
PX4_MAIN_OFFBOARD = 6
APM_GUIDED = 4
TYPE_MASK_VELOCITY = 0b0000_1101_1100_0111   # ignore position, acceleration, yaw, yaw rate
MAV_RESULT = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED",
              4: "FAILED", 5: "IN_PROGRESS", 6: "CANCELLED"}
UTM_FLAGS_ALL = 0xFF
UTM_GROUND, UTM_AIRBORNE = 2, 3
SENSOR_GPS = 0x20
OFFSET_SNAP_M = 0.02                            # HOME_POSITION lat/lon quantisation ~1 cm
UNUSED_STREAMS = (24, 30, 33)                  # GPS_RAW_INT, ATTITUDE, GLOBAL_POSITION_INT
COMMAND_TIMEOUT_S, COMMAND_RETRIES = 0.5, 3     # MAVSDK's defaults

WANTED = {k: wire.STRUCTS[k] for k in (
    wire.HEARTBEAT, wire.SYS_STATUS, wire.SYSTEM_TIME, wire.LOCAL_POSITION_NED,
    wire.COMMAND_ACK, wire.HOME_POSITION, wire.STATUSTEXT, wire.UTM_GLOBAL_POSITION)}


class LinkError(Exception):
    """Base of the link's errors."""


class ConnectTimeout(LinkError):
    """No autopilot answered in time."""


class CommandError(LinkError):
    """The autopilot refused a command; carries its COMMAND_ACK result."""

    def __init__(self, command: int, result: int, what: str) -> None:
        self.command, self.result = command, result
        super().__init__(f"{what} refused by autopilot: {MAV_RESULT.get(result, result)}")


class CommandTimeout(LinkError):
    """No COMMAND_ACK after all retries."""


class ActionTimeout(LinkError):
    """An action did not complete (e.g. altitude not reached) in time."""


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string: kind is 'udpin', 'udpout' or 'tcp'."""

    kind: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


def parse_url(url: str) -> Endpoint:
    """mavutil connection strings: ``udpin:H:P``, ``udp:H:P`` (= udpin), ``udpout:H:P``,
    ``tcp:H:P``; a bare ``H:P`` means udpin, as in mavutil."""
    parts = url.strip().split(":")
    if len(parts) == 2:
        parts = ["udpin"] + parts
    if len(parts) != 3 or not parts[1]:
        raise ValueError(f"bad connection string {url!r}: expected udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT")
    kind = {"udp": "udpin", "udpin": "udpin", "udpout": "udpout", "tcp": "tcp"}.get(parts[0])
    if kind is None:
        raise ValueError(f"unsupported connection kind {parts[0]!r} in {url!r} (udpin, udpout, tcp)")
    try:
        port = int(parts[2])
    except ValueError:
        raise ValueError(f"bad port {parts[2]!r} in {url!r}") from None
    if not 0 < port < 65536:
        raise ValueError(f"port {port} out of range in {url!r}")
    return Endpoint(kind, parts[1], port)


@dataclass
class Wait:
    """A step of an action: resume when ``until()`` is true; fail at ``deadline``."""

    until: Callable[[], bool]
    deadline: float              # time.monotonic()
    what: str
    error: type = ActionTimeout


Action = Generator[Wait, None, None]


@dataclass
class Telemetry:
    """Latest autopilot state (SI, shared NED frame for positions)."""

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
        return bool(self.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)


class Link(TcpReconnect):
    """One companion's connection to one autopilot (see module docstring)."""

    def __init__(self, url: str, *, target_sysid: int | None = None,
                 compid: int = MAV_COMP_ID_ONBOARD_COMPUTER, home: tuple = DEFAULT_HOME,
                 signing_key: bytes | None = None, f_s_hz: float = 5.0,
                 trim_streams: bool = True) -> None:
        self.ep = parse_url(url)
        self.url = url
        self.target = target_sysid
        self.compid = compid
        self.home = tuple(float(x) for x in home)
        self.period_ms = int(round(1000.0 / f_s_hz))
        self.tel = Telemetry()
        self.trim_streams = trim_streams
        self.nb = NeighbourTable()
        self.flavour: str | None = None
        self.peer: tuple | None = None
        self.frames_in = 0
        self.frames_out = 0
        self.send_errors = 0
        self.setpoints_sent = 0
        self.closed = False
        self.on_position: Callable[[int], None] | None = None   # called per LOCAL_POSITION_NED
        self._acks: dict[int, int] = {}
        self._packer: wire.Packer | None = None
        self._key = signing_key
        self._verifier = Signer(signing_key) if signing_key else None
        self.rejected = {"unsigned": 0, "bad_signature": 0}
        self.reconnects = 0
        self.on_socket_change: Callable[[socket.socket, socket.socket], None] | None = None
        self._tcp_state = "up"               # tcp only: "up", "waiting", "connecting"
        self._next_reconnect = 0.0
        self._next_hb = 0.0
        self._stream: tuple | None = None
        self._next_stream = 0.0
        self._tcp_buf = b""
        self._klat = math.radians(1.0) * EARTH_RADIUS_M          # m per degree latitude
        self._klon = self._klat * math.cos(math.radians(self.home[0]))
        self.sock = self._open()
        if target_sysid is not None:
            self._packer = wire.Packer(target_sysid, compid, signing_key)

    @property
    def home_amsl(self) -> float:
        """The autopilot's home altitude (m AMSL) once reported, else the shared origin's."""
        lla = self.tel.home_lla
        return lla[2] if lla else self.home[2]

    # ---------------------------------------------------------------- socket
    def _open(self) -> socket.socket:
        ep = self.ep
        if ep.kind == "tcp":
            s = socket.create_connection((ep.host, ep.port), timeout=5.0)
            self.peer = (ep.host, ep.port)
        else:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            if ep.kind == "udpin":
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                try:
                    s.bind((ep.host, ep.port))
                except OSError as exc:
                    s.close()
                    hint = ("; another program holds it (a ground station listens on 14550): "
                            "give the fleet another --base-port" if exc.errno == errno.EADDRINUSE
                            else "")
                    raise ValueError(f"cannot listen on {ep}: {exc.strerror}{hint}") from None
            else:
                self.peer = (socket.gethostbyname(ep.host), ep.port)
        s.setblocking(False)
        return s

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.closed = True
        try:
            self.sock.close()
        except OSError:
            pass

    def send(self, frame: bytes) -> None:
        """Send one packed frame to the autopilot (dropped silently if no peer yet)."""
        if self.peer is None or self.closed:
            return
        try:
            if self.ep.kind == "tcp":
                if self._tcp_state != "up":
                    return
                self.sock.send(frame)
            else:
                self.sock.sendto(frame, self.peer)
            self.frames_out += 1
        except (BlockingIOError, InterruptedError):
            pass
        except ConnectionRefusedError:
            if self.ep.kind == "tcp":
                self._tcp_lost()
        except OSError:
            self.send_errors += 1
            if self.ep.kind == "tcp":
                self._tcp_lost()

    # --------------------------------------------------------------- receive
    def on_readable(self) -> int:
        """Drain the socket and handle every frame; returns the number of datagrams."""
        count = 0
        sock = self.sock
        while True:
            try:
                if self.ep.kind == "tcp":
                    if self._tcp_state != "up":
                        return count
                    try:
                        data = sock.recv(65536)
                    except (ConnectionResetError, ConnectionRefusedError, TimeoutError):
                        data = b""
                    if not data:                 # autopilot closed the connection: reconnect
                        self._tcp_lost()
                        return count
                    data = self._tcp_buf + data
                    cut = wire.complete_len(data)   # keep a frame split across reads
                    self._tcp_buf = data[cut:]
                    data = data[:cut]
                else:
                    data, addr = sock.recvfrom(65536)
                    if self.ep.kind == "udpin":
                        self.peer = addr
            except (BlockingIOError, InterruptedError):
                return count
            except ConnectionRefusedError:
                return count
            count += 1
            self.handle(data)

    def handle(self, data: bytes) -> None:
        """Handle one datagram (possibly several frames)."""
        tgt = self.target
        for msgid, sysid, compid, f in wire.iter_frames(data, WANTED, self._verifier,
                                                         self._count_reject):
            self.frames_in += 1
            if msgid == wire.UTM_GLOBAL_POSITION:
                if sysid != tgt:
                    self._on_utm(sysid, f)
                continue
            if tgt is None and msgid == wire.HEARTBEAT and f[2] != MAV_AUTOPILOT_INVALID:
                tgt = self.target = sysid
                self._packer = wire.Packer(sysid, self.compid, self._key)
            if sysid != tgt or compid != MAV_COMP_ID_AUTOPILOT1:
                continue
            tel = self.tel
            tel.last_rx = time.monotonic()
            if msgid == wire.LOCAL_POSITION_NED:
                off = tel.offset
                if off is None:
                    continue
                tel.t_ms = f[0]
                tel.pos[0] = f[1] + off[0]
                tel.pos[1] = f[2] + off[1]
                tel.pos[2] = f[3] + off[2]
                tel.vel[0], tel.vel[1], tel.vel[2] = f[4], f[5], f[6]
                if self.on_position is not None:
                    self.on_position(f[0])
            elif msgid == wire.HEARTBEAT:
                tel.heartbeats += 1
                tel.custom_mode, tel.base_mode = f[0], f[3]
                if self.flavour is None:
                    self.flavour = "ardupilot" if f[2] == MAV_AUTOPILOT_ARDUPILOTMEGA else "px4"
            elif msgid == wire.COMMAND_ACK:
                self._acks[f[0]] = f[1]
            elif msgid == wire.HOME_POSITION:
                lla = (f[0] * 1e-7, f[1] * 1e-7, f[2] * 1e-3)
                tel.home_lla = lla
                n, e, d = geodetic_to_ned(lla, self.home).tolist()
                off = (n - f[3], e - f[4], d - f[5])
                # our SITL reports local = shared frame; within wire quantisation call it 0
                tel.offset = (0.0, 0.0, 0.0) if max(map(abs, off)) < OFFSET_SNAP_M else off
            elif msgid == wire.SYS_STATUS:
                if f[0] & SENSOR_GPS:
                    tel.gps_healthy = bool(f[2] & SENSOR_GPS)
            elif msgid == wire.SYSTEM_TIME:
                if f[0] > 0:
                    tel.unix_base_us = f[0] - f[1] * 1000
            elif msgid == wire.STATUSTEXT:
                tel.statustext = f[1].rstrip(b"\0").decode("ascii", "replace")

    def _count_reject(self, kind: str) -> None:
        self.rejected[kind] += 1

    def _on_utm(self, sysid: int, f: tuple) -> None:
        """A neighbour's broadcast: wire units → shared NED SI, into the table."""
        h0, h1, h2 = self.home
        kl, ko = self._klat, self._klon
        self.nb.update(sysid, f[0], self.tel.t_ms + self.period_ms,
                       (f[1] * 1e-7 - h0) * kl, (f[2] * 1e-7 - h1) * ko, h2 - f[3] * 1e-3,
                       f[8] * 0.01, f[9] * 0.01, f[10] * 0.01,
                       (f[5] * 1e-7 - h0) * kl, (f[6] * 1e-7 - h1) * ko, h2 - f[7] * 1e-3)

    # ------------------------------------------------------------------ send
    def service(self, now: float) -> None:
        """Periodic duties: own HEARTBEAT at 1 Hz (wall); the :meth:`set_velocity_ned`
        stream at 20 Hz (wall), as MAVSDK's offboard plugin does; a dropped TCP
        connection is re-established every TCP_RECONNECT_S."""
        if self.ep.kind == "tcp" and self._tcp_state != "up":
            self._tcp_service(now)
        if self._stream is not None and now >= self._next_stream:
            self._next_stream = now + 0.05
            self.send_velocity_ned(*self._stream)
        if now >= self._next_hb and self._packer is not None and self.peer is not None:
            self._next_hb = now + 1.0
            self.send(self._packer.message(wire.HEARTBEAT, 0, MAV_TYPE_ONBOARD_CONTROLLER,
                                           MAV_AUTOPILOT_INVALID, 0, 4, 3))

    def set_velocity_ned(self, vn: float, ve: float, vd: float) -> None:
        """MAVSDK-style: send now and keep streaming this setpoint (None to stop: stop_stream)."""
        self._stream = (float(vn), float(ve), float(vd))
        self.send_velocity_ned(*self._stream)

    def stop_stream(self) -> None:
        self._stream = None

    def send_velocity_ned(self, vn: float, ve: float, vd: float, t_ms: int | None = None) -> None:
        """SET_POSITION_TARGET_LOCAL_NED, velocity only (m/s), stamped ``t_ms`` (default: the
        latest telemetry time, which is how a lockstep tick is answered)."""
        if self._packer is None:
            return
        stamp = self.tel.t_ms if t_ms is None else t_ms
        self.setpoints_sent += 1
        self.send(self._packer.message(
            wire.SET_POSITION_TARGET_LOCAL_NED, max(stamp, 0), 0.0, 0.0, 0.0, vn, ve, vd,
            0.0, 0.0, 0.0, 0.0, 0.0, TYPE_MASK_VELOCITY, self.target, MAV_COMP_ID_AUTOPILOT1,
            MAV_FRAME_LOCAL_NED))

    def send_utm(self, pos: np.ndarray | list, vel: np.ndarray | list, target: np.ndarray | list,
                 airborne: bool = True) -> None:
        """Broadcast own estimate and next target (shared NED, SI) as UTM_GLOBAL_POSITION."""
        if self._packer is None:
            return
        h = self.home
        tel = self.tel
        t_us = (tel.unix_base_us or 0) + max(tel.t_ms, 0) * 1000
        home_alt = self.home_amsl
        alt = h[2] - pos[2]
        self.send(self._packer.message(
            wire.UTM_GLOBAL_POSITION, t_us,
            round((h[0] + pos[0] / self._klat) * 1e7), round((h[1] + pos[1] / self._klon) * 1e7),
            round(alt * 1000), round((alt - home_alt) * 1000),
            round((h[0] + target[0] / self._klat) * 1e7), round((h[1] + target[1] / self._klon) * 1e7),
            round((h[2] - target[2]) * 1000),
            _i16(vel[0] * 100), _i16(vel[1] * 100), _i16(vel[2] * 100), 0, 0, 0,
            self.period_ms // 10, b"uavtraffic-%03d" % self.target,
            UTM_AIRBORNE if airborne else UTM_GROUND,
            UTM_FLAGS_ALL if tel.unix_base_us else UTM_FLAGS_ALL & ~1))

    def send_command(self, command: int, *params: float) -> None:
        """COMMAND_LONG to the autopilot (params padded with 0 to seven)."""
        p = list(params) + [0.0] * (7 - len(params))
        self._acks.pop(command, None)
        if self._packer is not None:
            self.send(self._packer.message(wire.COMMAND_LONG, *p, command, self.target,
                                           MAV_COMP_ID_AUTOPILOT1, 0))

    # --------------------------------------------------------------- actions
    def command(self, command: int, *params: float, what: str = "") -> Action:
        """Send a command, retry like MAVSDK, raise :class:`CommandError` unless accepted
        (IN_PROGRESS is waited out for up to 5 s without resending)."""
        what = what or f"command {command}"
        for attempt in range(COMMAND_RETRIES):
            self.send_command(command, *params)
            deadline = time.monotonic() + COMMAND_TIMEOUT_S
            yield Wait(lambda: self._acks.get(command, 5) != 5 or time.monotonic() > deadline,
                       deadline + 60.0, what, CommandTimeout)
            result = self._acks.get(command)
            if result == 5:
                later = time.monotonic() + 5.0
                yield Wait(lambda: self._acks.get(command) != 5, later,
                           f"{what}: still in progress after 5 s", CommandTimeout)
                result = self._acks.get(command)
            if result is not None:
                if result != 0:
                    raise CommandError(command, result, what)
                return
        raise CommandTimeout(f"{what}: no COMMAND_ACK after {COMMAND_RETRIES} tries")

    def connect(self, timeout_s: float = 10.0) -> Action:
        """Wait for a heartbeat, the home position and a local position (MAVSDK's
        "wait for health"): raises :class:`ConnectTimeout` with one clear line."""
        deadline = time.monotonic() + timeout_s
        yield Wait(lambda: self.tel.heartbeats > 0, deadline,
                   f"no autopilot heartbeat on {self.ep} within {timeout_s:g} s", ConnectTimeout)
        asked = [0.0]

        def ready() -> bool:
            now = time.monotonic()
            if self.tel.offset is None and now > asked[0]:
                asked[0] = now + 1.0
                self.send_command(CMD_REQUEST_MESSAGE, float(wire.HOME_POSITION))
            return self.tel.offset is not None and self.tel.t_ms >= 0 and self.tel.gps_healthy is not False
        yield Wait(ready, deadline, f"autopilot on {self.ep} not healthy (home/local position) "
                   f"within {timeout_s:g} s", ConnectTimeout)
        if self.trim_streams:
            for msgid in UNUSED_STREAMS:       # fewer frames on both sides; acks ignored
                self.send_command(CMD_SET_MESSAGE_INTERVAL, float(msgid), -1.0)

    def arm(self) -> Action:
        yield from self.command(CMD_ARM_DISARM, 1.0, what="arm")
        deadline = time.monotonic() + 5.0
        yield Wait(lambda: self.tel.armed, deadline, "arm: vehicle did not report armed")

    def set_mode(self, custom_main: int, custom_sub: int = 0, what: str = "") -> Action:
        """MAV_CMD_DO_SET_MODE with a custom mode (PX4 main/sub, ArduPilot mode number)."""
        yield from self.command(CMD_DO_SET_MODE, float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                                float(custom_main), float(custom_sub), what=what or "set mode")

    def takeoff(self, alt_m: float, timeout_s: float | None = None, wait: bool = True) -> Action:
        """Take off to ``alt_m`` above home and (``wait``) until within 1 m of it.
        PX4: NAV_TAKEOFF with param7 = AMSL altitude; ArduPilot: GUIDED, then relative."""
        home_alt = self.home_amsl
        if self.flavour == "ardupilot":
            yield from self.command(CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, alt_m, what="takeoff")
        else:
            yield from self.command(CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
                                    home_alt + alt_m, what="takeoff")
        if not wait:
            return
        goal_d = self.home[2] - (home_alt + alt_m)
        deadline = time.monotonic() + (timeout_s or 30.0 + alt_m)
        yield Wait(lambda: self.tel.pos[2] <= goal_d + 1.0, deadline,
                   f"takeoff: {alt_m:g} m not reached")

    def start_offboard(self) -> Action:
        """PX4: the caller already streams setpoints; wait until the stream is established
        (5 setpoints, the SITL/PX4 needs > 2 Hz), then switch to OFFBOARD.
        ArduPilot: GUIDED (velocity setpoints are accepted there)."""
        if self.flavour == "ardupilot":
            if (self.tel.custom_mode != APM_GUIDED):
                yield from self.set_mode(APM_GUIDED, what="GUIDED mode")
            return
        start = self.setpoints_sent
        deadline = time.monotonic() + 5.0
        yield Wait(lambda: self.setpoints_sent - start >= 5, deadline,
                   "offboard: setpoint stream not established (no telemetry?)")
        for attempt in range(3):
            try:
                yield from self.set_mode(PX4_MAIN_OFFBOARD, what="offboard mode")
                return
            except CommandError as exc:
                if exc.result != 1 or attempt == 2:
                    raise
                t = time.monotonic() + 0.5
                yield Wait(lambda: time.monotonic() > t, t + 60.0, "offboard retry")

    def in_offboard(self) -> bool:
        if self.flavour == "ardupilot":
            return self.tel.custom_mode == APM_GUIDED
        return (self.tel.custom_mode >> 16) & 0xFF == PX4_MAIN_OFFBOARD

    def land(self) -> Action:
        yield from self.command(CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan,
                                what="land")

    # ----------------------------------------------------------- blocking use
    def run(self, action: Action) -> None:
        """Drive one action to completion with a private select loop (standalone use)."""
        for step in action:
            while not step.until():
                now = time.monotonic()
                if now > step.deadline:
                    raise step.error(step.what)
                self.service(now)
                r, _, _ = select.select([self.sock], [], [], min(0.05, max(0.0, step.deadline - now)))
                if r:
                    self.on_readable()

    def spin(self, seconds: float) -> None:
        """Keep the link serviced for ``seconds`` (handles telemetry and callbacks)."""
        end = time.monotonic() + seconds
        self.run(iter([Wait(lambda: time.monotonic() >= end, end + 60.0, "spin")]))


def _i16(x: float) -> int:
    v = round(x)
    return -32768 if v < -32768 else 32767 if v > 32767 else v

"""The transport under a companion's :class:`~autopilot_bridge.link.Link`: one
non-blocking socket from a mavutil connection string (:func:`parse_url`), the packer of
what it sends, and what the link's parts share (the target system, the shared frame's
home, the autopilot's flavour and telemetry).  A ``tcp:`` connection reconnects
(:mod:`autopilot_bridge.tcp_reconnect`)."""
from __future__ import annotations

import errno
import socket
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge import wire
from autopilot_bridge.tcp_reconnect import TcpReconnect
from autopilot_bridge.telemetry import Telemetry

MAV_COMP_ID_ONBOARD_COMPUTER = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER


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

class Connection(TcpReconnect):
    """The socket and what every part of the link needs: the target system (None until
    its first heartbeat), our component id, the shared frame's ``home``, the control
    period, the autopilot's flavour, its telemetry, and the packer (once the target is
    known)."""

    __slots__ = ("ep", "url", "target", "compid", "home", "period_ms", "flavour", "peer",
                 "sock", "closed", "packer", "frames_in", "frames_out", "send_errors",
                 "telemetry", "_key", *TcpReconnect.STATE)

    def __init__(self, url: str, target_sysid: int | None, compid: int, home: tuple,
                 signing_key: bytes | None, f_s_hz: float) -> None:
        self.ep = parse_url(url)
        self.url = url
        self.target = target_sysid
        self.compid = compid
        self.home = tuple(float(x) for x in home)
        self.period_ms = int(round(1000.0 / f_s_hz))
        self.flavour: str | None = None
        self.peer: tuple | None = None
        self.closed = False
        self.frames_in = 0
        self.frames_out = 0
        self.send_errors = 0
        self.telemetry = Telemetry(home=self.home)
        self._key = signing_key
        self._tcp_init()
        self.sock = self._open()
        self.packer: wire.Packer | None = None
        if target_sysid is not None:
            self.packer = wire.Packer(target_sysid, compid, signing_key)

    def set_target(self, sysid: int) -> None:
        """The autopilot answered: talk to ``sysid`` from now on."""
        self.target = sysid
        self.packer = wire.Packer(sysid, self.compid, self._key)

    @property
    def home_amsl(self) -> float:
        """The autopilot's home altitude (m AMSL) once reported, else the shared origin's."""
        return self.telemetry.home_amsl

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

"""The SITL server's UDP endpoints (a part of :class:`sitl.server.SitlServer`): two links
per vehicle (offboard, GCS), the selector, and sending — frames due on one link are packed
into datagrams of at most MAX_DATAGRAM bytes, radio deliveries first; with
``radio_batch`` off every radio frame goes in a datagram of its own."""
from __future__ import annotations

import errno
import itertools
import selectors
import socket
from typing import Callable

from sitl import mavwire as mw
from logs.identity import sysid_of
from sitl.config import LINKS, MAX_DATAGRAM, MAX_READS_PER_SOCKET, PortInUseError, ServerConfig
from sitl.context import Context
from sitl.signing import Signing
from sitl.telemetry import DEFAULT_RATES_HZ, period_ticks



class UdpLink:
    """One endpoint of one vehicle: its socket, where replies go, its frame packer, its
    stream rates (ticks between sends per message id), replies and radio frames due."""

    __slots__ = ("sock", "remote", "tx", "rates", "out", "relay", "name")

    def __init__(self, sock: socket.socket, remote: tuple, tx: mw.FrameTx, rates: dict[int, int],
                 name: str) -> None:
        self.sock, self.remote, self.tx, self.rates, self.name = sock, remote, tx, rates, name
        self.out: list[bytes] = []
        self.relay: list[bytes] = []   # radio frames to deliver: logged once, as radio/in


def endpoint_table(c: ServerConfig) -> str:
    """The table ``uavtraffic sitl`` prints at start: every vehicle's endpoints."""
    part = (f", shard {c.shard} of {c.shards}: vehicles {c.own.start}..{c.own.stop - 1}"
            if c.shards > 1 else "")
    rows = [f"uavtraffic sitl: {c.n} x {c.flavour} vehicles{part}, clock "
            f"{'lockstep' if c.lockstep else 'speed %g' % c.speed}, home {c.home}, "
            f"signing {'on' if c.signing_key else 'off'}",
            f"{'vehicle':>7} {'sysid':>5}  {'offboard bind -> remote':<34} {'gcs bind -> remote'}"]
    for i in c.own:
        p = c.ports(i)
        off = f"{c.bind}:{p['offboard_bind']} -> {c.remote_host}:{p['offboard_remote']}"
        gcs = (f"{c.bind}:{p['gcs_bind']} -> {c.remote_host}:{p['gcs_remote']}"
               if c.gcs else "-")
        rows.append(f"{i:>7} {sysid_of(i):>5}  {off:<34} {gcs}")
    return "\n".join(rows)


class Transport:
    """Sockets, the selector, links with replies waiting, and the send counters."""

    __slots__ = ("ctx", "signing", "links", "sel", "pending", "frames_out", "datagrams_out",
                 "radio_datagrams")

    def __init__(self, ctx: Context, signing: Signing) -> None:
        self.ctx = ctx
        self.signing = signing
        self.links: list[list[UdpLink]] = []
        self.sel = selectors.DefaultSelector()
        self.pending: list[tuple[int, UdpLink]] = []   # links with replies in .out
        self.frames_out = 0
        self.datagrams_out = 0
        self.radio_datagrams = 0        # datagrams that carried at least one radio frame

    def open(self) -> None:
        """Bind every endpoint; a taken port raises :class:`PortInUseError`."""
        cfg = self.ctx.cfg
        try:
            own = cfg.own
            for i in range(cfg.n):
                ports = cfg.ports(i)
                pair = []
                if i not in own:             # flown by another shard of the world
                    self.links.append(pair)
                    continue
                for li, name in enumerate(LINKS):
                    if name == "gcs" and not cfg.gcs:
                        continue
                    s = self._bind(cfg, i, name, ports[f"{name}_bind"])
                    rates = {m: period_ticks(r, cfg.period_s) for m, r in DEFAULT_RATES_HZ.items()}
                    link = UdpLink(s, (cfg.remote_host, ports[f"{name}_remote"]),
                                   self.signing.frame_tx(i, li), rates, name)
                    self.sel.register(s, selectors.EVENT_READ, (i, link))
                    pair.append(link)
                self.links.append(pair)
        except Exception:
            self.close()
            raise

    @staticmethod
    def _bind(cfg: ServerConfig, i: int, name: str, port: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind((cfg.bind, port))
        except OSError as exc:
            s.close()
            if exc.errno in (errno.EADDRINUSE, errno.EACCES):
                raise PortInUseError(
                    f"UDP port {cfg.bind}:{port} (vehicle {i + 1} {name} link) is already in "
                    f"use (another SITL?): give another --base-port, e.g. --base-port "
                    f"{cfg.base_port + 100}") from None
            raise ValueError(f"cannot bind {cfg.bind}:{port}: {exc.strerror}") from None
        s.setblocking(False)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        return s

    def close(self) -> None:
        for pair in self.links:
            for link in pair:
                try:
                    self.sel.unregister(link.sock)
                except (KeyError, ValueError):
                    pass
                link.sock.close()
        self.links = []
        self.pending = []

    def poll(self, timeout: float, on_datagram: Callable[[int, UdpLink, bytes, tuple], None]) -> None:
        """Wait up to ``timeout`` s for input, hand every datagram to ``on_datagram``,
        then send the replies."""
        for key, _ in self.sel.select(max(0.0, timeout)):
            i, link = key.data
            sock = link.sock
            for _ in range(MAX_READS_PER_SOCKET):
                try:
                    data, addr = sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    continue      # e.g. ICMP port unreachable from an earlier send
                on_datagram(i, link, data, addr)
        self.flush()

    def queue(self, i: int, link: UdpLink, frame: bytes) -> None:
        """One reply frame on ``link`` (sent by the next :meth:`flush` or tick)."""
        if not link.out:
            self.pending.append((i, link))
        link.out.append(frame)

    def flush(self) -> None:
        pending, self.pending = self.pending, []
        if len(pending) > 1:
            pending.sort(key=lambda p: (p[0], p[1].name == "gcs"))   # vehicle, link order
        for i, link in pending:
            if link.out:
                self.send(i, link, link.out)
                link.out = []

    def send(self, i: int, link: UdpLink, frames: list[bytes]) -> None:
        """Send pending radio deliveries, then ``frames`` (logged as {link}/out), packed
        into datagrams of at most MAX_DATAGRAM bytes; with ``radio_batch`` off every radio
        frame goes alone in its own datagram first (for peers that parse one frame per
        datagram)."""
        ctx = self.ctx
        relay, link.relay = link.relay, []
        if ctx.log is not None:
            for f in frames:
                ctx.log.mavlink(ctx.t, i, link.name, "out", f)
        self.frames_out += len(frames) + len(relay)
        if relay and not ctx.cfg.radio_batch:
            for f in relay:
                self._sendto(link, f)
            self.radio_datagrams += len(relay)
            relay = []
        buf, in_buf, radio_left = b"", 0, len(relay)   # relay frames lead the chain
        for f in itertools.chain(relay, frames):
            if len(buf) + len(f) > MAX_DATAGRAM and buf:
                self._sendto(link, buf)
                self.radio_datagrams += radio_left > 0
                radio_left = max(0, radio_left - in_buf)
                buf, in_buf = b"", 0
            buf += f
            in_buf += 1
        if buf:
            self._sendto(link, buf)
            self.radio_datagrams += radio_left > 0

    def _sendto(self, link: UdpLink, buf: bytes) -> None:
        self.datagrams_out += 1
        try:
            link.sock.sendto(buf, link.remote)
        except OSError:
            pass          # nobody listening yet (ECONNREFUSED), buffer full: UDP semantics

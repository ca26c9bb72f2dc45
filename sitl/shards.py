"""One world in K SITL processes: the fleet split into shards of consecutive vehicles,
joined by a TCP mesh that carries the shared clock and the shared radio.

Every shard keeps the whole fleet's arrays but flies only its own vehicles; at each tick
t_k the shards exchange their vehicles' true positions (``TICK``), so a sender's shard
draws range and loss on the same positions one process would, and it then sends each
other shard the frames its vehicles will hear (``RADIO``), due t_del later as at home.
No shard steps past t_k before every other shard has reached it, so lockstep holds
across shards.  Noise is drawn per vehicle (sitl.physics, sitl.relay), so a sharded run
is the unsharded run, bit for bit.  Shard 0 writes the fleet state of the run log: the
other shards send it their log samples with each ``TICK``.

Wire format (little endian): a 13-byte header (kind u8, shard u32, tick u32, length
u32) and a body.  HELLO carries the shard's configuration as JSON (shards of one world
must agree on everything but their own index, address and log) and a nonce; with a
signing key each side then answers the other's nonce with its HMAC (AUTH), so only key
holders join the world (without one the mesh is as open as unsigned MAVLink, which is
why an address off loopback needs the key or --insecure); BYE says a shard
stopped on purpose, so its peers stop at the same tick instead of failing; ALIVE, sent
once a second by a shard that is itself waiting, tells the others it has not failed.
"""
from __future__ import annotations

import hashlib
import hmac
import json
import os
import select
import socket
import struct
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

HELLO, TICK, RADIO, BYE, ALIVE, AUTH = 1, 2, 3, 4, 5, 6
MAX_HELLO = 1 << 20
MAX_MESSAGE = 1 << 28
HEADER = struct.Struct("<BIII")
U32 = struct.Struct("<I")
SOCK_BUF = 1 << 22
POLL_S = 0.2                  # a blocked read wakes this often to honour a stop request
WAIT_S = 0.005                # waiting for a peer, the server serves its own links this often
ALIVE_EVERY_S = 1.0           # a waiting shard says it is alive this often


class ShardError(RuntimeError):
    """A peer shard failed while the world was running (not a usage error)."""


def shard_ranges(n: int, shards: int) -> list[range]:
    """The vehicles of each shard: consecutive, sizes differing by at most one."""
    if shards < 1:
        raise ValueError(f"--shards {shards}: give at least 1")
    if shards > n:
        raise ValueError(f"--shards {shards} is more than --n {n}: each shard needs a vehicle")
    return [range(k * n // shards, (k + 1) * n // shards) for k in range(shards)]


def parse_address(text: str) -> tuple[str, int]:
    """HOST:PORT of a shard's TCP listener."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"shard address {text!r} is not HOST:PORT")
    return host, int(port)


@dataclass(frozen=True)
class Sample:
    """One log sample of a shard's own vehicles (rows ``lo:hi`` of the fleet)."""

    t_s: float
    pos: np.ndarray
    vel: np.ndarray
    modes: np.ndarray
    targets_last: np.ndarray
    targets_next: np.ndarray


def pack_tick(pos_own: np.ndarray, samples: list[Sample]) -> bytes:
    parts = [U32.pack(len(samples)), np.ascontiguousarray(pos_own, "<f8").tobytes()]
    for s in samples:
        parts += [struct.pack("<d", s.t_s)] + [np.ascontiguousarray(a, "<f8").tobytes()
                                               for a in (s.pos, s.vel, s.targets_last,
                                                         s.targets_next)]
        parts.append(np.ascontiguousarray(s.modes, np.uint8).tobytes())
    return b"".join(parts)


def unpack_tick(body: bytes, m: int) -> tuple[np.ndarray, list[Sample]]:
    """The positions and samples of a peer with ``m`` vehicles."""
    (count,) = U32.unpack_from(body)
    off = U32.size

    def rows(width: int = 3) -> np.ndarray:
        nonlocal off
        a = np.frombuffer(body, "<f8", m * width, off).reshape(m, width)
        off += 8 * m * width
        return a

    pos = rows()
    samples = []
    for _ in range(count):
        (t,) = struct.unpack_from("<d", body, off)
        off += 8
        p, v, tl, tn = rows(), rows(), rows(), rows()
        modes = np.frombuffer(body, np.uint8, m, off)
        off += m
        samples.append(Sample(t, p, v, modes, tl, tn))
    return pos, samples


def pack_radio(entries: list[tuple[int, bytes, np.ndarray]]) -> bytes:
    parts = [U32.pack(len(entries))]
    for sender, raw, rx in entries:
        parts += [struct.pack("<III", sender, rx.size, len(raw)),
                  np.ascontiguousarray(rx, "<u4").tobytes(), raw]
    return b"".join(parts)


def unpack_radio(body: bytes) -> list[tuple[int, bytes, np.ndarray]]:
    (count,) = U32.unpack_from(body)
    off = U32.size
    out = []
    for _ in range(count):
        sender, nrx, nraw = struct.unpack_from("<III", body, off)
        off += 12
        rx = np.frombuffer(body, "<u4", nrx, off).astype(np.int64)
        off += 4 * nrx
        out.append((sender, bytes(body[off:off + nraw]), rx))
        off += nraw
    return out


def config_difference(mine: dict, theirs: dict) -> str | None:
    """The first setting two shards of one world disagree on, in words (None: none)."""
    for key in sorted(set(mine) | set(theirs)):
        if mine.get(key) != theirs.get(key):
            return f"{key} is {theirs.get(key)!r} there and {mine.get(key)!r} here"
    return None


class ShardMesh:
    """TCP links to every other shard of the world; all reads are blocking with a
    deadline, in the fixed order of the tick protocol (sitl.server)."""

    def __init__(self, shard: int, addresses: list[tuple[str, int]], config: dict,
                 timeout_s: float, should_stop: Callable[[], bool],
                 key: bytes | None = None) -> None:
        self.shard = shard
        self.key = key                        # the MAVLink signing key proves membership
        self.nonce = os.urandom(16).hex()
        self.addresses = addresses
        self.config = config
        self.timeout_s = timeout_s
        self.should_stop = should_stop
        self.peers: dict[int, socket.socket] = {}
        self.ended: set[int] = set()          # peers that said BYE
        self.bufs: dict[int, bytearray] = {}  # bytes read from each peer, not yet taken
        self.last_sent = 0.0
        self.listener: socket.socket | None = None

    # ------------------------------------------------------------------ set-up
    def listen(self) -> None:
        """Bind this shard's TCP listener (a taken port is a usage error)."""
        host, port = self.addresses[self.shard]
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            s.close()
            raise ValueError(f"shard {self.shard}'s TCP port {host}:{port} cannot be bound "
                             f"({exc.strerror}; already in use?): give another --shard-port")
        s.listen(len(self.addresses))
        self.listener = s

    def connect(self) -> None:
        """Join the mesh: connect to every lower shard, accept every higher one, trade
        HELLOs.  A shard that does not answer or disagrees on the world is a usage error."""
        deadline = time.monotonic() + self.timeout_s
        for j in range(self.shard):
            self._add(j, self._dial(j, deadline))
        self.listener.settimeout(0.2)
        while len(self.peers) < len(self.addresses) - 1:
            try:
                conn, _ = self.listener.accept()
            except socket.timeout:
                if time.monotonic() > deadline or self.should_stop():
                    missing = [j for j in range(len(self.addresses)) if j not in self.peers]
                    raise ValueError(f"shard {missing[0]} ({self._where(missing[0])}) did not "
                                     f"join within {self.timeout_s:g} s (--shard-timeout)")
                continue
            kind, j, _, body = self._read_from(conn, deadline)
            if kind != HELLO or not self.shard < j < len(self.addresses) or j in self.peers:
                conn.close()
                continue
            conn.sendall(self._hello())         # answer first: both sides see a mismatch
            self._check(j, conn, body, deadline)
            self._add(j, conn)
        self.listener.close()
        self.listener = None

    def _where(self, j: int) -> str:
        host, port = self.addresses[j]
        return f"{host}:{port}"

    def _dial(self, j: int, deadline: float) -> socket.socket:
        while True:
            try:
                conn = socket.create_connection(self.addresses[j], timeout=1.0)
                break
            except OSError:
                if time.monotonic() > deadline or self.should_stop():
                    raise ValueError(f"shard {j} at {self._where(j)} does not answer "
                                     f"(waited {self.timeout_s:g} s, --shard-timeout)") from None
                time.sleep(0.1)
        conn.sendall(self._hello())
        kind, jj, _, body = self._read_from(conn, deadline)
        if kind != HELLO or jj != j:
            conn.close()
            raise ValueError(f"shard {j} at {self._where(j)} took the link but did not answer "
                             f"within {self.timeout_s:g} s (--shard-timeout)")
        self._check(j, conn, body, deadline)
        return conn

    def _hello(self) -> bytes:
        return self._frame(HELLO, 0, json.dumps({"config": self.config,
                                                 "nonce": self.nonce}).encode())

    def _proof(self, nonce: str, shard: int) -> bytes:
        """HMAC of the other side's nonce: only a holder of the signing key can answer."""
        if self.key is None:
            return b""
        return hmac.new(self.key, f"uavtraffic-shard:{nonce}:{shard}".encode(),
                        hashlib.sha256).digest()

    def _check(self, j: int, conn: socket.socket, body: bytes, deadline: float) -> None:
        """Peer ``j``'s HELLO: the same world, and (with a signing key) the key's proof."""
        try:
            hello = json.loads(body)
            theirs, nonce = hello["config"], str(hello["nonce"])
        except (ValueError, KeyError, TypeError):
            raise ValueError(f"shard {j} at {self._where(j)} is not a uavtraffic shard") from None
        diff = config_difference(self.config, theirs)
        if diff is not None:
            raise ValueError(f"shard {j} flies another world than shard {self.shard}: {diff}")
        conn.sendall(self._frame(AUTH, 0, self._proof(nonce, self.shard)))
        kind, jj, _, proof = self._read_from(conn, deadline)
        if kind != AUTH or jj != j or not hmac.compare_digest(proof, self._proof(self.nonce, j)):
            raise ValueError(f"shard {j} at {self._where(j)} did not prove it holds the "
                             "signing key")

    def _add(self, j: int, conn: socket.socket) -> None:
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SOCK_BUF)
        conn.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SOCK_BUF)
        conn.settimeout(self.timeout_s)           # for sends; reads wait in select first
        self.peers[j] = conn
        self.bufs[j] = bytearray()

    # ------------------------------------------------------------------ messages
    def _frame(self, kind: int, tick: int, body: bytes) -> bytes:
        return HEADER.pack(kind, self.shard, tick, len(body)) + body

    def _read_exact(self, conn: socket.socket, n: int, deadline: float) -> bytes:
        buf = bytearray()
        while len(buf) < n:
            try:
                chunk = conn.recv(n - len(buf))
            except socket.timeout:
                if time.monotonic() > deadline:
                    raise TimeoutError
                continue
            if not chunk:
                raise ConnectionError
            buf += chunk
        return bytes(buf)

    def _read_from(self, conn: socket.socket, deadline: float) -> tuple[int, int, int, bytes]:
        """One hand-shake message (at most MAX_HELLO bytes), or BYE if none came."""
        conn.settimeout(POLL_S)
        try:
            kind, j, tick, length = HEADER.unpack(self._read_exact(conn, HEADER.size, deadline))
            if length > MAX_HELLO:
                return BYE, -1, 0, b""
            return kind, j, tick, self._read_exact(conn, length, deadline)
        except (TimeoutError, ConnectionError, OSError):
            return BYE, -1, 0, b""

    def send(self, j: int, kind: int, tick: int, body: bytes) -> None:
        try:
            self.peers[j].sendall(self._frame(kind, tick, body))
        except OSError:
            if j not in self.ended:
                raise ShardError(f"shard {j} ({self._where(j)}) closed its link") from None
        self.last_sent = time.monotonic()

    def keepalive(self) -> None:
        """While this shard waits (for its companions, or for another shard), tell the
        others it is alive, so only a silent shard counts as failed."""
        if time.monotonic() - self.last_sent < ALIVE_EVERY_S:
            return
        for j in list(self.peers):
            if j not in self.ended:
                self.send(j, ALIVE, 0, b"")

    def _take(self, j: int) -> tuple[int, int, bytes] | None:
        """A whole message from peer ``j``'s buffer, if one is there."""
        buf = self.bufs[j]
        if len(buf) < HEADER.size:
            return None
        kind, _, tick, length = HEADER.unpack_from(buf)
        if length > MAX_MESSAGE:
            raise ConnectionError
        if len(buf) < HEADER.size + length:
            return None
        body = bytes(buf[HEADER.size:HEADER.size + length])
        del buf[:HEADER.size + length]
        return kind, tick, body

    def _next(self, j: int, serve: Callable[[], None] | None,
              silence_s: float) -> tuple[int, int, bytes]:
        """Peer ``j``'s next message other than ALIVE; ``serve()`` runs while waiting.
        TimeoutError after ``silence_s`` without a byte, ConnectionError if it hung up."""
        conn = self.peers[j]
        quiet_until = time.monotonic() + silence_s
        while True:
            msg = self._take(j)
            if msg is not None:
                if msg[0] != ALIVE:
                    return msg
                quiet_until = time.monotonic() + silence_s
                continue
            ready, _, _ = select.select([conn], [], [], WAIT_S)
            if ready:
                chunk = conn.recv(1 << 20)
                if not chunk:
                    raise ConnectionError
                self.bufs[j] += chunk
                quiet_until = time.monotonic() + silence_s
            elif time.monotonic() > quiet_until:
                raise TimeoutError
            elif serve is not None:
                serve()

    def receive(self, j: int, kind: int, tick: int, t_s: float,
                serve: Callable[[], None] | None = None) -> bytes | None:
        """The next message of peer ``j``, which must be ``kind`` for ``tick``; None if the
        peer said BYE (it stopped on purpose).  ``serve()`` runs while waiting (the
        server answers its own vehicles meanwhile).  A peer silent for --shard-timeout
        (it sends ALIVE while it waits itself) or that drops its link is a ShardError."""
        if j in self.ended:
            return None
        try:
            got, at, body = self._next(j, serve, self.timeout_s)
        except TimeoutError:
            raise ShardError(f"shard {j} ({self._where(j)}) sent nothing for "
                             f"{self.timeout_s:g} s at t = {t_s:.1f} s") from None
        except (ConnectionError, OSError):
            raise ShardError(f"shard {j} ({self._where(j)}) dropped its link at "
                             f"t = {t_s:.1f} s without stopping") from None
        if got == BYE:
            self.ended.add(j)
            return None
        if got != kind or at != tick:
            raise ShardError(f"shard {j} is out of step: sent message {got} for tick {at}, "
                             f"expected {kind} for tick {tick}")
        return body

    def close(self, drain: Callable[[int, bytes], None] | None = None, tick: int = 0) -> None:
        """Say BYE to every peer, then read what each still sends until its BYE (``drain``
        gets the body of each TICK: shard 0's last log samples)."""
        for j, conn in self.peers.items():
            try:
                conn.sendall(self._frame(BYE, tick, b""))
            except OSError:
                pass
        for j, conn in self.peers.items():
            while j not in self.ended:
                try:
                    kind, _, body = self._next(j, None, min(self.timeout_s, 5.0))
                except (TimeoutError, ConnectionError, OSError):
                    break
                if kind == BYE:
                    break
                if kind == TICK and drain is not None:
                    drain(j, body)
            conn.close()
        self.peers = {}
        if self.listener is not None:
            self.listener.close()
            self.listener = None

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

Joining: a shard dials every lower shard and accepts every higher one.  HELLO (index,
nonce) both ways, then AUTH both ways — with a signing key the HMAC of both nonces and
both indices, so only key holders join (without one the mesh is as open as unsigned
MAVLink, which is why an address off loopback needs the key or --insecure) — then
CONFIG both ways: shards of one world must agree on everything but their own index,
address and log.  A connection that fails before AUTH is dropped and the shard goes on
waiting; a key holder flying another world is refused.  Then: BYE says a shard stopped
on purpose (its peers stop at the same tick), FAIL that it failed (its peers fail too),
ALIVE, sent once a second by a shard that is itself waiting, that it is still there.
Frames: a 13-byte header (kind u8, shard u32, tick u32, length u32) and a body
(:mod:`sitl.shard_wire`).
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
from typing import Callable

from sitl.shard_wire import ShardError, config_difference

HELLO, TICK, RADIO, BYE, ALIVE, AUTH, CONFIG, FAIL = 1, 2, 3, 4, 5, 6, 7, 8
HEADER = struct.Struct("<BIII")
MAX_HANDSHAKE = 1 << 20       # bytes of one hand-shake message
MAX_MESSAGE = 1 << 28
HELLO_WAIT_S = 2.0            # a connection that says nothing this long is dropped
WAIT_S = 0.005                # a wait for a peer wakes this often (serve, stop, ALIVE)
ALIVE_EVERY_S = 1.0           # a waiting shard says it is alive this often
GOODBYE_S = 5.0               # at the end: how long to wait for the peers' last words


class ShardMesh:
    """TCP links to every other shard of one world.  The hand-shake reads with deadlines;
    after it the sockets are non-blocking and every wait goes through one select that
    reads whatever any peer sent into that peer's buffer and writes what is queued, so
    two shards sending large messages to each other at once cannot block each other."""

    def __init__(self, shard: int, addresses: list[tuple[str, int]], config: dict,
                 timeout_s: float, should_stop: Callable[[], bool],
                 key: bytes | None = None) -> None:
        self.shard = shard
        self.addresses = addresses
        self.config = config
        self.timeout_s = timeout_s
        self.should_stop = should_stop
        self.key = key                        # the MAVLink signing key proves membership
        self.nonce = os.urandom(16).hex()     # a challenge, not a simulation draw
        self.peers: dict[int, socket.socket] = {}
        self.inbox: dict[int, bytearray] = {}   # bytes read from each peer, not yet taken
        self.outbox: dict[int, bytearray] = {}  # bytes queued for each peer, not yet sent
        self.hung_up: set[int] = set()          # peers whose link closed
        self.ended: set[int] = set()            # peers that said BYE
        self.last_sent = 0.0
        self.listener: socket.socket | None = None

    # ------------------------------------------------------------------ joining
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
        """Join the mesh (ValueError: a shard that does not answer, holds another key or
        flies another world; KeyboardInterrupt: asked to stop meanwhile)."""
        deadline = time.monotonic() + self.timeout_s
        for j in range(self.shard):
            self._adopt(j, self._dial(j, deadline))
        self.listener.settimeout(0.2)
        refused = ""
        while len(self.peers) < len(self.addresses) - 1:
            if self.should_stop():
                raise KeyboardInterrupt
            try:
                conn, (host, _) = self.listener.accept()
            except socket.timeout:
                if time.monotonic() > deadline:
                    missing = min(set(range(len(self.addresses))) - set(self.peers) - {self.shard})
                    raise ValueError(f"shard {missing} ({self._where(missing)}) did not join "
                                     f"within {self.timeout_s:g} s (--shard-timeout){refused}")
                continue
            try:
                j = self._greet(conn, deadline)
            except _Refused as why:
                conn.close()
                refused = f"; a connection from {host} was refused: {why}"
                continue
            except BaseException:
                conn.close()
                raise
            self._adopt(j, conn)
        self.listener.close()
        self.listener = None

    def _where(self, j: int) -> str:
        host, port = self.addresses[j]
        return f"{host}:{port}"

    def _dial(self, j: int, deadline: float) -> socket.socket:
        while True:
            if self.should_stop():
                raise KeyboardInterrupt
            try:
                conn = socket.create_connection(self.addresses[j], timeout=1.0)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise ValueError(f"shard {j} at {self._where(j)} does not answer "
                                     f"(waited {self.timeout_s:g} s, --shard-timeout)") from None
                time.sleep(0.1)
        try:
            self._send_now(conn, HELLO, json.dumps({"nonce": self.nonce}).encode())
            kind, jj, body = self._read_now(conn, deadline)
            if kind != HELLO or jj != j:
                raise _Refused(f"it did not answer within {self.timeout_s:g} s (--shard-timeout)")
            self._prove(conn, j, _field(body, "nonce"), deadline)
            self._agree(conn, j, deadline)
        except _Refused as why:
            conn.close()
            raise ValueError(f"shard {j} at {self._where(j)}: {why}") from None
        except BaseException:
            conn.close()
            raise
        return conn

    def _greet(self, conn: socket.socket, deadline: float) -> int:
        """An accepted connection: its HELLO (within HELLO_WAIT_S), both proofs, both
        settings; the peer's index.  _Refused: drop it and wait on."""
        kind, j, body = self._read_now(conn, min(deadline, time.monotonic() + HELLO_WAIT_S))
        if kind != HELLO or not self.shard < j < len(self.addresses) or j in self.peers:
            raise _Refused("not a shard's HELLO")
        nonce = _field(body, "nonce")
        self._send_now(conn, HELLO, json.dumps({"nonce": self.nonce}).encode())
        self._prove(conn, j, nonce, deadline)
        self._agree(conn, j, deadline)
        return j

    def _mac(self, verifier_nonce: str, prover_nonce: str, prover: int, verifier: int) -> bytes:
        if self.key is None:
            return b""
        text = f"uavtraffic-shard:{verifier_nonce}:{prover_nonce}:{prover}:{verifier}"
        return hmac.new(self.key, text.encode(), hashlib.sha256).digest()

    def _prove(self, conn: socket.socket, j: int, their_nonce: str, deadline: float) -> None:
        """Both sides show they hold the signing key (or that neither has one)."""
        self._send_now(conn, AUTH, self._mac(their_nonce, self.nonce, self.shard, j))
        kind, jj, proof = self._read_now(conn, deadline)
        if kind != AUTH or jj != j:
            raise _Refused("it sent no proof of the signing key")
        if self.key is None and proof:
            raise _Refused("it has a signing key and this shard has none")
        if not hmac.compare_digest(proof, self._mac(self.nonce, their_nonce, j, self.shard)):
            raise _Refused("it did not prove it holds the signing key")

    def _agree(self, conn: socket.socket, j: int, deadline: float) -> None:
        """Both sides' world settings; a proven shard that differs is refused."""
        self._send_now(conn, CONFIG, json.dumps(self.config).encode())
        kind, jj, body = self._read_now(conn, deadline)
        if kind != CONFIG or jj != j:
            raise _Refused("it sent no settings")
        try:
            diff = config_difference(self.config, json.loads(body))
        except ValueError:
            diff = "its settings are not JSON"
        if diff is not None:
            raise ValueError(f"shard {j} flies another world than shard {self.shard}: {diff}")

    def _send_now(self, conn: socket.socket, kind: int, body: bytes) -> None:
        conn.settimeout(HELLO_WAIT_S)
        try:
            conn.sendall(self._frame(kind, 0, body))
        except OSError as exc:
            raise _Refused(f"its link failed ({exc.strerror or exc})") from None

    def _read_now(self, conn: socket.socket, deadline: float) -> tuple[int, int, bytes]:
        """One hand-shake message: (kind, sender, body); _Refused if none came in time."""
        def exact(n: int) -> bytes:
            buf = bytearray()
            while len(buf) < n:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise _Refused("it said nothing in time")
                conn.settimeout(min(left, 0.2))
                try:
                    chunk = conn.recv(n - len(buf))
                except socket.timeout:
                    continue
                except OSError as exc:
                    raise _Refused(f"its link failed ({exc.strerror or exc})") from None
                if not chunk:
                    raise _Refused("it hung up")
                buf += chunk
            return bytes(buf)

        kind, j, _, length = HEADER.unpack(exact(HEADER.size))
        if length > MAX_HANDSHAKE:
            raise _Refused("its hand-shake is too long")
        return kind, j, exact(length)

    def _adopt(self, j: int, conn: socket.socket) -> None:
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setblocking(False)
        self.peers[j] = conn
        self.inbox[j] = bytearray()
        self.outbox[j] = bytearray()

    # ------------------------------------------------------------------ the wire
    def _frame(self, kind: int, tick: int, body: bytes) -> bytes:
        return HEADER.pack(kind, self.shard, tick, len(body)) + body

    def _pump(self, timeout: float) -> bool:
        """One select over every link: read what came, write what is queued.  True if
        anything moved."""
        live = {j: c for j, c in self.peers.items() if j not in self.hung_up}
        writers = [c for j, c in live.items() if self.outbox[j]]
        readable, writable, _ = select.select(list(live.values()), writers, [], timeout)
        by_sock = {c: j for j, c in live.items()}
        for c in readable:
            j = by_sock[c]
            try:
                chunk = c.recv(1 << 20)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                chunk = b""
            if chunk:
                self.inbox[j] += chunk
            else:
                self.hung_up.add(j)
        for c in writable:
            j = by_sock[c]
            try:
                sent = c.send(self.outbox[j])
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                self.hung_up.add(j)
                continue
            del self.outbox[j][:sent]
        return bool(readable or writable)

    def send(self, j: int, kind: int, tick: int, body: bytes) -> None:
        """Queue a message for peer ``j`` and push until it is out (reading the others
        meanwhile).  A peer that takes nothing for --shard-timeout has failed."""
        if j in self.ended:
            return
        self.outbox[j] += self._frame(kind, tick, body)
        self.last_sent = time.monotonic()
        quiet_until = time.monotonic() + self.timeout_s
        while self.outbox[j]:
            if j in self.hung_up:
                raise ShardError(f"shard {j} ({self._where(j)}) dropped its link")
            if self._pump(WAIT_S):
                quiet_until = time.monotonic() + self.timeout_s
            elif time.monotonic() > quiet_until:
                raise ShardError(f"shard {j} ({self._where(j)}) took nothing for "
                                 f"{self.timeout_s:g} s")

    def keepalive(self) -> None:
        """While this shard waits (for its companions, or for another shard), tell the
        others it is alive, so only a silent shard counts as failed."""
        if time.monotonic() - self.last_sent < ALIVE_EVERY_S:
            return
        self.last_sent = time.monotonic()
        for j in self.peers:
            if j not in self.ended and j not in self.hung_up:
                self.outbox[j] += self._frame(ALIVE, 0, b"")
        self._pump(0.0)

    def peer_stopped(self) -> bool:
        """True if a peer's BYE or FAIL is waiting, unread, behind its other messages
        (checked while this shard waits for its own companions)."""
        self._pump(0.0)
        for j, buf in self.inbox.items():
            off = 0
            while off + HEADER.size <= len(buf):
                kind, _, _, length = HEADER.unpack_from(buf, off)
                if kind in (BYE, FAIL):
                    return True
                off += HEADER.size + length
            if j in self.hung_up:
                return True
        return False

    def _take(self, j: int) -> tuple[int, int, bytes] | None:
        """A whole message from peer ``j``'s inbox, if one is there."""
        buf = self.inbox[j]
        if len(buf) < HEADER.size:
            return None
        kind, _, tick, length = HEADER.unpack_from(buf)
        if length > MAX_MESSAGE:
            raise ShardError(f"shard {j} sent a {length}-byte message")
        if len(buf) < HEADER.size + length:
            return None
        body = bytes(buf[HEADER.size:HEADER.size + length])
        del buf[:HEADER.size + length]
        return kind, tick, body

    def receive(self, j: int, kind: int, tick: int, t_s: float,
                serve: Callable[[float], None] | None = None) -> bytes | None:
        """The next message of peer ``j``, which must be ``kind`` for ``tick``.  None if
        the peer said BYE, or this shard was asked to stop meanwhile.  ``serve(waited_s)``
        runs while waiting.  A peer that failed, hung up, or was silent for
        --shard-timeout (a waiting shard sends ALIVE) is a :class:`ShardError`."""
        if j in self.ended:
            return None
        start = time.monotonic()
        quiet_until = start + self.timeout_s
        while True:
            msg = self._take(j)
            if msg is not None:
                got, at, body = msg
                if got == ALIVE:
                    quiet_until = time.monotonic() + self.timeout_s
                    continue
                return self._check_message(j, got, at, body, kind, tick, t_s)
            if j in self.hung_up:
                raise ShardError(f"shard {j} ({self._where(j)}) dropped its link at "
                                 f"t = {t_s:.1f} s without stopping")
            if self.should_stop():
                return None
            if self._pump(WAIT_S):
                continue
            if time.monotonic() > quiet_until:
                raise ShardError(f"shard {j} ({self._where(j)}) sent nothing for "
                                 f"{self.timeout_s:g} s at t = {t_s:.1f} s")
            self.keepalive()
            if serve is not None:
                serve(time.monotonic() - start)

    def _check_message(self, j: int, got: int, at: int, body: bytes, kind: int, tick: int,
                       t_s: float) -> bytes | None:
        if got == BYE:
            self.ended.add(j)
            return None
        if got == FAIL:
            self.ended.add(j)
            raise ShardError(f"shard {j} failed at t = {t_s:.1f} s: "
                             f"{body.decode(errors='replace')}")
        if got != kind or at != tick:
            raise ShardError(f"shard {j} is out of step: sent message {got} for tick {at}, "
                             f"expected {kind} for tick {tick}")
        return body

    # ------------------------------------------------------------------ the end
    def close(self, failure: str | None = None, tick: int = 0,
              drain: Callable[[int, bytes], None] | None = None) -> None:
        """The last word to every peer — BYE, or FAIL with ``failure`` — then (BYE
        only) what each still sends until its own last word, for at most GOODBYE_S in
        all: ``drain`` gets the body of each TICK (shard 0's last log samples)."""
        word = (BYE, b"") if failure is None else (FAIL, failure.encode()[:4000])
        for j in self.peers:
            if j not in self.hung_up:
                self.outbox[j] += self._frame(word[0], tick, word[1])
        deadline = time.monotonic() + GOODBYE_S
        while any(self.outbox[j] for j in self.peers if j not in self.hung_up) \
                and time.monotonic() < deadline:
            self._pump(WAIT_S)
        waiting = set() if failure is not None else \
            {j for j in self.peers if j not in self.ended and j not in self.hung_up}
        while waiting and time.monotonic() < deadline:
            for j in sorted(waiting):
                try:
                    msg = self._take(j)
                except ShardError:
                    msg = (FAIL, 0, b"")
                if msg is None:
                    if j in self.hung_up:
                        waiting.discard(j)
                    continue
                if msg[0] in (BYE, FAIL):
                    waiting.discard(j)
                elif msg[0] == TICK and drain is not None:
                    drain(j, msg[2])
            if waiting:
                self._pump(WAIT_S)
        self.abort()

    def abort(self) -> None:
        """Close every link now (a refused start: nobody is flying yet)."""
        for conn in self.peers.values():
            conn.close()
        self.peers = {}
        if self.listener is not None:
            self.listener.close()
            self.listener = None


class _Refused(Exception):
    """A hand-shake that failed on the other side's account."""


def _field(body: bytes, name: str) -> str:
    try:
        return str(json.loads(body)[name])
    except (ValueError, KeyError, TypeError):
        raise _Refused("not a shard's HELLO") from None


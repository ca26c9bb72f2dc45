"""Reconnection of a companion's ``tcp:`` link (a mixin of :class:`autopilot_bridge.link.Link`).

When the autopilot side closes or resets the connection, the link parks on a socket that is
never readable (so a selector does not spin), and every TCP_RECONNECT_S tries a
non-blocking connect on a fresh socket; ``on_socket_change(old, new)`` lets an owner such
as :class:`autopilot_bridge.runner.Runner` watch the new socket.  Frames sent while the
connection is down are dropped, as on a lossy link.
"""
from __future__ import annotations

import select
import socket
import time
from typing import Callable

TCP_RECONNECT_S = 1.0                           # wait between TCP reconnect attempts


class TcpReconnect:
    """Uses the owner's ``sock``, ``ep`` and ``closed``; its own state (:data:`STATE`, set
    by :meth:`_tcp_init`) is ``_tcp_buf``, ``_tcp_state`` ("up", "waiting",
    "connecting"), ``_next_reconnect``, ``reconnects`` and ``on_socket_change``."""

    __slots__ = ()
    STATE = ("_tcp_buf", "_tcp_state", "_next_reconnect", "reconnects", "on_socket_change")

    def _tcp_init(self) -> None:
        self._tcp_buf = b""
        self._tcp_state = "up"
        self._next_reconnect = 0.0
        self.reconnects = 0
        self.on_socket_change: Callable[[socket.socket, socket.socket], None] | None = None

    def _swap_socket(self, new: socket.socket) -> None:
        old = self.sock
        if self.on_socket_change is not None:
            self.on_socket_change(old, new)      # e.g. a Runner re-registers its selector
        self.sock = new
        try:
            old.close()
        except OSError:
            pass

    def _tcp_lost(self) -> None:
        """The TCP connection dropped: park on a socket that is never readable, retry soon."""
        if self._tcp_state == "waiting" or self.closed:
            return
        self._tcp_state = "waiting"
        self._tcp_buf = b""
        self._next_reconnect = time.monotonic() + TCP_RECONNECT_S
        park = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        park.setblocking(False)
        self._swap_socket(park)

    def _tcp_service(self, now: float) -> None:
        if self._tcp_state == "waiting" and now >= self._next_reconnect:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setblocking(False)
            s.connect_ex((self.ep.host, self.ep.port))
            self._swap_socket(s)
            self._tcp_state = "connecting"
            self._next_reconnect = now + TCP_RECONNECT_S
        elif self._tcp_state == "connecting":
            _, w, _ = select.select([], [self.sock], [], 0)
            if w:
                err = self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
                if err == 0:
                    self._tcp_state = "up"
                    self.reconnects += 1
                    return
                self._tcp_state = "up"           # so that _tcp_lost parks and retries
                self._tcp_lost()
            elif now >= self._next_reconnect:
                self._tcp_state = "up"
                self._tcp_lost()

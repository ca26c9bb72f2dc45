"""Replay a run's recorded outgoing MAVLink on the wire, at the recorded timing (scaled).

Each vehicle's frames leave from its own UDP socket bound to ``host:base_port + sysid - 1``
(like the live SITL's per-vehicle endpoints) and go to the GCS address, so a ground station
sees the fleet fly again.
"""
from __future__ import annotations

import socket
import time
from typing import Callable

from logs.tlog import iter_frames, pick_link, select_channels


def parse_udp(addr: str) -> tuple[str, int]:
    """``udp:HOST:PORT`` (or ``udpout:``/``HOST:PORT``) → (host, port)."""
    s = addr
    for prefix in ("udpout:", "udp:"):
        if s.startswith(prefix):
            s = s[len(prefix):]
            break
    host, sep, port = s.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise ValueError(f"bad UDP address {addr!r} (expected udp:HOST:PORT)")
    if not 0 < int(port) < 65536:
        raise ValueError(f"bad UDP address {addr!r}: port must be 1 … 65535")
    try:                                   # an unknown host fails here, not at the first send
        socket.getaddrinfo(host, int(port), socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        raise ValueError(f"bad UDP address {addr!r}: cannot resolve {host!r} ({exc.strerror})") from None
    return host, int(port)


def parse_vehicles(text: str | None) -> list[int] | None:
    """``1,2,5-7`` → [1, 2, 5, 6, 7] (sysids); None → all."""
    if not text:
        return None
    out: list[int] = []
    try:
        for part in text.split(","):
            a, _, b = part.strip().partition("-")
            out.extend(range(int(a), int(b or a) + 1))
    except ValueError:
        raise ValueError(f"bad vehicle list {text!r} (expected e.g. 1,2,5-7)") from None
    if any(v < 1 for v in out):
        raise ValueError("vehicle ids are MAVLink sysids, starting at 1")
    return out


def replay(path: str, *, gcs: str = "udp:127.0.0.1:14550", speed: float = 1.0,
           vehicles: list[int] | None = None, base_port: int = 14580,
           bind_host: str = "127.0.0.1", links: tuple[str, ...] | None = None,
           on_frame: Callable[[int, float, bytes], None] | None = None) -> dict[int, int]:
    """Send the recorded outgoing frames; returns frames sent per sysid.

    ``links`` default: the gcs link if it was recorded, else offboard (per vehicle)."""
    if not speed > 0:
        raise ValueError("speed must be > 0")
    dest = parse_udp(gcs)
    chans = select_channels(path, vehicles, ("offboard", "gcs", "radio"), ("out",))
    if vehicles is not None:                  # a sysid the log never had is a typo, not silence
        absent = sorted(set(vehicles) - {int(c["metadata"]["sysid"]) for c in chans.values()})
        if absent:
            raise ValueError(f"{path}: no recorded outgoing MAVLink for vehicle "
                             f"{', '.join(map(str, absent))} (--vehicles are sysids 1 … N)")
    if links is None:
        by_vehicle: dict[int, set[str]] = {}
        for ch in chans.values():
            by_vehicle.setdefault(int(ch["metadata"]["sysid"]), set()).add(ch["metadata"]["link"])
        pick = {v: pick_link(ls) for v, ls in by_vehicle.items()}
        chans = {k: c for k, c in chans.items()
                 if c["metadata"]["link"] == pick[int(c["metadata"]["sysid"])]}
    else:
        chans = {k: c for k, c in chans.items() if c["metadata"]["link"] in links}
    if not chans:
        raise ValueError(f"{path}: no recorded outgoing MAVLink for the selected vehicles")
    sysid_of = {k: int(c["metadata"]["sysid"]) for k, c in chans.items()}
    socks: dict[int, socket.socket] = {}
    sent: dict[int, int] = {}
    try:
        for sysid in sorted(set(sysid_of.values())):
            if base_port + sysid - 1 > 65535:
                raise ValueError(f"--base-port {base_port}: vehicle {sysid} would need port "
                                 f"{base_port + sysid - 1} (> 65535)")
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                s.bind((bind_host, base_port + sysid - 1))
            except OSError as exc:
                s.close()
                raise ValueError(f"cannot bind {bind_host}:{base_port + sysid - 1} "
                                 f"for vehicle {sysid}: {exc.strerror}") from None
            socks[sysid] = s
            sent[sysid] = 0
        t_first: int | None = None
        wall0 = time.monotonic()
        for log_time, ch, frame in iter_frames(path, set(chans)):
            if t_first is None:
                t_first = log_time
            due = wall0 + (log_time - t_first) / 1e9 / speed
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            sysid = sysid_of[ch]
            socks[sysid].sendto(frame, dest)
            sent[sysid] += 1
            if on_frame is not None:
                on_frame(sysid, (log_time - t_first) / 1e9, frame)
    finally:
        for s in socks.values():
            s.close()
    return sent

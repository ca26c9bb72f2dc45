"""Replay a run's recorded outgoing MAVLink on the wire, at the recorded timing (scaled).

Each vehicle's frames leave from its own UDP socket bound to ``host:base_port + number - 1``
(like the live SITL's per-vehicle endpoints) and go to the GCS address, so a ground station
sees the fleet fly again; past 250 vehicles, port group g goes to the GCS port + g, as live
(:mod:`logs.identity`).  "sysid" in this module's names is the vehicle number, which is
the system id up to 250 vehicles.  An ``augment`` may rewrite the stream first:
`uavtraffic replay` passes the SITL's (``sitl.gcs_replay``), which adds the GCS telemetry a
recorded offboard link lacks; this package stays free of the SITL.
"""
from __future__ import annotations

import socket
import time
from typing import Callable, Iterator

from logs.identity import group_of
from logs.tlog import iter_frames, pick_link, select_channels, vehicle_number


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


Frames = Iterator[tuple[int, int, bytes]]          # (log_time_ns, sysid, frame), in time order
# (path, recorded frames, their channel → sysid) → (sysids to send for, frames to send)
Augment = Callable[[str, Frames, dict[int, int]], tuple[set[int], Frames]]


def recorded_channels(path: str, vehicles: list[int] | None = None,
                      links: tuple[str, ...] | None = None, *,
                      allow_none: bool = False) -> dict[int, int]:
    """Outgoing MAVLink channels to replay: channel id → sysid.  ``links`` default: per
    vehicle, the gcs link if it was recorded, else offboard.  ``allow_none``: a log without
    MAVLink (``sim``) gives {} instead of an error."""
    chans = select_channels(path, vehicles, ("offboard", "gcs", "radio"), ("out",))
    if vehicles is not None and chans:       # a sysid the log never had is a typo, not silence
        absent = sorted(set(vehicles) - {vehicle_number(c["metadata"]) for c in chans.values()})
        if absent:
            raise ValueError(f"{path}: no recorded outgoing MAVLink for vehicle "
                             f"{', '.join(map(str, absent))} (--vehicles are sysids 1 … N)")
    if links is None:
        by_vehicle: dict[int, set[str]] = {}
        for ch in chans.values():
            by_vehicle.setdefault(vehicle_number(ch["metadata"]), set()).add(ch["metadata"]["link"])
        pick = {v: pick_link(ls) for v, ls in by_vehicle.items()}
        chans = {k: c for k, c in chans.items()
                 if c["metadata"]["link"] == pick[vehicle_number(c["metadata"])]}
    else:
        chans = {k: c for k, c in chans.items() if c["metadata"]["link"] in links}
    if not chans and not allow_none:
        raise ValueError(f"{path}: no recorded outgoing MAVLink for the selected vehicles")
    return {k: vehicle_number(c["metadata"]) for k, c in chans.items()}


def recorded_frames(path: str, sysid_of: dict[int, int]) -> Frames:
    """(log_time_ns, sysid, frame) of the given channels in recorded order."""
    if not sysid_of:
        return iter(())
    return ((t, sysid_of[ch], f) for t, ch, f in iter_frames(path, set(sysid_of)))


def _open_sockets(sysids: set[int], base_port: int, bind_host: str) -> dict[int, socket.socket]:
    socks: dict[int, socket.socket] = {}
    try:
        for sysid in sorted(sysids):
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
    except BaseException:
        for s in socks.values():
            s.close()
        raise
    return socks


def replay(path: str, *, gcs: str = "udp:127.0.0.1:14550", speed: float = 1.0,
           vehicles: list[int] | None = None, base_port: int = 14580,
           bind_host: str = "127.0.0.1", links: tuple[str, ...] | None = None,
           on_frame: Callable[[int, float, bytes], None] | None = None,
           augment: Augment | None = None) -> dict[int, int]:
    """Send the recorded outgoing frames; returns frames sent per sysid.

    ``links`` default: the gcs link if it was recorded, else offboard (per vehicle).
    ``augment`` rewrites the stream before it is sent (the CLI passes the SITL's GCS-stream
    builder, which adds what a ground station needs and the recorded link lacks)."""
    if not speed > 0:
        raise ValueError("speed must be > 0")
    dest = parse_udp(gcs)
    sysid_of = recorded_channels(path, vehicles, links, allow_none=augment is not None)
    frames = recorded_frames(path, sysid_of)
    sysids = set(sysid_of.values())
    if augment is not None:
        sysids, frames = augment(path, frames, sysid_of)
    if not sysids:
        raise ValueError(f"{path}: nothing to replay for the selected vehicles")
    socks = _open_sockets(sysids, base_port, bind_host)
    sent = {sysid: 0 for sysid in socks}
    try:
        t_first: int | None = None
        wall0 = time.monotonic()
        for log_time, sysid, frame in frames:
            if t_first is None:
                t_first = log_time
            due = wall0 + (log_time - t_first) / 1e9 / speed
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            socks[sysid].sendto(frame, (dest[0], dest[1] + group_of(sysid - 1)))
            sent[sysid] += 1
            if on_frame is not None:
                on_frame(sysid, (log_time - t_first) / 1e9, frame)
    finally:
        for s in socks.values():
            s.close()
    return sent

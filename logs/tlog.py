"""Raw MAVLink out of a run log: frame splitting, per-vehicle iteration, .tlog export.

A ``mavlink`` message holds one or more complete MAVLink 1/2 frames recorded at the same
log_time on one channel (``/mavlink/v{sysid}/{link}/{in|out}``).
"""
from __future__ import annotations

import os
import struct
from typing import Iterator

from logs.info import mavlink_channels
from logs.reader import chunk_records, messages_of, scan

_TLOG_STAMP = struct.Struct(">Q")


def split_frames(buf: bytes) -> list[bytes]:
    """Split concatenated MAVLink frames (v1 0xFE, v2 0xFD incl. signature)."""
    out, pos, n = [], 0, len(buf)
    while pos < n:
        stx = buf[pos]
        if stx == 0xFD and pos + 10 <= n:
            size = 12 + buf[pos + 1] + (13 if buf[pos + 2] & 0x01 else 0)
        elif stx == 0xFE and pos + 6 <= n:
            size = 8 + buf[pos + 1]
        else:
            out.append(buf[pos:])           # not framed: keep the bytes as they are
            break
        out.append(buf[pos:pos + size])
        pos += size
    return out


def select_channels(path: str, vehicles: list[int] | None, links: tuple[str, ...],
                    directions: tuple[str, ...]) -> dict[int, dict]:
    """MAVLink channels of the given sysids (None = all) on the given links/directions."""
    out = {}
    for cid, ch in mavlink_channels(path).items():
        md = ch["metadata"]
        if vehicles is not None and int(md.get("sysid", -1)) not in vehicles:
            continue
        if md.get("link") in links and md.get("direction") in directions:
            out[cid] = ch
    return out


def iter_frames(path: str, channel_ids: set[int]) -> Iterator[tuple[int, int, bytes]]:
    """(log_time_ns, channel id, frame) in recorded order; tolerates truncated files."""
    sc, mm = scan(path)
    try:
        for c in sc.chunks:
            if c.index_complete and not any(ch in c.index for ch in channel_ids):
                continue
            data = chunk_records(mm, c, sc.path)
            for ch, log_time, payload in messages_of(mm, c, data, channel_ids):
                for frame in split_frames(payload):
                    yield log_time, ch, frame
    finally:
        mm.close()


def default_link(path: str, sysid: int) -> str:
    """The link a ground station would have seen: gcs if recorded, else offboard/radio."""
    present = {ch["metadata"].get("link")
               for ch in select_channels(path, [sysid], ("offboard", "gcs", "radio"),
                                         ("in", "out")).values()}
    for link in ("gcs", "offboard", "radio"):
        if link in present:
            return link
    raise ValueError(f"{path}: no MAVLink frames recorded for vehicle {sysid}")


def export_tlog(path: str, sysid: int, out: str | os.PathLike, link: str | None = None
                ) -> tuple[int, str]:
    """Write one vehicle's link (both directions) as a .tlog (8-byte big-endian µs unix
    timestamp + frame).  Returns (frames written, link)."""
    link = link or default_link(path, sysid)
    chans = select_channels(path, [sysid], (link,), ("in", "out"))
    if not chans:
        raise ValueError(f"{path}: no MAVLink frames for vehicle {sysid} on link {link!r}")
    count = 0
    with open(out, "wb") as f:
        for log_time, _, frame in iter_frames(path, set(chans)):
            f.write(_TLOG_STAMP.pack(log_time // 1000))
            f.write(frame)
            count += 1
    return count, link


__all__ = ["split_frames", "select_channels", "iter_frames", "export_tlog"]

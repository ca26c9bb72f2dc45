"""Raw MAVLink out of a run log: per-vehicle iteration, .tlog export.

A ``mavlink`` message holds one or more complete MAVLink 1/2 frames recorded at the same
log_time on one channel (``/mavlink/v{sysid}/{link}/{in|out}``); they are split by the
same scanner the SITL and the companions use (:func:`logs.framescan.scan_frames`).
"""
from __future__ import annotations

import os
import struct
from typing import Iterator

from logs.framescan import scan_frames
from logs.info import mavlink_channels
from logs.reader import iter_messages, scan_summary

_TLOG_STAMP = struct.Struct(">Q")


def vehicle_number(metadata: dict) -> int:
    """A MAVLink channel's vehicle number (1 … N; the sysid up to 250 vehicles, and in logs
    written before vehicles had a number of their own)."""
    v = metadata.get("vehicle")
    return int(v) + 1 if v is not None else int(metadata.get("sysid", -1))


def select_channels(path: str, vehicles: list[int] | None, links: tuple[str, ...] | None,
                    directions: tuple[str, ...]) -> dict[int, dict]:
    """MAVLink channels of the given sysids (None = all) on the given links (None = all)
    and directions."""
    out = {}
    for cid, ch in mavlink_channels(path).items():
        md = ch["metadata"]
        if vehicles is not None and vehicle_number(md) not in vehicles:
            continue
        if (links is None or md.get("link") in links) and md.get("direction") in directions:
            out[cid] = ch
    return out


def iter_frames(path: str, channel_ids: set[int]) -> Iterator[tuple[int, int, bytes]]:
    """(log_time_ns, channel id, frame) in recorded order; tolerates truncated files."""
    sc, mm = scan_summary(path, channel_ids=channel_ids)
    try:
        for ch, log_time, payload in iter_messages(sc, mm, channel_ids):
            for frame in scan_frames(payload, mavlink1=True).frames:
                yield log_time, ch, frame.raw
    finally:
        mm.close()


def pick_link(present) -> str:
    """The link a ground station would have seen among ``present``: gcs if recorded, else
    offboard."""
    return "gcs" if "gcs" in present else "offboard"


def export_tlog(path: str, sysid: int, out: str | os.PathLike, link: str | None = None
                ) -> tuple[int, str]:
    """Write one vehicle's link (both directions) as a .tlog (8-byte big-endian µs unix
    timestamp + frame).  Returns (frames written, link)."""
    every = select_channels(path, [sysid], None, ("in", "out"))
    if not link:
        present = {ch["metadata"].get("link") for ch in every.values()}
        if present & {"gcs", "offboard"}:
            link = pick_link(present)
        elif "radio" in present:
            link = "radio"
        else:
            raise ValueError(f"{path}: no MAVLink frames recorded for vehicle {sysid}")
    chans = {k: ch for k, ch in every.items() if ch["metadata"].get("link") == link}
    if not chans:
        raise ValueError(f"{path}: no MAVLink frames for vehicle {sysid} on link {link!r}")
    count = 0
    with open(out, "wb") as f:
        for log_time, _, frame in iter_frames(path, set(chans)):
            f.write(_TLOG_STAMP.pack(log_time // 1000))
            f.write(frame)
            count += 1
    return count, link


__all__ = ["vehicle_number", "select_channels", "iter_frames", "pick_link", "export_tlog"]

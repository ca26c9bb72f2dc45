"""MAVLink 2 framing primitives shared by the SITL (:mod:`sitl.mavwire`) and companions
(:mod:`autopilot_bridge.wire`): the CRC, header constants, signing and frame packing.

The CRC is CRC-16/MCRF4XX over the frame after the magic byte, then the message's
crc_extra byte, computed by ``fastcrc`` (the accelerator pymavlink itself uses) with a
pure-Python fallback.

Signing follows the MAVLink 2 spec: signature = link_id(1) | timestamp(6, 10 µs since
2015-01-01) | sha256(key | frame-up-to-crc | link_id | timestamp)[:6]; a stream
(link_id, sysid, compid) must use increasing timestamps, and a new stream may not be more
than one minute behind our clock.  The spec lets a receiver adopt the newest timestamp it
accepted (pymavlink does, without limit); a frame signed one minute or more AHEAD of our
clock is refused here instead (``check`` answers ``future_timestamp``) and never adopted, so
one frame stamped near 2^48 cannot push the outgoing timestamps past the 48-bit field.
Outgoing timestamps saturate at 2^48 - 1 in any case.
"""
from __future__ import annotations

import hashlib
import struct
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mav

try:
    from fastcrc.crc16 import mcrf4xx
except ImportError:  # pragma: no cover - pure-Python fallback
    def mcrf4xx(data: bytes, initial: int | None = None) -> int:
        """CRC-16/MCRF4XX of ``data`` (same signature as ``fastcrc.crc16.mcrf4xx``)."""
        acc = 0xFFFF if initial is None else initial
        for b in data:
            t = b ^ (acc & 0xFF)
            t = (t ^ (t << 4)) & 0xFF
            acc = (acc >> 8) ^ (t << 8) ^ (t << 3) ^ (t >> 4)
        return acc & 0xFFFF

STX2 = 0xFD
STX1 = 0xFE
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
HDR = struct.Struct("<BBBBBBBHB")   # stx len incompat compat seq sys comp msgid(lo16, hi8)
CRC = struct.Struct("<H")
TS48 = struct.Struct("<IH")
EPOCH_2015 = 1420070400.0           # MAVLink signing timestamp origin
TS_MAX = (1 << 48) - 1              # the 48-bit field's largest value
TS_AHEAD_MAX = 6_000_000            # 60 s in 10 us units: the most a frame may lead our clock
CRC_EXTRA: dict[int, int] = {i: c.crc_extra for i, c in mav.mavlink_map.items()}
FULL_LEN: dict[int, int] = {i: c.unpacker.size for i, c in mav.mavlink_map.items()}
PACKERS: dict[int, struct.Struct] = {i: c.unpacker for i, c in mav.mavlink_map.items()}
EXTRA_BYTE: list[bytes] = [bytes((i,)) for i in range(256)]


def crc16(data: bytes | memoryview, extra: int) -> int:
    """MAVLink CRC of ``data`` (frame bytes after the magic) then the crc_extra byte."""
    return mcrf4xx(EXTRA_BYTE[extra], mcrf4xx(data))


def crc_ok(data: bytes, body_end: int, extra: int, start: int = 0) -> bool:
    """Check the CRC of the frame at ``data[start:]`` whose CRC starts at ``body_end``."""
    crc = data[body_end] | (data[body_end + 1] << 8)
    return crc16(data[start + 1:body_end], extra) == crc


def signing_now() -> int:
    """MAVLink signing timestamp: 10 µs units since 2015-01-01 00:00:00 UTC."""
    return int((time.time() - EPOCH_2015) * 1e5)


@dataclass
class Signer:
    """Secret key and timestamp state of one signing source (may be shared by links)."""

    key: bytes
    ts: int = 0
    streams: dict = field(default_factory=dict)

    def next_ts(self) -> int:
        """A signing timestamp, increasing and never behind the clock (saturates at TS_MAX)."""
        self.ts = min(max(self.ts + 1, signing_now()), TS_MAX)
        return self.ts

    def sign(self, frame: bytes, link_id: int) -> bytes:
        """``frame`` (with its CRC) followed by its 13-byte signature block."""
        ts = self.next_ts()
        tail = EXTRA_BYTE[link_id] + TS48.pack(ts & 0xFFFFFFFF, ts >> 32)
        return frame + tail + hashlib.sha256(self.key + frame + tail).digest()[:6]

    def check(self, frame: bytes, sysid: int, compid: int) -> str | None:
        """Check the 13-byte signature block at the end of ``frame`` (spec rules, plus the
        future bound): None if good, else ``bad_signature`` or ``future_timestamp``."""
        link_id = frame[-13]
        lo, hi = TS48.unpack_from(frame, len(frame) - 12)
        ts = lo | (hi << 32)
        key = (link_id, sysid, compid)
        last = self.streams.get(key)
        if last is not None and ts <= last:
            return "bad_signature"
        now = max(self.ts, signing_now())
        if last is None and ts + 6_000_000 < now:
            return "bad_signature"
        if hashlib.sha256(self.key + frame[:-6]).digest()[:6] != frame[-6:]:
            return "bad_signature"
        if ts > signing_now() + TS_AHEAD_MAX:
            return "future_timestamp"       # signed with our key, but far ahead: not adopted
        self.streams[key] = ts
        self.ts = max(self.ts, ts)
        return None

    def verify(self, frame: bytes, sysid: int, compid: int) -> bool:
        """True if ``frame``'s signature is good (see :meth:`check`)."""
        return self.check(frame, sysid, compid) is None


class FrameTx:
    """Packs outgoing MAVLink 2 frames of one source: sequence numbers, optional signing."""

    __slots__ = ("sysid", "compid", "seq", "signer", "link_id")

    def __init__(self, sysid: int, compid: int, signer: Signer | None = None,
                 link_id: int = 0) -> None:
        self.sysid, self.compid, self.seq = sysid, compid, 0
        self.signer, self.link_id = signer, link_id

    def frame(self, msgid: int, payload: bytes) -> bytes:
        """One frame (trailing zeros of the payload truncated, as MAVLink 2 asks)."""
        p = payload.rstrip(b"\0") or b"\0"
        signer = self.signer
        hdr = HDR.pack(STX2, len(p), IFLAG_SIGNED if signer is not None else 0, 0, self.seq,
                       self.sysid, self.compid, msgid & 0xFFFF, msgid >> 16)
        self.seq = (self.seq + 1) & 0xFF
        body = hdr + p
        out = body + CRC.pack(crc16(body[1:], CRC_EXTRA[msgid]))
        if signer is not None:
            out = signer.sign(out, self.link_id)
        return out


def parse_signing_key(text: str | None) -> bytes | None:
    """A 32-byte MAVLink 2 signing key from 64 hex digits (None stays None)."""
    if text is None:
        return None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise ValueError("signing key must be 64 hex digits") from None
    if len(key) != 32:
        raise ValueError("signing key must be 64 hex digits (32 bytes)")
    return key

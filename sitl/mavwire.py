"""Fast MAVLink 2 framing for the SITL hot path.

Outgoing frames are packed with :mod:`struct` and checksummed with ``fastcrc`` (the
accelerator pymavlink itself uses); incoming datagrams are split and validated here
(magic, length, CRC with crc_extra, optional signature) so that only good frames reach
pymavlink's decoder, and the hot messages (SET_POSITION_TARGET_LOCAL_NED, UTM_GLOBAL_POSITION)
are unpacked directly.  One UDP datagram may carry several frames, as PX4 sends them.

Signing follows the MAVLink 2 spec: signature = link_id(1) | timestamp(6, 10 µs since
2015-01-01) | sha256(key | frame-up-to-crc | link_id | timestamp)[:6]; a stream
(link_id, sysid, compid) must use increasing timestamps, and a new stream may not be more
than one minute behind our clock.
"""
from __future__ import annotations

import hashlib
import struct
import time
from dataclasses import dataclass, field
from typing import Callable

from pymavlink.dialects.v20 import common as mav

try:
    from fastcrc.crc16 import mcrf4xx as _crc
except ImportError:  # pragma: no cover - pymavlink's pure-Python fallback
    def _crc(data: bytes, initial: int | None = None) -> int:
        acc = 0xFFFF if initial is None else initial
        for b in data:
            t = b ^ (acc & 0xFF)
            t = (t ^ (t << 4)) & 0xFF
            acc = (acc >> 8) ^ (t << 8) ^ (t << 3) ^ (t >> 4)
        return acc & 0xFFFF

STX2 = 0xFD
STX1 = 0xFE
IFLAG_SIGNED = 0x01
HDR = struct.Struct("<BBBBBBBHB")
CRC = struct.Struct("<H")
TS48 = struct.Struct("<IH")
EPOCH_2015 = 1420070400.0
CRC_EXTRA: dict[int, int] = {i: c.crc_extra for i, c in mav.mavlink_map.items()}
FULL_LEN: dict[int, int] = {i: c.unpacker.size for i, c in mav.mavlink_map.items()}
PACKERS: dict[int, struct.Struct] = {i: c.unpacker for i, c in mav.mavlink_map.items()}

# the two hot incoming messages, unpacked without pymavlink
SPT = mav.MAVLink_set_position_target_local_ned_message.unpacker   # SET_POSITION_TARGET_LOCAL_NED
UTM = mav.MAVLink_utm_global_position_message.unpacker              # UTM_GLOBAL_POSITION
MSG_SPT = 84
MSG_UTM = 340
REJECT_KINDS = ("garbage", "truncated", "crc", "mavlink1", "unknown_msg", "unsigned",
                "bad_signature", "wrong_target", "bad_setpoint", "bad_command")


def signing_now() -> int:
    """MAVLink signing timestamp: 10 µs units since 2015-01-01 00:00:00 UTC."""
    return int((time.time() - EPOCH_2015) * 1e5)


def crc_ok(frame: memoryview | bytes, body_end: int, msgid: int) -> bool:
    """Check the X.25 CRC of a frame whose CRC starts at ``body_end``."""
    c = _crc(bytes([CRC_EXTRA[msgid]]), _crc(frame[1:body_end]))
    return c == frame[body_end] | (frame[body_end + 1] << 8)


@dataclass
class Signer:
    """Secret key and timestamp state of one vehicle (shared by its links)."""

    key: bytes
    ts: int = 0
    streams: dict = field(default_factory=dict)

    def next_ts(self) -> int:
        self.ts = max(self.ts + 1, signing_now())
        return self.ts

    def sign(self, frame: bytes, link_id: int) -> bytes:
        ts = self.next_ts()
        tail = bytes([link_id]) + TS48.pack(ts & 0xFFFFFFFF, ts >> 32)
        return frame + tail + hashlib.sha256(self.key + frame + tail).digest()[:6]

    def verify(self, frame: bytes, sysid: int, compid: int) -> bool:
        """Check the 13-byte signature block at the end of ``frame`` (spec rules)."""
        link_id = frame[-13]
        lo, hi = TS48.unpack_from(frame, len(frame) - 12)
        ts = lo | (hi << 32)
        key = (link_id, sysid, compid)
        last = self.streams.get(key)
        if last is not None and ts <= last:
            return False
        if last is None and ts + 6_000_000 < max(self.ts, signing_now()):
            return False
        if hashlib.sha256(self.key + frame[:-6]).digest()[:6] != frame[-6:]:
            return False
        self.streams[key] = ts
        self.ts = max(self.ts, ts)
        return True


class LinkTx:
    """Outgoing side of one link of one vehicle: sequence numbers and optional signing."""

    __slots__ = ("sysid", "compid", "seq", "signer", "link_id")

    def __init__(self, sysid: int, compid: int, signer: Signer | None, link_id: int) -> None:
        self.sysid, self.compid, self.seq = sysid, compid, 0
        self.signer, self.link_id = signer, link_id

    def frame(self, msgid: int, payload: bytes) -> bytes:
        """One MAVLink 2 frame (trailing zeros of the payload truncated, as the spec asks)."""
        p = payload.rstrip(b"\0") or b"\0"
        flags = IFLAG_SIGNED if self.signer is not None else 0
        hdr = HDR.pack(STX2, len(p), flags, 0, self.seq, self.sysid, self.compid,
                       msgid & 0xFFFF, msgid >> 16)
        self.seq = (self.seq + 1) & 0xFF
        body = hdr + p
        c = _crc(bytes([CRC_EXTRA[msgid]]), _crc(body[1:]))
        out = body + CRC.pack(c)
        if self.signer is not None:
            out = self.signer.sign(out, self.link_id)
        return out

    def pack(self, msgid: int, *fields) -> bytes:
        """Frame of message ``msgid`` from its fields in wire (pymavlink ``ordered_fieldnames``) order."""
        return self.frame(msgid, PACKERS[msgid].pack(*fields))


@dataclass(slots=True)
class Frame:
    """One validated incoming frame."""

    msgid: int
    sysid: int
    compid: int
    payload: bytes      # zero-padded to the message's full length
    raw: bytes          # the exact bytes received (for relays and logs)
    signed: bool


def split_frames(data: bytes, signer: Signer | None,
                 reject: Callable[[str], None]) -> list[Frame]:
    """Validate and split one datagram; every bad piece calls ``reject(kind)`` once."""
    out: list[Frame] = []
    n = len(data)
    pos = 0
    while pos < n:
        b = data[pos]
        if b != STX2:
            if b == STX1 and pos + 8 <= n:
                reject("mavlink1")
                pos += 8 + data[pos + 1]
                continue
            nxt = data.find(b"\xfd", pos + 1)
            reject("garbage")
            if nxt < 0:
                break
            pos = nxt
            continue
        if pos + 12 > n:
            reject("truncated")
            break
        plen = data[pos + 1]
        flags = data[pos + 2]
        if flags & ~IFLAG_SIGNED:
            reject("garbage")
            nxt = data.find(b"\xfd", pos + 1)
            if nxt < 0:
                break
            pos = nxt
            continue
        signed = bool(flags & IFLAG_SIGNED)
        end = pos + 12 + plen + (13 if signed else 0)
        if end > n:
            reject("truncated")
            break
        msgid = data[pos + 7] | (data[pos + 8] << 8) | (data[pos + 9] << 16)
        extra = CRC_EXTRA.get(msgid)
        if extra is None:
            reject("unknown_msg")
            pos = end
            continue
        body_end = pos + 10 + plen
        c = _crc(bytes([extra]), _crc(data[pos + 1:body_end]))
        if c != data[body_end] | (data[body_end + 1] << 8):
            reject("crc")
            nxt = data.find(b"\xfd", pos + 1)
            if nxt < 0:
                break
            pos = nxt
            continue
        raw = data[pos:end]
        sysid, compid = data[pos + 5], data[pos + 6]
        if signer is not None:
            if not signed:
                reject("unsigned")
                pos = end
                continue
            if not signer.verify(raw, sysid, compid):
                reject("bad_signature")
                pos = end
                continue
        full = FULL_LEN[msgid]
        payload = data[pos + 10:body_end]
        if plen < full:
            payload = payload + bytes(full - plen)
        elif plen > full:
            payload = payload[:full]
        out.append(Frame(msgid, sysid, compid, payload, raw, signed))
        pos = end
    return out


_DECODER = mav.MAVLink(None)


def decode(frame: Frame) -> mav.MAVLink_message:
    """Full pymavlink decode of a validated frame (used for the low-rate messages)."""
    return _DECODER.decode(bytearray(frame.raw))

"""Fast MAVLink 2 framing for the SITL hot path.

Outgoing frames are packed with :mod:`struct` and checksummed with ``fastcrc`` (the
accelerator pymavlink itself uses); incoming datagrams are split and validated here
(magic, length, CRC with crc_extra, optional signature) so that only good frames reach
pymavlink's decoder, and the hot messages (SET_POSITION_TARGET_LOCAL_NED, UTM_GLOBAL_POSITION)
are unpacked directly.  One UDP datagram may carry several frames, as PX4 sends them.

Framing primitives (CRC, header constants, signing, packing) live in :mod:`sitl.mavframe`;
``PACKERS``, ``Signer`` and ``FrameTx`` are re-exported here for the server.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from pymavlink.dialects.v20 import common as mav

from sitl.mavframe import (CRC_EXTRA, FULL_LEN, IFLAG_SIGNED, PACKERS, STX1, STX2, FrameTx,
                           Signer, crc_ok)

__all__ = ["PACKERS", "Signer", "FrameTx", "Frame", "split_frames", "split_limited", "decode", "SPT", "UTM",
           "MSG_SPT", "MSG_UTM", "REJECT_KINDS"]

# the two hot incoming messages, unpacked without pymavlink
SPT = mav.MAVLink_set_position_target_local_ned_message.unpacker   # SET_POSITION_TARGET_LOCAL_NED
UTM = mav.MAVLink_utm_global_position_message.unpacker              # UTM_GLOBAL_POSITION
MSG_SPT = 84
MSG_UTM = 340
REJECT_KINDS = ("garbage", "truncated", "crc", "mavlink1", "unknown_msg", "unsigned",
                "bad_signature", "future_timestamp", "wrong_target", "bad_setpoint", "bad_command")


@dataclass(slots=True)
class Frame:
    """One validated incoming frame."""

    msgid: int
    sysid: int
    compid: int
    payload: bytes      # zero-padded to the message's full length
    raw: bytes          # the exact bytes received (for relays and logs)


def split_frames(data: bytes, signer: Signer | None,
                 reject: Callable[[str], None]) -> list[Frame]:
    """Validate and split one datagram; every bad piece calls ``reject(kind)`` once."""
    return split_limited(data, signer, reject)[0]


def split_limited(data: bytes, signer: Signer | None, reject: Callable[[str], None],
                  limit: int = 1 << 62) -> tuple[list[Frame], int]:
    """:func:`split_frames` that stops once ``limit`` pieces (frames plus rejected
    pieces) were taken; returns the frames and the offset where it stopped."""
    out: list[Frame] = []
    n = len(data)
    pos = 0
    rejects = [0]
    _reject = reject

    def reject(kind: str) -> None:
        rejects[0] += 1
        _reject(kind)
    while pos < n:
        if len(out) + rejects[0] >= limit:
            return out, pos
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
        if not crc_ok(data, body_end, extra, pos):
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
            why = signer.check(raw, sysid, compid)
            if why is not None:
                reject(why)
                pos = end
                continue
        full = FULL_LEN[msgid]
        payload = data[pos + 10:body_end]
        if plen < full:
            payload = payload + bytes(full - plen)
        elif plen > full:
            payload = payload[:full]
        out.append(Frame(msgid, sysid, compid, payload, raw))
        pos = end
    return out, n


_DECODER = mav.MAVLink(None)


def decode(frame: Frame) -> mav.MAVLink_message:
    """Full pymavlink decode of a validated frame (used for the low-rate messages)."""
    return _DECODER.decode(bytearray(frame.raw))

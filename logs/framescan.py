"""The one MAVLink frame scanner, for the SITL (:mod:`sitl.server`) and the companions
(:mod:`autopilot_bridge.link`): split a datagram (or a TCP read) into validated frames.

Per piece of input, in order:

- **junk** (no start byte here): ``garbage``, resync at the next 0xFD / 0xFE;
- **MAVLink 1** (0xFE): ``mavlink1`` and skipped by its length unless ``mavlink1=True``
  (companions accept it when unsigned, as mavutil does);
- **unknown incompatibility flags** (MAVLink 2): ``garbage``, resync;
- **truncated** (header or body past the end): ``truncated``, the scan stops there
  (:attr:`Scan.tail`: a TCP reader keeps these bytes for the next read);
- **not wanted** (``wanted`` given, id not in it): skipped by length, no CRC (cheap: a
  companion hears many frames it ignores); with ``wanted=None`` an id the dialect does not
  know is ``unknown_msg``;
- **bad CRC**: ``crc``, resync at the byte after its start (a corrupt length byte must not
  swallow the frames behind it);
- **signing** (``signer`` given): an unsigned frame is ``unsigned``, a bad signature is
  what :meth:`logs.mavframe.Signer.check` says (``bad_signature``, ``future_timestamp``).

Each bad piece calls ``reject(kind)`` once.  A good frame's payload is zero-padded to the
message's full length (MAVLink 2 truncates trailing zeros).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Container, NamedTuple

from logs.mavframe import (CRC_EXTRA, EXTRA_BYTE, FULL_LEN, IFLAG_SIGNED, SIGNATURE_LEN, STX1,
                           STX2, Signer, mcrf4xx)

__all__ = ["Frame", "Scan", "scan_frames", "REJECT_KINDS"]

REJECT_KINDS = ("garbage", "truncated", "crc", "mavlink1", "unknown_msg", "unsigned",
                "bad_signature", "future_timestamp")
NO_LIMIT = 1 << 62
_ZEROS = bytes(256)
_new = tuple.__new__


class Frame(NamedTuple):
    """One validated incoming frame (a named tuple: cheap to make, one per frame)."""

    msgid: int
    sysid: int
    compid: int
    payload: bytes      # zero-padded to the message's full length
    raw: bytes          # the exact bytes received (for relays and logs)


@dataclass(slots=True)
class Scan:
    """What :func:`scan_frames` found: the frames, where a piece limit stopped it
    (``len(data)`` if it did not) and where a truncated last frame starts (``len(data)``
    if none)."""

    frames: list[Frame]
    stop: int
    tail: int


def _ignore(kind: str) -> None:
    pass


def _resync(data: bytes, pos: int) -> int:
    """Offset of the next MAVLink 1/2 start byte after ``pos`` (−1 if none)."""
    j = data.find(b"\xfd", pos + 1)
    k = data.find(b"\xfe", pos + 1)
    return min(j, k) if j >= 0 and k >= 0 else max(j, k)


def scan_frames(data: bytes, signer: Signer | None = None,
                reject: Callable[[str], None] | None = None, *,
                wanted: Container[int] | None = None, mavlink1: bool = False,
                limit: int = NO_LIMIT, keep_raw: bool = True) -> Scan:
    """Validate and split ``data`` (rules in the module docstring); stop once ``limit``
    pieces (frames plus rejected pieces) were taken.  ``keep_raw=False`` leaves
    :attr:`Frame.raw` empty (a reader that only decodes saves the copy).

    One loop, no helper call per frame: a Python call costs ~0.15 µs of the ~1.8 µs a
    frame takes here (``python bench/frame_scan.py``)."""
    rej = reject or _ignore
    out: list[Frame] = []
    n = len(data)
    pos = 0
    pieces = 0
    while pos < n:
        if pieces >= limit:
            return Scan(out, pos, n)
        stx = data[pos]
        if stx != STX2 and stx != STX1:
            pieces += 1
            rej("garbage")
            pos = _resync(data, pos)
            if pos < 0:
                break
            continue
        v2 = stx == STX2
        hdr = 10 if v2 else 6
        if pos + hdr + 2 > n:
            pieces += 1
            rej("truncated")
            return Scan(out, n, pos)
        plen = data[pos + 1]
        signed = False
        if v2:
            flags = data[pos + 2]
            if flags & ~IFLAG_SIGNED:
                pieces += 1
                rej("garbage")
                pos = _resync(data, pos)
                if pos < 0:
                    break
                continue
            signed = bool(flags & IFLAG_SIGNED)
        end = pos + hdr + 2 + plen + (SIGNATURE_LEN if signed else 0)
        if end > n:
            pieces += 1
            rej("truncated")
            return Scan(out, n, pos)
        if not v2 and not mavlink1:
            pieces += 1
            rej("mavlink1")
            pos = end
            continue
        msgid = (data[pos + 7] | (data[pos + 8] << 8) | (data[pos + 9] << 16)) if v2 \
            else data[pos + 5]
        if wanted is not None and msgid not in wanted:
            pos = end
            continue
        extra = CRC_EXTRA.get(msgid)
        if extra is None:
            pieces += 1
            rej("unknown_msg")
            pos = end
            continue
        body_end = pos + hdr + plen
        if mcrf4xx(EXTRA_BYTE[extra], mcrf4xx(data[pos + 1:body_end])) != \
                data[body_end] | (data[body_end + 1] << 8):
            pieces += 1
            rej("crc")
            pos = _resync(data, pos)
            if pos < 0:
                break
            continue
        raw = data[pos:end] if keep_raw or signed and signer is not None else b""
        src = pos + 5 if v2 else pos + 3
        sysid, compid = data[src], data[src + 1]
        if signer is not None:
            why = signer.check(raw, sysid, compid) if signed else "unsigned"
            if why is not None:
                pieces += 1
                rej(why)
                pos = end
                continue
        full = FULL_LEN[msgid]
        if plen < full:
            payload = data[pos + hdr:body_end] + _ZEROS[:full - plen]
        else:
            payload = data[pos + hdr:pos + hdr + full]
        out.append(_new(Frame, (msgid, sysid, compid, payload, raw if keep_raw else b"")))
        pieces += 1
        pos = end
    return Scan(out, n, n)

"""MAVLink 2 framing for companions: scan datagrams, decode only the ids we use, pack
outgoing frames by hand (optionally signed).

pymavlink's parser decodes every message into an object (~10–20 µs each); a companion
hears dozens of relayed UTM frames per tick, so here a frame costs a header unpack, a CRC
and one ``struct.unpack_from`` of a wanted id.  The framing primitives (CRC, constants,
signing, packing) are shared with the SITL in :mod:`sitl.mavframe`.
Units on the wire are MAVLink's; conversion to SI happens in :mod:`autopilot_bridge.link`.
"""
from __future__ import annotations

import struct
from typing import Callable, Iterator

from pymavlink.dialects.v20 import common as mavlink

from sitl.mavframe import CRC_EXTRA as _ALL_CRC_EXTRA
from sitl.mavframe import IFLAG_SIGNED, SIGNATURE_LEN, FrameTx, Signer, crc16
from sitl.mavframe import STX1 as STX_V1
from sitl.mavframe import STX2 as STX_V2

# ids decoded by companions (others are skipped after the header)
HEARTBEAT, SYS_STATUS, SYSTEM_TIME = 0, 1, 2
LOCAL_POSITION_NED, COMMAND_LONG, COMMAND_ACK = 32, 76, 77
SET_POSITION_TARGET_LOCAL_NED, HOME_POSITION = 84, 242
STATUSTEXT, UTM_GLOBAL_POSITION = 253, 340

_MSG_CLASSES = {
    HEARTBEAT: mavlink.MAVLink_heartbeat_message,
    SYS_STATUS: mavlink.MAVLink_sys_status_message,
    SYSTEM_TIME: mavlink.MAVLink_system_time_message,
    LOCAL_POSITION_NED: mavlink.MAVLink_local_position_ned_message,
    COMMAND_LONG: mavlink.MAVLink_command_long_message,
    COMMAND_ACK: mavlink.MAVLink_command_ack_message,
    SET_POSITION_TARGET_LOCAL_NED: mavlink.MAVLink_set_position_target_local_ned_message,
    HOME_POSITION: mavlink.MAVLink_home_position_message,
    STATUSTEXT: mavlink.MAVLink_statustext_message,
    UTM_GLOBAL_POSITION: mavlink.MAVLink_utm_global_position_message,
}
CRC_EXTRA = {i: _ALL_CRC_EXTRA[i] for i in _MSG_CLASSES}
# payload layouts in wire order (same as pymavlink's; UTM's uas_id kept as one bytes field)
STRUCTS = {i: c.unpacker for i, c in _MSG_CLASSES.items()}
STRUCTS[UTM_GLOBAL_POSITION] = struct.Struct("<QiiiiiiihhhHHHH18sBB")
STRUCTS[SYS_STATUS] = struct.Struct("<IIIHHhHHHHHHb")     # base fields only
STRUCTS[HOME_POSITION] = struct.Struct("<iiifff4ffff")    # without time_usec extension
STRUCTS[STATUSTEXT] = struct.Struct("<B50s")
_ZEROS = bytes(256)


def _next_start(buf: bytes, i: int) -> int:
    """Index of the next MAVLink 1/2 start byte after ``i`` (−1 if none): resync on junk."""
    j = buf.find(b"\xfd", i + 1)
    k = buf.find(b"\xfe", i + 1)
    return min(j, k) if j >= 0 and k >= 0 else max(j, k)


def _frame_end(buf: bytes, i: int, n: int) -> int:
    """End offset of the frame starting at ``i`` (> n: truncated; −1: header incomplete)."""
    if buf[i] == STX_V2:
        if i + 12 > n:
            return -1
        return i + 12 + buf[i + 1] + (SIGNATURE_LEN if buf[i + 2] & IFLAG_SIGNED else 0)
    return -1 if i + 8 > n else i + 8 + buf[i + 1]


def iter_frames(buf: bytes, wanted: dict[int, struct.Struct], signer: Signer | None = None,
                reject: Callable[[str], None] | None = None
                ) -> Iterator[tuple[int, int, int, tuple]]:
    """Yield (msgid, sysid, compid, fields) for each valid frame of a wanted id in ``buf``.

    Frames with a bad CRC or unknown ids are skipped; a datagram may hold several frames.
    With a ``signer`` (the link's key), a wanted frame must be MAVLink 2, signed, and its
    signature must verify (MAVLink 2 signing rules); others call ``reject("unsigned")`` or
    ``reject("bad_signature")`` and are dropped.  Without one, MAVLink 1 is accepted too.
    """
    n = len(buf)
    i = 0
    while i < n:
        stx = buf[i]
        if stx != STX_V2 and stx != STX_V1:
            i = _next_start(buf, i)
            if i < 0:
                return
            continue
        end = _frame_end(buf, i, n)
        if end < 0 or end > n:
            return
        if stx == STX_V2:
            hdr, src = 10, i + 5
            msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
        else:
            hdr, src = 6, i + 3
            msgid = buf[i + 5]
        st = wanted.get(msgid)
        if st is not None:
            plen = buf[i + 1]
            body_end = i + hdr + plen
            if crc16(buf[i + 1:body_end], CRC_EXTRA[msgid]) == (buf[body_end] | (buf[body_end + 1] << 8)):
                if signer is not None:
                    if stx != STX_V2 or not buf[i + 2] & IFLAG_SIGNED:
                        reject("unsigned")
                        i = end
                        continue
                    if not signer.verify(buf[i:end], buf[src], buf[src + 1]):
                        reject("bad_signature")
                        i = end
                        continue
                payload = buf[i + hdr:body_end]
                if plen < st.size:
                    payload = payload + _ZEROS[: st.size - plen]
                yield msgid, buf[src], buf[src + 1], st.unpack_from(payload)
        i = end


def complete_len(buf: bytes) -> int:
    """Offset just past the last whole frame in ``buf`` (headers walked as in
    :func:`iter_frames`): ``buf[complete_len(buf):]`` is a truncated frame to keep for
    the next read of a stream (TCP); leading junk with no frame start counts as consumed."""
    n = len(buf)
    i = 0
    while i < n:
        if buf[i] != STX_V2 and buf[i] != STX_V1:
            i = _next_start(buf, i)
            if i < 0:
                return n
            continue
        end = _frame_end(buf, i, n)
        if end < 0 or end > n:
            return i
        i = end
    return n


class Packer(FrameTx):
    """Packs outgoing MAVLink 2 frames of one source (sysid, compid); optional signing."""

    __slots__ = ()

    def __init__(self, sysid: int, compid: int, signing_key: bytes | None = None,
                 link_id: int = 0) -> None:
        super().__init__(sysid, compid, None if signing_key is None else Signer(signing_key),
                         link_id)

    def message(self, msgid: int, *fields: object) -> bytes:
        """Pack a frame from field values in wire order (see :data:`STRUCTS`)."""
        return self.frame(msgid, STRUCTS[msgid].pack(*fields))

"""MAVLink 2 framing for companions: scan datagrams, decode only the ids we use, pack
outgoing frames by hand (optionally signed).

pymavlink's parser decodes every message into an object (~10–20 µs each); a companion
hears dozens of relayed UTM frames per tick, so here a frame costs a header unpack, a CRC
(fastcrc through pymavlink when installed) and one ``struct.unpack_from`` of a wanted id.
Units on the wire are MAVLink's; conversion to SI happens in :mod:`autopilot_bridge.link`.
"""
from __future__ import annotations

import hashlib
import struct
import time
from typing import Iterator

from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc

try:                                   # the accelerator pymavlink itself uses
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:                    # pragma: no cover
    _mcrf4xx = None

STX_V2 = 0xFD
STX_V1 = 0xFE
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
_HDR2 = struct.Struct("<BBBBBBBHB")   # stx len incompat compat seq sys comp msgid(lo16, hi8)
_SIGN_EPOCH_S = 1420070400.0          # 2015-01-01, MAVLink signing timestamp origin

# ids decoded by companions (others are skipped after the header)
HEARTBEAT, SYS_STATUS, SYSTEM_TIME, PARAM_VALUE = 0, 1, 2, 22
LOCAL_POSITION_NED, GLOBAL_POSITION_INT, COMMAND_LONG, COMMAND_ACK = 32, 33, 76, 77
SET_POSITION_TARGET_LOCAL_NED, HOME_POSITION, EXTENDED_SYS_STATE = 84, 242, 245
STATUSTEXT, UTM_GLOBAL_POSITION, PARAM_SET = 253, 340, 23

_MSG_CLASSES = {
    HEARTBEAT: mavlink.MAVLink_heartbeat_message,
    SYS_STATUS: mavlink.MAVLink_sys_status_message,
    SYSTEM_TIME: mavlink.MAVLink_system_time_message,
    PARAM_VALUE: mavlink.MAVLink_param_value_message,
    PARAM_SET: mavlink.MAVLink_param_set_message,
    LOCAL_POSITION_NED: mavlink.MAVLink_local_position_ned_message,
    GLOBAL_POSITION_INT: mavlink.MAVLink_global_position_int_message,
    COMMAND_LONG: mavlink.MAVLink_command_long_message,
    COMMAND_ACK: mavlink.MAVLink_command_ack_message,
    SET_POSITION_TARGET_LOCAL_NED: mavlink.MAVLink_set_position_target_local_ned_message,
    HOME_POSITION: mavlink.MAVLink_home_position_message,
    EXTENDED_SYS_STATE: mavlink.MAVLink_extended_sys_state_message,
    STATUSTEXT: mavlink.MAVLink_statustext_message,
    UTM_GLOBAL_POSITION: mavlink.MAVLink_utm_global_position_message,
}
CRC_EXTRA = {i: c.crc_extra for i, c in _MSG_CLASSES.items()}
# payload layouts in wire order (same as pymavlink's; UTM's uas_id kept as one bytes field)
STRUCTS = {i: c.unpacker for i, c in _MSG_CLASSES.items()}
STRUCTS[UTM_GLOBAL_POSITION] = struct.Struct("<QiiiiiiihhhHHHH18sBB")
STRUCTS[SYS_STATUS] = struct.Struct("<IIIHHhHHHHHHb")     # base fields only
STRUCTS[HOME_POSITION] = struct.Struct("<iiifff4ffff")    # without time_usec extension
STRUCTS[STATUSTEXT] = struct.Struct("<B50s")
_ZEROS = bytes(256)


_EXTRA_BYTE = [bytes((i,)) for i in range(256)]


def crc16(data: bytes, extra: int) -> int:
    """MAVLink CRC-16/MCRF4XX over ``data`` then the message's CRC_EXTRA byte."""
    if _mcrf4xx is not None:
        return _mcrf4xx(_EXTRA_BYTE[extra], _mcrf4xx(data, 0xFFFF))
    c = x25crc(data)
    c.accumulate(_EXTRA_BYTE[extra])
    return c.crc


def iter_frames(buf: bytes, wanted: dict[int, struct.Struct]) -> Iterator[tuple[int, int, int, tuple]]:
    """Yield (msgid, sysid, compid, fields) for each valid frame of a wanted id in ``buf``.

    Frames with a bad CRC or unknown ids are skipped; a datagram may hold several frames.
    Signatures of incoming signed frames are not verified (the autopilot verifies ours).
    MAVLink 1 frames are accepted too.
    """
    n = len(buf)
    i = 0
    while i < n:
        stx = buf[i]
        if stx == STX_V2:
            if i + 12 > n:
                return
            plen = buf[i + 1]
            end = i + 12 + plen + (SIGNATURE_LEN if buf[i + 2] & IFLAG_SIGNED else 0)
            if end > n:
                return
            msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
            st = wanted.get(msgid)
            if st is not None:
                body_end = i + 10 + plen
                if crc16(buf[i + 1:body_end], CRC_EXTRA[msgid]) == (buf[body_end] | (buf[body_end + 1] << 8)):
                    payload = buf[i + 10:body_end]
                    if plen < st.size:
                        payload = payload + _ZEROS[: st.size - plen]
                    yield msgid, buf[i + 5], buf[i + 6], st.unpack_from(payload)
            i = end
        elif stx == STX_V1:
            if i + 8 > n:
                return
            plen = buf[i + 1]
            end = i + 8 + plen
            if end > n:
                return
            msgid = buf[i + 5]
            st = wanted.get(msgid)
            if st is not None:
                body_end = i + 6 + plen
                if crc16(buf[i + 1:body_end], CRC_EXTRA[msgid]) == (buf[body_end] | (buf[body_end + 1] << 8)):
                    payload = buf[i + 6:body_end]
                    if plen < st.size:
                        payload = payload + _ZEROS[: st.size - plen]
                    yield msgid, buf[i + 3], buf[i + 4], st.unpack_from(payload)
            i = end
        else:
            j = buf.find(b"\xfd", i + 1)
            k = buf.find(b"\xfe", i + 1)
            cands = [x for x in (j, k) if x >= 0]
            if not cands:
                return
            i = min(cands)


class Packer:
    """Packs outgoing MAVLink 2 frames of one source (sysid, compid); optional signing."""

    def __init__(self, sysid: int, compid: int, signing_key: bytes | None = None,
                 link_id: int = 0) -> None:
        self.sysid = sysid
        self.compid = compid
        self.seq = 0
        self.key = signing_key
        self.link_id = link_id
        self._sign_ts = 0

    def pack(self, msgid: int, payload: bytes) -> bytes:
        """One frame; trailing zero bytes of the payload are trimmed as MAVLink 2 requires."""
        plen = len(payload)
        while plen > 1 and payload[plen - 1] == 0:
            plen -= 1
        signed = self.key is not None
        hdr = _HDR2.pack(STX_V2, plen, IFLAG_SIGNED if signed else 0, 0, self.seq, self.sysid,
                         self.compid, msgid & 0xFFFF, msgid >> 16)
        self.seq = (self.seq + 1) & 0xFF
        body = hdr[1:] + payload[:plen]
        crc = crc16(body, CRC_EXTRA[msgid])
        frame = hdr[:1] + body + struct.pack("<H", crc)
        if signed:
            ts = max(int((time.time() - _SIGN_EPOCH_S) * 1e5), self._sign_ts + 1)
            self._sign_ts = ts
            tail = bytes((self.link_id,)) + ts.to_bytes(6, "little")
            sig = hashlib.sha256(self.key + frame + tail).digest()[:6]
            frame += tail + sig
        return frame

    def message(self, msgid: int, *fields: object) -> bytes:
        """Pack a frame from field values in wire order (see :data:`STRUCTS`)."""
        return self.pack(msgid, STRUCTS[msgid].pack(*fields))


def parse_signing_key(text: str | None) -> bytes | None:
    """A 32-byte key from 64 hex digits (or None)."""
    if text is None:
        return None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise ValueError("signing key must be 64 hex digits") from None
    if len(key) != 32:
        raise ValueError("signing key must be 64 hex digits (32 bytes)")
    return key

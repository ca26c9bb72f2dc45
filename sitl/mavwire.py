"""Fast MAVLink 2 framing for the SITL hot path.

Outgoing frames are packed with :mod:`struct` and checksummed with ``fastcrc`` (the
accelerator pymavlink itself uses); incoming datagrams are split and validated by the one
scanner, :mod:`logs.framescan` (magic, length, CRC with crc_extra, optional signature), so
that only good frames reach pymavlink's decoder, and the hot messages
(SET_POSITION_TARGET_LOCAL_NED, UTM_GLOBAL_POSITION) are unpacked directly.  One UDP datagram may carry several frames, as PX4 sends them.

Framing primitives (CRC, header constants, signing, packing) live in :mod:`logs.mavframe`;
``PACKERS``, ``Signer`` and ``FrameTx`` are re-exported here for the server.
"""
from __future__ import annotations

from pymavlink.dialects.v20 import common as mav

from logs import framescan
from logs.framescan import Frame, scan_frames
from logs.mavframe import PACKERS, FrameTx, Signer

__all__ = ["PACKERS", "Signer", "FrameTx", "Frame", "scan_frames", "decode", "SPT", "UTM",
           "MSG_SPT", "MSG_UTM", "REJECT_KINDS"]

# the two hot incoming messages, unpacked without pymavlink
SPT = mav.MAVLink_set_position_target_local_ned_message.unpacker   # SET_POSITION_TARGET_LOCAL_NED
UTM = mav.MAVLink_utm_global_position_message.unpacker              # UTM_GLOBAL_POSITION
MSG_SPT = mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
MSG_UTM = mav.MAVLINK_MSG_ID_UTM_GLOBAL_POSITION
REJECT_KINDS = (*framescan.REJECT_KINDS, "wrong_target", "bad_setpoint", "bad_command")


_DECODER = mav.MAVLink(None)


def decode(frame: Frame) -> mav.MAVLink_message:
    """Full pymavlink decode of a validated frame (used for the low-rate messages)."""
    return _DECODER.decode(bytearray(frame.raw))

"""MAVLink 2 framing for companions: the payload layouts of the ids we decode, and a
packer of outgoing frames (optionally signed).

pymavlink's parser decodes every message into an object (~10–20 µs each); a companion
hears dozens of relayed UTM frames per tick, so a frame costs the scan of
:mod:`logs.framescan` (one scanner for the SITL and companions: header, CRC of a wanted
id) and one ``struct.unpack_from`` here.  The framing primitives (CRC, constants,
signing, packing) are shared with the SITL in :mod:`logs.mavframe`.
Units on the wire are MAVLink's; conversion to SI happens in :mod:`autopilot_bridge.link`.
"""
from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink

from logs.mavframe import FrameTx, Signer

# ids decoded by companions (others are skipped after the header)
HEARTBEAT = mavlink.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
SYSTEM_TIME = mavlink.MAVLINK_MSG_ID_SYSTEM_TIME
LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
COMMAND_LONG = mavlink.MAVLINK_MSG_ID_COMMAND_LONG
COMMAND_ACK = mavlink.MAVLINK_MSG_ID_COMMAND_ACK
SET_POSITION_TARGET_LOCAL_NED = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
HOME_POSITION = mavlink.MAVLINK_MSG_ID_HOME_POSITION
STATUSTEXT = mavlink.MAVLINK_MSG_ID_STATUSTEXT
UTM_GLOBAL_POSITION = mavlink.MAVLINK_MSG_ID_UTM_GLOBAL_POSITION
PARAM_VALUE = mavlink.MAVLINK_MSG_ID_PARAM_VALUE
PARAM_SET = mavlink.MAVLINK_MSG_ID_PARAM_SET
PARAM_REQUEST_READ = mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ
MISSION_COUNT = mavlink.MAVLINK_MSG_ID_MISSION_COUNT
MISSION_REQUEST = mavlink.MAVLINK_MSG_ID_MISSION_REQUEST
MISSION_REQUEST_INT = mavlink.MAVLINK_MSG_ID_MISSION_REQUEST_INT
MISSION_ITEM_INT = mavlink.MAVLINK_MSG_ID_MISSION_ITEM_INT
MISSION_ACK = mavlink.MAVLINK_MSG_ID_MISSION_ACK
MISSION_CLEAR_ALL = mavlink.MAVLINK_MSG_ID_MISSION_CLEAR_ALL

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
    PARAM_VALUE: mavlink.MAVLink_param_value_message,
    PARAM_SET: mavlink.MAVLink_param_set_message,
    PARAM_REQUEST_READ: mavlink.MAVLink_param_request_read_message,
    MISSION_COUNT: mavlink.MAVLink_mission_count_message,
    MISSION_REQUEST: mavlink.MAVLink_mission_request_message,
    MISSION_REQUEST_INT: mavlink.MAVLink_mission_request_int_message,
    MISSION_ITEM_INT: mavlink.MAVLink_mission_item_int_message,
    MISSION_ACK: mavlink.MAVLink_mission_ack_message,
    MISSION_CLEAR_ALL: mavlink.MAVLink_mission_clear_all_message,
}
# payload layouts in wire order (same as pymavlink's; UTM's uas_id kept as one bytes field)
STRUCTS = {i: c.unpacker for i, c in _MSG_CLASSES.items()}
STRUCTS[UTM_GLOBAL_POSITION] = struct.Struct("<QiiiiiiihhhHHHH18sBB")
STRUCTS[SYS_STATUS] = struct.Struct("<IIIHHhHHHHHHb")     # base fields only
STRUCTS[HOME_POSITION] = struct.Struct("<iiifff4ffff")    # without time_usec extension
STRUCTS[STATUSTEXT] = struct.Struct("<B50s")
STRUCTS[PARAM_VALUE] = struct.Struct("<4sHH16sB")      # the value's raw bytes (encodings differ)
STRUCTS[PARAM_SET] = struct.Struct("<4sBB16sB")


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

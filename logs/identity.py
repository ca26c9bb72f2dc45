"""Who a vehicle is on the wire: its MAVLink system id, its port group and its radio id.

MAVLink system ids are 8 bits, 255 is a ground station's by convention and PX4's
MAV_SYS_ID stops at 250, so one ground-station port can tell at most 250 vehicles apart.
Vehicles are numbered 1 … N (index i = number − 1) and grouped by 250: vehicle i is in
port group ``i // 250`` with system id ``i % 250 + 1``.  Up to 250 vehicles that is PX4's
rule (sysid = i + 1, one group).  The radio does not use the system id: a vehicle's
identity on the air is its UTM_GLOBAL_POSITION ``uas_id`` (18 bytes,
``uavtraffic-<number>``), unique for every N.
"""
from __future__ import annotations

SYSIDS_PER_GROUP = 250
MAX_VEHICLES = 1000          # four port groups (the port layout's limit is checked apart)
UAS_ID_LEN = 18


def sysid_of(i: int) -> int:
    """MAVLink system id of vehicle index ``i`` (1 … 250)."""
    return i % SYSIDS_PER_GROUP + 1


def group_of(i: int) -> int:
    """Port group of vehicle index ``i`` (0 for the first 250)."""
    return i // SYSIDS_PER_GROUP


def groups(n: int) -> int:
    """How many port groups ``n`` vehicles need."""
    return (n - 1) // SYSIDS_PER_GROUP + 1


def uas_id_of(i: int) -> bytes:
    """The radio identity of vehicle index ``i``: UTM uas_id, zero-padded to 18 bytes."""
    return (b"uavtraffic-%03d" % (i + 1)).ljust(UAS_ID_LEN, b"\0")

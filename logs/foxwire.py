"""Hand-rolled protobuf wire encoding of the two Foxglove messages written every sample
(foxglove.FrameTransforms, foxglove.LocationFix): ~10× faster than building upb messages.
Tests check the bytes decode to the same messages the protobuf library builds."""
from __future__ import annotations

import struct

import numpy as np

_VEC_ROT = struct.Struct("<BBBdBdBdBBBdBdBdBd")   # translation (field 4), rotation (field 5)
_LLA = struct.Struct("<BdBdBd")                  # latitude 1, longitude 2, altitude 3
_HEADING = struct.Struct("<Bd")                  # heading 10


def varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def field_bytes(field: int, payload: bytes) -> bytes:
    """A length-delimited field."""
    return varint(field << 3 | 2) + varint(len(payload)) + payload


def timestamp(ns: int) -> bytes:
    """google.protobuf.Timestamp body."""
    s, nanos = divmod(int(ns), 1_000_000_000)
    return (b"\x08" + varint(s) if s else b"") + (b"\x10" + varint(nanos) if nanos else b"")


class FoxWire:
    """Encoders for one fleet of ``n`` vehicles with frames ``v1`` … ``vN``."""

    def __init__(self, n: int, parent: str = "world") -> None:
        self.parent = field_bytes(2, parent.encode())
        self.child = [field_bytes(3, f"v{i + 1}".encode()) for i in range(n)]
        self.frame = [field_bytes(7, f"v{i + 1}".encode()) for i in range(n)]

    def frame_transforms(self, ns: int, pos: np.ndarray, quat: np.ndarray) -> bytes:
        """FrameTransforms: world → v{i} with translation ``pos`` (N,3), rotation ``quat``
        (N,4, x y z w)."""
        head = field_bytes(1, timestamp(ns)) + self.parent
        pack = _VEC_ROT.pack
        out = []
        for child, (x, y, z), (qx, qy, qz, qw) in zip(self.child, pos.tolist(), quat.tolist()):
            body = head + child + pack(0x22, 27, 0x09, x, 0x11, y, 0x19, z,
                                       0x2A, 36, 0x09, qx, 0x11, qy, 0x19, qz, 0x21, qw)
            out.append(b"\x0a" + varint(len(body)) + body)
        return b"".join(out)

    def location_fixes(self, ns: int, lla: np.ndarray, heading_deg: np.ndarray) -> list[bytes]:
        """One LocationFix per vehicle (frame_id v{i})."""
        ts = field_bytes(6, timestamp(ns))
        return [_LLA.pack(0x09, la, 0x11, lo, 0x19, al) + ts + frame + _HEADING.pack(0x51, h)
                for frame, (la, lo, al), h in zip(self.frame, lla.tolist(), heading_deg.tolist())]

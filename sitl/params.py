"""The PARAM protocol of one simulated autopilot, encoded the way each firmware does it.

PX4 (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``): an INT32 parameter travels as the
four bytes of the int32 in the float field (so −1 is the bit pattern of a NaN); values are
read and written from the raw payload bytes, never through a Python float, so every int32
round-trips.  ArduPilot (``PARAM_ENCODE_C_CAST``): the float field carries the value cast
to float; integer parameters are set as ArduPilot's ``AP_Param::set_float`` does (±0.01,
then truncate).

A PARAM_SET of a value outside the parameter's meaningful range is stored and echoed in
PARAM_VALUE, as PX4 (``param_set`` checks no range) and ArduPilot (``set_float`` only
constrains to the integer type) do, with a STATUSTEXT warning; the model flies with the
value clamped to the range (:meth:`ParamStore.effective`).  So MAVSDK's ``set_param_*``
succeeds at once, as against a real PX4 (refusing it made MAVSDK retry five times and
report TIMEOUT).  NaN/Inf are refused (old value echoed, STATUSTEXT); on PX4 a PARAM_SET
whose type (INT32 vs REAL32) does not match is ignored by the firmware; here the old value
is echoed and a STATUSTEXT says so.  Unknown
names: PX4 answers with the STATUSTEXT ``[pm] unknown param: NAME`` and no PARAM_VALUE;
ArduPilot (4.5) stays silent.  ``SIM_*`` are read-only views of the world model.
"""
from __future__ import annotations

import math
import struct

from pymavlink.dialects.v20 import common as mav

from sitl.flavours import F32, INT_RANGE, SIM_PARAMS, Flavour

PARAM_VALUE_INT = struct.Struct("<iHH16sB")     # PARAM_VALUE with the value as int32 bytes
PARAM_VALUE_F32 = struct.Struct("<fHH16sB")
PARAM_SET_RAW = struct.Struct("<4sBB16sB")      # PARAM_SET with the value's raw bytes
_I32 = struct.Struct("<i")
_F32 = struct.Struct("<f")


def param_name(raw: bytes) -> str:
    """A 16-byte param_id as text (NUL-terminated, undecodable bytes replaced)."""
    return raw.split(b"\0", 1)[0].decode("ascii", "replace")


class ParamStore:
    """Values, types and ranges of one vehicle's parameters (plus read-only SIM_* views)."""

    def __init__(self, flavour: Flavour, readonly: dict[str, float]) -> None:
        self.flavour = flavour
        self.values: dict[str, float] = {k: d[0] for k, d in flavour.params.items()}
        self.meta: dict[str, tuple[int, float, float]] = {k: (d[1], d[2], d[3])
                                                          for k, d in flavour.params.items()}
        self.readonly = {k: float(readonly[k]) for k in SIM_PARAMS}
        self.names = list(self.values) + list(SIM_PARAMS)
        self._index = {n: i for i, n in enumerate(self.names)}

    def __getitem__(self, name: str) -> float:
        v = self.values.get(name)
        return float(self.readonly[name] if v is None else v)

    def force(self, name: str, value: float) -> None:
        """Set without checks (the SITL's own bookkeeping, e.g. the system id)."""
        self.values[name] = value

    def value_payload(self, name: str) -> bytes | None:
        """PARAM_VALUE payload of ``name`` (None if unknown)."""
        idx = self._index.get(name)
        if idx is None:
            return None
        ptype = self.meta[name][0] if name in self.values else F32
        value = self[name]
        pid = name.encode()[:16]
        if ptype != F32 and self.flavour.bytewise_params:
            return PARAM_VALUE_INT.pack(int(value), len(self.names), idx, pid, ptype)
        return PARAM_VALUE_F32.pack(float(value), len(self.names), idx, pid, ptype)

    def decode(self, name: str, raw4: bytes) -> float:
        """The value a PARAM_SET's four value bytes mean for parameter ``name``."""
        ptype = self.meta[name][0]
        if ptype != F32 and self.flavour.bytewise_params:
            return float(_I32.unpack(raw4)[0])
        f = _F32.unpack(raw4)[0]
        if ptype == F32 or not math.isfinite(f):
            return f
        # ArduPilot's set_float: ±0.01, then truncate (its constrain to the type's range
        # never matters: a value outside the meaningful range is refused before)
        return float(math.trunc(f + (0.01 if f >= 0 else -0.01)))

    def effective(self, name: str) -> float:
        """The value the model uses: the stored one clamped to the meaningful range."""
        if name in self.readonly:
            return self.readonly[name]
        _, lo, hi = self.meta[name]
        return float(min(max(self.values[name], lo), hi))

    def set(self, name: str, raw4: bytes, ptype_in: int | None = None
            ) -> tuple[bytes | None, str | None, bool]:
        """PARAM_SET → (PARAM_VALUE payload to send, STATUSTEXT text, changed)."""
        if name in self.readonly:
            return self.value_payload(name), f"{name} is read-only", False
        if name not in self.values:
            text = f"[pm] unknown param: {name}" if self.flavour.is_px4 else None
            return None, text, False
        ptype, lo, hi = self.meta[name]
        if self.flavour.bytewise_params and ptype_in is not None and \
                (ptype_in == F32) != (ptype == F32):
            # PX4 ignores a PARAM_SET whose type does not match (mavlink_parameters.cpp);
            # here the old value is echoed too, so that a client learns it at once
            return self.value_payload(name), f"param types mismatch param: {name}", False
        value = self.decode(name, raw4)
        if not math.isfinite(value):
            return self.value_payload(name), f"{name}: {value:g} refused, kept {self[name]:g}", False
        if ptype == F32:
            value = _F32.unpack(_F32.pack(value))[0]       # stored as float32, as on board
        else:
            tlo, thi = INT_RANGE[ptype]                     # ArduPilot's set_float constrains
            value = int(min(max(value, tlo), thi))          # to the type (PX4: int32 anyway)
        text = None
        if not lo <= value <= hi:                           # stored, as both firmwares do
            shown = f"{value:g}" if ptype == F32 else f"{value}"
            text = f"{name}={shown} outside {lo:g}..{hi:g}: flies {min(max(value, lo), hi):g}"
        changed = value != self.values[name]
        self.values[name] = value
        return self.value_payload(name), text, changed


SEVERITY_PARAM_REFUSED = mav.MAV_SEVERITY_WARNING
SEVERITY_PARAM_UNKNOWN = mav.MAV_SEVERITY_INFO

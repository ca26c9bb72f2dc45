"""The link's parameter part (``link.param``, MAVSDK's Param plugin): read and write one
parameter of the autopilot, each an action that waits for the PARAM_VALUE answer.

Values travel as each firmware encodes them: PX4 sends an INT32 as the four bytes of the
int32 in the float field (bytewise), ArduPilot casts it to float (C cast)."""
from __future__ import annotations

import struct
import time

from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge import wire
from autopilot_bridge.actions import Action, ActionTimeout, Wait
from autopilot_bridge.connection import Connection

REAL32, INT32 = mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT32
PARAM_TIMEOUT_S, PARAM_RETRIES = 0.5, 3         # MAVSDK's defaults
_F32, _I32 = struct.Struct("<f"), struct.Struct("<i")


class ParamError(ActionTimeout):
    """No PARAM_VALUE answer after all retries (unknown name, or refused)."""


class Params:
    """State: the latest value (raw bytes, type) the autopilot reported per name."""

    __slots__ = ("_link", "values")

    def __init__(self, link: Connection) -> None:
        self._link = link
        self.values: dict[str, tuple[bytes, int]] = {}

    def on_value(self, f: tuple) -> None:
        """PARAM_VALUE (wire order: value bytes, count, index, id, type)."""
        raw, _count, _index, pid, ptype = f
        self.values[pid.split(b"\0", 1)[0].decode("ascii", "replace")] = (raw, ptype)

    def value(self, name: str) -> float | int:
        """The last reported value of ``name`` (KeyError if none yet)."""
        raw, ptype = self.values[name]
        if ptype == REAL32:
            return _F32.unpack(raw)[0]
        if self._link.flavour == "ardupilot":
            return int(_F32.unpack(raw)[0])
        return _I32.unpack(raw)[0]

    def _encode(self, value: float, ptype: int) -> bytes:
        if ptype == REAL32 or self._link.flavour == "ardupilot":
            return _F32.pack(float(value))
        return _I32.pack(int(value))

    def _exchange(self, name: str, frame_of, what: str) -> Action:
        """Send ``frame_of()`` until a PARAM_VALUE of ``name`` answers (MAVSDK's retries)."""
        ln = self._link
        for _ in range(PARAM_RETRIES):
            self.values.pop(name, None)
            if ln.packer is not None:
                ln.send(frame_of())
            deadline = time.monotonic() + PARAM_TIMEOUT_S
            yield Wait(lambda: name in self.values or time.monotonic() > deadline,
                       deadline + 60.0, what, ParamError)
            if name in self.values:
                return
        raise ParamError(f"{what}: no PARAM_VALUE after {PARAM_RETRIES} tries")

    def get(self, name: str) -> Action:
        """PARAM_REQUEST_READ by name; then :meth:`value` holds it."""
        ln = self._link
        yield from self._exchange(name, lambda: ln.packer.message(
            wire.PARAM_REQUEST_READ, -1, ln.target, mavlink.MAV_COMP_ID_AUTOPILOT1,
            name.encode()), f"get parameter {name}")

    def set(self, name: str, value: float, ptype: int = REAL32) -> Action:
        """PARAM_SET; done when the autopilot echoes the parameter (its value may differ:
        :meth:`value` says what it holds)."""
        ln = self._link
        yield from self._exchange(name, lambda: ln.packer.message(
            wire.PARAM_SET, self._encode(value, ptype), ln.target,
            mavlink.MAV_COMP_ID_AUTOPILOT1, name.encode(), ptype), f"set parameter {name}")

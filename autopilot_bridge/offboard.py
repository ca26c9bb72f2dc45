"""The link's offboard part (``link.offboard``, MAVSDK's Offboard plugin): velocity
setpoints, the 20 Hz stream MAVSDK keeps up, entering and checking offboard control
(PX4 OFFBOARD, ArduPilot GUIDED)."""
from __future__ import annotations

import time

from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge.actions import (RESULT_TEMPORARILY_REJECTED, Action, Actions, CommandError,
                                      Wait)
from autopilot_bridge.connection import Connection


PX4_MAIN_OFFBOARD = 6
APM_GUIDED = 4
TYPE_MASK_VELOCITY = 0b0000_1101_1100_0111   # ignore position, acceleration, yaw, yaw rate
STREAM_PERIOD_S = 0.05                        # MAVSDK's offboard plugin: 20 Hz


class Offboard:
    """State: the streamed setpoint (None: no stream), when it is due again, and how many
    setpoints were sent."""

    __slots__ = ("_link", "_action", "stream", "next_stream", "setpoints_sent")

    def __init__(self, link: Connection, action: Actions) -> None:
        self._link = link
        self._action = action
        self.stream: tuple[float, float, float] | None = None
        self.next_stream = 0.0
        self.setpoints_sent = 0

    def service(self, now: float) -> None:
        """Keep the :meth:`set_velocity_ned` stream going at 20 Hz (wall)."""
        if self.stream is not None and now >= self.next_stream:
            self.next_stream = now + STREAM_PERIOD_S
            self.send_velocity_ned(*self.stream)

    def set_velocity_ned(self, vn: float, ve: float, vd: float) -> None:
        """MAVSDK-style: send now and keep streaming this setpoint (see :meth:`stop`)."""
        self.stream = (float(vn), float(ve), float(vd))
        self.send_velocity_ned(*self.stream)

    def stop(self) -> None:
        """Stop the stream (the autopilot's offboard-loss failsafe follows)."""
        self.stream = None

    def send_velocity_ned(self, vn: float, ve: float, vd: float, t_ms: int | None = None) -> None:
        """SET_POSITION_TARGET_LOCAL_NED, velocity only (m/s), stamped ``t_ms`` (default: the
        latest telemetry time, which is how a lockstep tick is answered)."""
        ln = self._link
        if ln.packer is None:
            return
        stamp = ln.telemetry.t_ms if t_ms is None else t_ms
        self.setpoints_sent += 1
        ln.send(ln.packer.message(
            mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED, max(stamp, 0), 0.0, 0.0, 0.0,
            vn, ve, vd, 0.0, 0.0, 0.0, 0.0, 0.0, TYPE_MASK_VELOCITY, ln.target,
            mavlink.MAV_COMP_ID_AUTOPILOT1, mavlink.MAV_FRAME_LOCAL_NED))

    def start(self) -> Action:
        """PX4: the caller already streams setpoints; wait until the stream is established
        (5 setpoints, the SITL/PX4 needs > 2 Hz), then switch to OFFBOARD.
        ArduPilot: GUIDED (velocity setpoints are accepted there)."""
        ln = self._link
        if ln.flavour == "ardupilot":
            if ln.telemetry.custom_mode != APM_GUIDED:
                yield from self._action.set_mode(APM_GUIDED, what="GUIDED mode")
            return
        start = self.setpoints_sent
        deadline = time.monotonic() + 5.0
        yield Wait(lambda: self.setpoints_sent - start >= 5, deadline,
                   "offboard: setpoint stream not established (no telemetry?)")
        for attempt in range(3):
            try:
                yield from self._action.set_mode(PX4_MAIN_OFFBOARD, what="offboard mode")
                return
            except CommandError as exc:
                if exc.result != RESULT_TEMPORARILY_REJECTED or attempt == 2:
                    raise
                t = time.monotonic() + 0.5
                yield Wait(lambda: time.monotonic() > t, t + 60.0, "offboard retry")

    def is_active(self) -> bool:
        """Under offboard control: PX4 in OFFBOARD, ArduPilot in GUIDED."""
        ln = self._link
        if ln.flavour == "ardupilot":
            return ln.telemetry.custom_mode == APM_GUIDED
        return (ln.telemetry.custom_mode >> 16) & 0xFF == PX4_MAIN_OFFBOARD

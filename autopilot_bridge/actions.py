"""The link's action part (``link.action``, MAVSDK's Action plugin): commands with
MAVSDK's retries, arm, mode changes, takeoff, land.  Also the link's errors and the
:class:`Wait` step that actions are generators of.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Generator

from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge.connection import Connection


MAV_RESULT = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED",
              4: "FAILED", 5: "IN_PROGRESS", 6: "CANCELLED"}
CMD_NAV_LAND = mavlink.MAV_CMD_NAV_LAND
CMD_NAV_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF
CMD_DO_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
CMD_ARM_DISARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
CMD_SET_MESSAGE_INTERVAL = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
CMD_REQUEST_MESSAGE = mavlink.MAV_CMD_REQUEST_MESSAGE
RESULT_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
RESULT_IN_PROGRESS = mavlink.MAV_RESULT_IN_PROGRESS
RESULT_TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
COMMAND_TIMEOUT_S, COMMAND_RETRIES = 0.5, 3     # MAVSDK's defaults


class LinkError(Exception):
    """Base of the link's errors."""


class ConnectTimeout(LinkError):
    """No autopilot answered in time."""


class CommandError(LinkError):
    """The autopilot refused a command; carries its COMMAND_ACK result."""

    def __init__(self, command: int, result: int, what: str) -> None:
        self.command, self.result = command, result
        super().__init__(f"{what} refused by autopilot: {MAV_RESULT.get(result, result)}")


class CommandTimeout(LinkError):
    """No COMMAND_ACK after all retries."""


class ActionTimeout(LinkError):
    """An action did not complete (e.g. altitude not reached) in time."""


@dataclass
class Wait:
    """A step of an action: resume when ``until()`` is true; fail at ``deadline``."""

    until: Callable[[], bool]
    deadline: float              # time.monotonic()
    what: str
    error: type = ActionTimeout


Action = Generator[Wait, None, None]


class Actions:
    """Commands and the actions built on them; state: the latest COMMAND_ACK result per
    command."""

    __slots__ = ("_link", "acks")

    def __init__(self, link: Connection) -> None:
        self._link = link
        self.acks: dict[int, int] = {}

    def on_ack(self, fields: tuple) -> None:
        """COMMAND_ACK (wire order: command, result, extensions…)."""
        command, result, *_ = fields
        self.acks[command] = result

    def send_command(self, command: int, *params: float) -> None:
        """COMMAND_LONG to the autopilot (params padded with 0 to seven)."""
        ln = self._link
        p = list(params) + [0.0] * (7 - len(params))
        self.acks.pop(command, None)
        if ln.packer is not None:
            ln.send(ln.packer.message(mavlink.MAVLINK_MSG_ID_COMMAND_LONG, *p, command,
                                      ln.target, mavlink.MAV_COMP_ID_AUTOPILOT1, 0))

    def command(self, command: int, *params: float, what: str = "") -> Action:
        """Send a command, retry like MAVSDK, raise :class:`CommandError` unless accepted
        (IN_PROGRESS is waited out for up to 5 s without resending)."""
        what = what or f"command {command}"
        acks = self.acks
        for attempt in range(COMMAND_RETRIES):
            self.send_command(command, *params)
            deadline = time.monotonic() + COMMAND_TIMEOUT_S
            yield Wait(lambda: acks.get(command, RESULT_IN_PROGRESS) != RESULT_IN_PROGRESS
                       or time.monotonic() > deadline, deadline + 60.0, what, CommandTimeout)
            result = acks.get(command)
            if result == RESULT_IN_PROGRESS:
                later = time.monotonic() + 5.0
                yield Wait(lambda: acks.get(command) != RESULT_IN_PROGRESS, later,
                           f"{what}: still in progress after 5 s", CommandTimeout)
                result = acks.get(command)
            if result is not None:
                if result != RESULT_ACCEPTED:
                    raise CommandError(command, result, what)
                return
        raise CommandTimeout(f"{what}: no COMMAND_ACK after {COMMAND_RETRIES} tries")

    def arm(self) -> Action:
        yield from self.command(CMD_ARM_DISARM, 1.0, what="arm")
        deadline = time.monotonic() + 5.0
        tel = self._link.telemetry
        yield Wait(lambda: tel.armed, deadline, "arm: vehicle did not report armed")

    def set_mode(self, custom_main: int, custom_sub: int = 0, what: str = "") -> Action:
        """MAV_CMD_DO_SET_MODE with a custom mode (PX4 main/sub, ArduPilot mode number)."""
        yield from self.command(CMD_DO_SET_MODE, float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                                float(custom_main), float(custom_sub), what=what or "set mode")

    def takeoff(self, alt_m: float, timeout_s: float | None = None, wait: bool = True) -> Action:
        """Take off to ``alt_m`` above home and (``wait``) until within 1 m of it.
        PX4: NAV_TAKEOFF with param7 = AMSL altitude; ArduPilot: GUIDED, then relative."""
        ln = self._link
        home_alt = ln.home_amsl
        if ln.flavour == "ardupilot":
            yield from self.command(CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, alt_m, what="takeoff")
        else:
            yield from self.command(CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
                                    home_alt + alt_m, what="takeoff")
        if not wait:
            return
        goal_d = ln.home[2] - (home_alt + alt_m)
        deadline = time.monotonic() + (timeout_s or 30.0 + alt_m)
        tel = ln.telemetry
        yield Wait(lambda: tel.pos[2] <= goal_d + 1.0, deadline,
                   f"takeoff: {alt_m:g} m not reached")

    def land(self) -> Action:
        yield from self.command(CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan,
                                what="land")

"""Auto navigation of a simulated autopilot (a mixin of :class:`sitl.autopilot.Vehicle`):
entering and running the mission mode (PX4 AUTO.MISSION, ArduPilot AUTO) with the
firmwares' preconditions, MAV_CMD_MISSION_START, MAV_CMD_DO_REPOSITION (MAVSDK
``goto_location``) and MAV_CMD_DO_CHANGE_SPEED.  How a mission is flown item by item is
in :mod:`sitl.mission`.
"""
from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mav

from sitl import flavours as fl
from sitl import mission as ms
from sitl.flavours import B_GROUND, B_HOLD, B_MISSION

R = mav
PX4_MISSION = (fl.PX4_MAIN_AUTO, fl.PX4_SUB_MISSION)
PX4_HOLD = (fl.PX4_MAIN_AUTO, fl.PX4_SUB_LOITER)
REPOSITION_CHANGE_MODE = 1     # MAV_DO_REPOSITION_FLAGS_CHANGE_MODE


class Navigation:
    """Mission mode, reposition and speed commands (state lives in the Vehicle)."""

    # ------------------------------------------------------------------ mission hooks
    def on_mission_complete(self, p_est: np.ndarray) -> None:
        """End of the mission: loiter where it is (still in the mission mode), or stay landed."""
        self._event("mission", "mission complete", mav.MAV_SEVERITY_INFO)
        if self.behaviour == B_MISSION:
            self._hold_here(p_est)

    def on_mission_landed(self, t: float) -> None:
        self.behaviour = B_GROUND
        self.landed_t = t
        self._event("landed", "landed (mission)")

    # ------------------------------------------------------------------ missions, goto
    def _enter_mission_mode(self, p_est: np.ndarray) -> int:
        """PX4 AUTO.MISSION / ArduPilot AUTO, with the firmwares' preconditions."""
        plan = self.mission
        if not plan.flyable(self.px4):
            if self.px4:
                self._event("rejected", "Mission rejected: no valid mission available",
                            mav.MAV_SEVERITY_CRITICAL)
                return R.MAV_RESULT_TEMPORARILY_REJECTED
            self._event("rejected", "Mode change to AUTO failed: no mission",
                        mav.MAV_SEVERITY_WARNING)
            return R.MAV_RESULT_FAILED
        if not self.px4 and self.armed and not self.in_air() and \
                plan.items[max(plan.seq, 1)].command != ms.NAV_TAKEOFF:
            self._event("rejected", "Auto: Missing Takeoff Cmd", mav.MAV_SEVERITY_WARNING)
            return R.MAV_RESULT_FAILED
        self._set_mode(PX4_MISSION if self.px4 else fl.AP_AUTO)
        if self.armed and (self.flying() or self.px4 or
                           plan.items[max(plan.seq, 1)].command == ms.NAV_TAKEOFF):
            self._run_mission(p_est)
        return R.MAV_RESULT_ACCEPTED

    def _run_mission(self, p_est: np.ndarray) -> None:
        if self.mission.state == ms.STATE_COMPLETE:
            self.mission.set_current(self.mission.first(self.px4))
        self.behaviour = B_MISSION
        self.hold_speed_m_s = math.nan
        self.landed_t = math.nan
        ms.start(self, p_est)
        self._event("mission", f"mission started at item {self.mission.seq}")

    def _mission_start(self, first: float, tg: float, p_est: np.ndarray) -> int:
        """MAV_CMD_MISSION_START: switch to the mission mode from item ``first`` (0: current)."""
        if math.isfinite(first) and first >= 1 and not self.mission.set_current(int(first)):
            return R.MAV_RESULT_DENIED
        if self.in_mission_mode() and self.armed and self.behaviour != B_MISSION:
            self._run_mission(p_est)
            return R.MAV_RESULT_ACCEPTED
        return self._enter_mission_mode(p_est)

    def mission_replaced(self, p_est: np.ndarray) -> None:
        """A new mission was uploaded or the mission cleared: stop flying the old one."""
        if self.behaviour == B_MISSION:
            self._hold_here(p_est)

    def reposition(self, target_ned_m: np.ndarray, speed: float, flags: float,
                   p_est: np.ndarray) -> int:
        """MAV_CMD_DO_REPOSITION: fly to ``target`` (NaN components: keep) and hold there.
        PX4 switches to Hold (AUTO.LOITER); ArduPilot needs GUIDED or the change-mode flag."""
        change = math.isfinite(flags) and int(flags) & REPOSITION_CHANGE_MODE
        if self.px4:
            if not change and self.mode != PX4_HOLD:
                return R.MAV_RESULT_DENIED
            self._set_mode(PX4_HOLD, "reposition")
        else:
            if not change and self.mode != fl.AP_GUIDED:
                return R.MAV_RESULT_DENIED
            self._set_mode(fl.AP_GUIDED, "reposition")
        goal = np.where(np.isnan(target_ned_m), p_est, target_ned_m)
        if not self.flying():
            return R.MAV_RESULT_ACCEPTED
        self.behaviour = B_HOLD
        self.hold_ned_m = goal
        self.hold_speed_m_s = (float(min(speed, self.limits["SIM_V_MAX"]))
                               if math.isfinite(speed) and speed > 0 else ms.cruise_m_s(self))
        self._event("reposition", "reposition to %.1f %.1f %.1f" % tuple(goal))
        return R.MAV_RESULT_ACCEPTED

    def _change_speed(self, kind: float, speed: float) -> int:
        """MAV_CMD_DO_CHANGE_SPEED (air or ground speed; −1 no change, −2 default)."""
        if not (math.isfinite(kind) and math.isfinite(speed)):
            return R.MAV_RESULT_DENIED
        if int(kind) not in (0, 1):
            return R.MAV_RESULT_UNSUPPORTED        # climb/descent speed types
        if speed == -2:
            self.speed_m_s = math.nan
        elif speed > 0:
            self.speed_m_s = float(min(speed, self.limits["SIM_V_MAX"]))
        elif speed != -1:
            return R.MAV_RESULT_DENIED
        if math.isfinite(self.hold_speed_m_s):
            self.hold_speed_m_s = ms.cruise_m_s(self)
        return R.MAV_RESULT_ACCEPTED

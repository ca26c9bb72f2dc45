"""One simulated autopilot: arming, modes, takeoff/land/hold, offboard/GUIDED setpoints,
reposition, missions, failsafes, parameters.  Pure logic, no sockets: the server feeds it
decoded input and the fleet's estimated state, and sends what it returns.

Behaviour (what the airframe does, flavour-neutral) is turned into a velocity setpoint for
the world model each control tick (:meth:`Vehicle.velocity_setpoint`): GROUND (inactive),
TAKEOFF (climb at MPC_TKO_SPEED / WPNAV_SPEED_UP to the takeoff altitude), HOLD (P-control
to the hold point), CONTROL (the client's SET_POSITION_TARGET_LOCAL_NED, per axis position
and/or velocity), LAND (descend at MPC_LAND_SPEED / LAND_SPEED), RTL (climb to RTL_RETURN_ALT /
RTL_ALT above home if lower, then home at cruise speed, then land), MISSION (:mod:`sitl.mission`), FALL (disarmed in the air by force: free fall,
then a crash on the ground).  Timers: failsafes (COM_OF_LOSS_T, GUID_TIMEOUT) run on vehicle time; the
"grace" clock ``tg`` (wall time in lockstep, vehicle time otherwise) times the offboard
entry rule (a setpoint within the last 0.5 s, i.e. a stream above 2 Hz) and the
pre-takeoff auto-disarm, which are about how fast a client reacts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mav

from logs.identity import sysid_of
from sitl import flavours as fl
from sitl import mission as ms
from sitl.flavours import (B_CONTROL, B_FALL, B_GROUND, B_HOLD, B_LAND, B_MISSION, B_RTL,
                           B_TAKEOFF, Flavour)
from sitl.hold import KP_POS_1_S, hold_point, hold_velocity
from sitl.navigation import PX4_HOLD, PX4_MISSION, Navigation
from sitl.params import ParamStore

OFFBOARD_ENTRY_AGE_S = 0.5
RTL_CLIMB_TOL_M = 1.0    # RTL leaves for home once within this of its return altitude
SETPOINT_V_ABSURD_M_S = 100.0
SETPOINT_P_ABSURD_M = 1.0e5
R = mav  # MAV_RESULT_* and friends
_IGN_POS = (mav.POSITION_TARGET_TYPEMASK_X_IGNORE, mav.POSITION_TARGET_TYPEMASK_Y_IGNORE,
            mav.POSITION_TARGET_TYPEMASK_Z_IGNORE)
_IGN_VEL = (mav.POSITION_TARGET_TYPEMASK_VX_IGNORE, mav.POSITION_TARGET_TYPEMASK_VY_IGNORE,
            mav.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
_IGN_ACC = 64 | 128 | 256
_FRAMES = (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_LOCAL_OFFSET_NED, mav.MAV_FRAME_BODY_NED,
           mav.MAV_FRAME_BODY_OFFSET_NED)
G_M_S2 = 9.80665
FORCE_ARM_DISARM, AP_FORCE_ARM = 21196.0, 2989.0   # param2 force values (see _forced)


@dataclass
class Vehicle(Navigation):
    """State of one simulated autopilot.  Positions are NED metres about the shared home."""

    index: int
    flavour: Flavour
    home_ned_m: np.ndarray                       # this vehicle's home (its spawn point)
    limits: dict                                 # SIM_* read-only values
    params: ParamStore | None = None
    armed: bool = False
    behaviour: int = B_GROUND
    mode: object = None
    hold_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    takeoff_alt_m: float = 2.5
    sp_pos: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    sp_vel: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    sp_yaw: float = math.nan
    sp_is_velocity: bool = False
    yaw_rad: float = 0.0
    last_sp_t: float = -math.inf      # vehicle time of the last valid setpoint
    last_sp_tg: float = -math.inf     # grace clock of the last valid setpoint
    sp_stamp_ms: int = -1             # newest setpoint time_boot_ms seen (lockstep)
    armed_tg: float = 0.0
    landed_t: float = math.nan
    alt_m: float = 0.0                # true height above ground (m), updated every tick
    hold_speed_m_s: float = math.nan  # horizontal speed cap of a reposition (NaN: hold cap)
    speed_m_s: float = math.nan       # DO_CHANGE_SPEED override of the cruise speed
    fall_from_m: float = math.nan     # height where a forced disarm started a fall
    mission: ms.MissionPlan = field(default_factory=ms.MissionPlan)
    events: list = field(default_factory=list)    # (kind, text) for the log
    notices: list = field(default_factory=list)   # (severity, text) STATUSTEXT to send

    def __post_init__(self) -> None:
        self.sysid = sysid_of(self.index)
        if self.params is None:
            self.params = ParamStore(self.flavour, self.limits)
        for k in ("MAV_SYS_ID", "SYSID_THISMAV"):
            if k in self.params.values:
                self.params.force(k, self.sysid)
        self.mode = PX4_HOLD if self.flavour.is_px4 else fl.AP_STABILIZE
        self.hold_ned_m = np.array(self.home_ned_m, dtype=float)

    # ------------------------------------------------------------------ helpers
    def p(self, name: str) -> float:
        """A parameter as the model uses it (clamped to its meaningful range)."""
        return self.params.effective(name)

    def in_mission_mode(self) -> bool:
        return self.mode == (PX4_MISSION if self.px4 else fl.AP_AUTO)

    @property
    def px4(self) -> bool:
        return self.flavour.is_px4

    def mode_name(self) -> str:
        return fl.mode_name(self.flavour, self.mode)

    def custom_mode(self) -> int:
        return fl.px4_custom_mode(*self.mode) if self.px4 else int(self.mode)

    def in_air(self) -> bool:
        return self.behaviour != B_GROUND

    def flying(self) -> bool:
        """Airborne under power (not on the ground, not falling)."""
        return self.behaviour not in (B_GROUND, B_FALL)

    def under_control(self, t: float) -> bool:
        """Under offboard control (blocks the lockstep clock): PX4 in OFFBOARD (armed or
        not); ArduPilot armed in GUIDED with a setpoint within GUID_TIMEOUT."""
        if self.px4:
            return self.mode == (fl.PX4_MAIN_OFFBOARD, 0)
        return (self.mode == fl.AP_GUIDED and self.armed
                and t - self.last_sp_t <= self.p("GUID_TIMEOUT"))

    def _event(self, kind: str, text: str, severity: int | None = None) -> None:
        self.events.append((kind, text))
        if severity is not None:
            self.notices.append((severity, text))

    def _set_mode(self, mode, why: str = "") -> None:
        if mode != self.mode:
            old = self.mode_name()
            self.mode = mode
            self._event("mode", f"{old} -> {self.mode_name()}{' (' + why + ')' if why else ''}")

    def _hold_here(self, p_est: np.ndarray, v_est: np.ndarray | None = None) -> None:
        """Brake and hold: the hold point is where a zero-velocity command stops (p + v·tau)."""
        self.hold_ned_m = np.array(p_est, dtype=float)
        self.hold_speed_m_s = math.nan
        if v_est is not None:
            hold_point(self.hold_ned_m, np.asarray(v_est, dtype=float),
                       float(self.limits["SIM_TAU"]), self.hold_ned_m)
        if self.flying():
            self.behaviour = B_HOLD

    def _disarm(self, why: str) -> None:
        self.armed = False
        self.landed_t = math.nan
        if self.behaviour != B_GROUND and self.alt_m > 0.1:
            self.behaviour = B_FALL          # motors off in the air: it falls
            self.fall_from_m = self.alt_m
            self._event("arming", f"disarmed in the air ({why}): falling",
                        mav.MAV_SEVERITY_EMERGENCY)
            return
        self.behaviour = B_GROUND
        self._event("arming", f"disarmed ({why})", mav.MAV_SEVERITY_INFO)

    # ------------------------------------------------------------------ commands
    def command(self, cmd: int, prm: tuple, t: float, tg: float, p_est: np.ndarray) -> int:
        """Execute a COMMAND_LONG / COMMAND_INT; returns the MAV_RESULT for the ACK."""
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm(prm[0] > 0.5, self._forced(prm[0] > 0.5, prm[1]), tg, p_est)
        if cmd == mav.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(prm[6], tg, p_est)
        if cmd == mav.MAV_CMD_NAV_LAND:
            if not self.in_air():
                return R.MAV_RESULT_ACCEPTED if self.px4 else R.MAV_RESULT_FAILED
            self._set_mode((fl.PX4_MAIN_AUTO, fl.PX4_SUB_LAND) if self.px4 else fl.AP_LAND)
            self._begin(B_LAND, p_est)
            return R.MAV_RESULT_ACCEPTED
        if cmd == mav.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return self._set_mode_cmd(
                (fl.PX4_MAIN_AUTO, fl.PX4_SUB_RTL) if self.px4 else fl.AP_RTL, tg, p_est)
        if cmd == mav.MAV_CMD_NAV_LOITER_UNLIM:
            return self._set_mode_cmd(
                (fl.PX4_MAIN_AUTO, fl.PX4_SUB_LOITER) if self.px4 else fl.AP_LOITER, tg, p_est)
        if cmd == mav.MAV_CMD_DO_CHANGE_SPEED:
            return self._change_speed(prm[0], prm[1])
        if cmd == mav.MAV_CMD_MISSION_START:
            return self._mission_start(prm[0], tg, p_est)
        if cmd == mav.MAV_CMD_DO_SET_MISSION_CURRENT:
            ok = math.isfinite(prm[0]) and self.mission.set_current(int(prm[0]))
            if ok and self.behaviour in (B_HOLD, B_MISSION) and self.in_mission_mode() \
                    and self.armed:
                self._run_mission(p_est)
            return R.MAV_RESULT_ACCEPTED if ok else R.MAV_RESULT_DENIED
        if cmd == mav.MAV_CMD_DO_SET_MODE:
            if self.px4:
                main = int(prm[1]) if math.isfinite(prm[1]) else -1
                sub = int(prm[2]) if math.isfinite(prm[2]) else 0
                if main != fl.PX4_MAIN_AUTO:
                    sub = 0
                return self._set_mode_cmd((main, sub), tg, p_est)
            return self._set_mode_cmd(int(prm[1]) if math.isfinite(prm[1]) else -1, tg, p_est)
        return R.MAV_RESULT_UNSUPPORTED

    def _forced(self, arm: bool, param2: float) -> bool:
        """Force value of MAV_CMD_COMPONENT_ARM_DISARM: 21196 (both firmwares, arm and
        disarm); ArduPilot also arms past its checks on its magic_force_arm_value 2989
        (what MAVProxy's ``arm throttle force`` sends; GCS_Common.cpp)."""
        if abs(param2 - FORCE_ARM_DISARM) < 0.5:
            return True
        return arm and not self.px4 and abs(param2 - AP_FORCE_ARM) < 0.5

    def _arm(self, arm: bool, force: bool, tg: float, p_est: np.ndarray) -> int:
        if arm:
            if self.armed:
                return R.MAV_RESULT_ACCEPTED
            if not self.px4 and self.mode not in (fl.AP_STABILIZE, fl.AP_ALT_HOLD, fl.AP_GUIDED,
                                                  fl.AP_LOITER, fl.AP_POSHOLD) and not force:
                self._event("rejected", "Arm: Mode not armable", mav.MAV_SEVERITY_CRITICAL)
                return R.MAV_RESULT_FAILED
            if self.px4 and self.mode == (fl.PX4_MAIN_OFFBOARD, 0) and \
                    tg - self.last_sp_tg > OFFBOARD_ENTRY_AGE_S and not force:
                self._event("rejected", "Arming denied: no offboard signal",
                            mav.MAV_SEVERITY_CRITICAL)
                return R.MAV_RESULT_TEMPORARILY_REJECTED
            if self.behaviour == B_FALL:
                self._event("rejected", "Arming denied: vehicle is falling",
                            mav.MAV_SEVERITY_CRITICAL)
                return R.MAV_RESULT_TEMPORARILY_REJECTED if self.px4 else R.MAV_RESULT_FAILED
            self.armed = True
            self.armed_tg = tg
            self.hold_ned_m = np.array(p_est, dtype=float)
            self._event("arming", "armed", mav.MAV_SEVERITY_INFO)
            if self.px4 and self.mode == (fl.PX4_MAIN_AUTO, fl.PX4_SUB_TAKEOFF):
                self._begin(B_TAKEOFF, p_est)
            elif self.px4 and self.mode == PX4_MISSION and self.mission.flyable(True):
                self._run_mission(p_est)
            return R.MAV_RESULT_ACCEPTED
        if not self.armed:
            return R.MAV_RESULT_ACCEPTED
        if self.in_air() and self.alt_m > 0.1 and not force:
            self._event("rejected", "Disarming denied: not landed", mav.MAV_SEVERITY_CRITICAL)
            return R.MAV_RESULT_TEMPORARILY_REJECTED if self.px4 else R.MAV_RESULT_FAILED
        self._disarm("command" + (", forced" if force else ""))
        return R.MAV_RESULT_ACCEPTED

    def _takeoff(self, p7: float, tg: float, p_est: np.ndarray) -> int:
        home_alt = -float(self.home_ned_m[2])
        if self.px4:
            # PX4: param7 is AMSL; NaN (MAVSDK sends NaN) means MIS_TAKEOFF_ALT above home
            alt = p7 - self.limits["home_amsl_m"] - home_alt if math.isfinite(p7) else math.nan
            self.takeoff_alt_m = home_alt + (alt if math.isfinite(alt) and alt >= 1.0
                                             else self.p("MIS_TAKEOFF_ALT"))
            if self.in_air():
                self.takeoff_alt_m = max(self.takeoff_alt_m, -float(p_est[2]))
            self._set_mode((fl.PX4_MAIN_AUTO, fl.PX4_SUB_TAKEOFF))
            if self.armed:
                self._begin(B_TAKEOFF, p_est)
            return R.MAV_RESULT_ACCEPTED
        # ArduCopter: GUIDED (or AUTO) only, armed, landed; param7 relative altitude
        if self.mode != fl.AP_GUIDED or not self.armed or self.in_air():
            why = ("not in GUIDED" if self.mode != fl.AP_GUIDED else
                   "not armed" if not self.armed else "already flying")
            self._event("rejected", f"Takeoff rejected: {why}", mav.MAV_SEVERITY_WARNING)
            return R.MAV_RESULT_FAILED
        alt = p7 if math.isfinite(p7) and p7 > 0 else 1.0
        self.takeoff_alt_m = home_alt + alt
        self._begin(B_TAKEOFF, p_est)
        return R.MAV_RESULT_ACCEPTED

    def _begin(self, behaviour: int, p_est: np.ndarray) -> None:
        if self.behaviour == B_FALL:
            return                     # motors off: nothing to command
        self.hold_ned_m = np.array(p_est, dtype=float)
        self.hold_speed_m_s = math.nan
        self.behaviour = behaviour
        if behaviour == B_TAKEOFF:
            self._event("takeoff", f"takeoff to {self.takeoff_alt_m:.1f} m")
        elif behaviour == B_RTL:
            # PX4 climbs to RTL_RETURN_ALT (m) above home first, ArduPilot to RTL_ALT (cm;
            # 0: the current altitude); higher up, both return at the current altitude
            ret = self.p("RTL_RETURN_ALT") if self.px4 else self.p("RTL_ALT") / 100.0
            above = float(self.home_ned_m[2] - p_est[2])
            self.hold_ned_m[2] = self.home_ned_m[2] - max(above, ret)

    def _set_mode_cmd(self, mode, tg: float, p_est: np.ndarray) -> int:
        """Mode change with the firmware's acceptance rules."""
        if self.px4:
            main, sub = mode
            if (main, sub) == (fl.PX4_MAIN_OFFBOARD, 0):
                if tg - self.last_sp_tg > OFFBOARD_ENTRY_AGE_S:
                    self._event("rejected", "Switching to Offboard is currently not available",
                                mav.MAV_SEVERITY_CRITICAL)
                    return R.MAV_RESULT_TEMPORARILY_REJECTED
                self._set_mode(mode)
                if self.armed:
                    self.behaviour = B_CONTROL
                return R.MAV_RESULT_ACCEPTED
            if main != fl.PX4_MAIN_AUTO or sub not in (fl.PX4_SUB_LOITER, fl.PX4_SUB_TAKEOFF,
                                                         fl.PX4_SUB_LAND, fl.PX4_SUB_RTL,
                                                         fl.PX4_SUB_MISSION):
                self._event("rejected", "Switching to this mode is currently not available "
                            "(no manual control)", mav.MAV_SEVERITY_CRITICAL)
                return R.MAV_RESULT_TEMPORARILY_REJECTED
            if sub == fl.PX4_SUB_TAKEOFF:
                return self._takeoff(math.nan, tg, p_est)
            if sub == fl.PX4_SUB_MISSION:
                return self._enter_mission_mode(p_est)
            self._set_mode(mode)
            if not self.in_air():
                return R.MAV_RESULT_ACCEPTED
            self._begin({fl.PX4_SUB_LOITER: B_HOLD, fl.PX4_SUB_LAND: B_LAND,
                         fl.PX4_SUB_RTL: B_RTL}[sub], p_est)
            return R.MAV_RESULT_ACCEPTED
        if mode not in fl.AP_MODE_NAMES:
            self._event("rejected", "Flight mode change failed", mav.MAV_SEVERITY_WARNING)
            return R.MAV_RESULT_FAILED
        if mode == fl.AP_AUTO:
            return self._enter_mission_mode(p_est)
        if mode == fl.AP_RTL and not self.in_air():
            return R.MAV_RESULT_FAILED
        self._set_mode(mode)
        if self.in_air():
            self._begin(B_LAND if mode == fl.AP_LAND else B_RTL if mode == fl.AP_RTL
                        else B_HOLD, p_est)
        return R.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ setpoints
    def reject_setpoint(self, why: str, p_est: np.ndarray, v_est: np.ndarray | None) -> str:
        """A setpoint that cannot be flown: say so and hold (if it was in control)."""
        self._event("rejected", f"setpoint rejected: {why}; holding", mav.MAV_SEVERITY_WARNING)
        if self.behaviour == B_CONTROL:
            self._hold_here(p_est, v_est)
        return why

    def setpoint(self, f: tuple, t: float, tg: float, p_est: np.ndarray,
                 v_est: np.ndarray | None = None) -> str | None:
        """SET_POSITION_TARGET_LOCAL_NED fields (wire order); returns a rejection text or None."""
        (stamp, x, y, z, vx, vy, vz, _ax, _ay, _az, yaw, _yr, mask, _ts, _tc, frame) = f
        self.sp_stamp_ms = max(self.sp_stamp_ms, int(stamp))
        pos = np.array([x, y, z])
        vel = np.array([vx, vy, vz])
        use_p = np.array([not mask & b for b in _IGN_POS])
        use_v = np.array([not mask & b for b in _IGN_VEL])
        use_yaw = not mask & mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE
        why = None
        if frame not in _FRAMES:
            why = f"unsupported frame {frame}"
        elif not (use_p.any() or use_v.any()):
            why = "acceleration/force-only setpoints unsupported" if (mask & _IGN_ACC) != _IGN_ACC \
                else "setpoint ignores every field"
        elif not (np.isfinite(pos[use_p]).all() and np.isfinite(vel[use_v]).all()
                  and (not use_yaw or math.isfinite(yaw))):
            why = "non-finite setpoint"
        elif (np.abs(pos[use_p]) > SETPOINT_P_ABSURD_M).any() or \
                float(np.linalg.norm(np.where(use_v, vel, 0.0))) > SETPOINT_V_ABSURD_M_S:
            why = "absurd setpoint"
        if why is not None:
            return self.reject_setpoint(why, p_est, v_est)
        if frame in (mav.MAV_FRAME_BODY_NED, mav.MAV_FRAME_BODY_OFFSET_NED):
            c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
            pos[:2] = (c * pos[0] - s * pos[1], s * pos[0] + c * pos[1])
            vel[:2] = (c * vel[0] - s * vel[1], s * vel[0] + c * vel[1])
        if frame != mav.MAV_FRAME_LOCAL_NED:
            pos = pos + p_est
        self.sp_pos = np.where(use_p, pos, np.nan)
        self.sp_vel = np.where(use_v, vel, np.nan)
        self.sp_is_velocity = not use_p.any()
        self.sp_yaw = yaw if use_yaw else math.nan
        self.last_sp_t, self.last_sp_tg = t, tg
        if self.px4:
            if self.mode == (fl.PX4_MAIN_OFFBOARD, 0) and self.armed:
                if self.behaviour != B_CONTROL:
                    self._event("control", "offboard setpoints resumed")
                self.behaviour = B_CONTROL
        elif self.mode == fl.AP_GUIDED and self.armed and self.in_air():
            self.behaviour = B_CONTROL
        return None

    # ------------------------------------------------------------------ per tick
    def pre_tick(self, t: float, tg: float, p_est: np.ndarray, v_est: np.ndarray) -> None:
        """Failsafes and timers evaluated at the start of a control period."""
        if self.px4 and self.mode == (fl.PX4_MAIN_OFFBOARD, 0) and \
                t - self.last_sp_t > self.p("COM_OF_LOSS_T"):
            self._set_mode((fl.PX4_MAIN_AUTO, fl.PX4_SUB_LOITER), "offboard lost")
            self._hold_here(p_est, v_est)
            self._event("failsafe", "Failsafe activated: no offboard signal, holding",
                        mav.MAV_SEVERITY_CRITICAL)
        if self.behaviour == B_CONTROL and not self.px4 and self.sp_is_velocity and \
                t - self.last_sp_t > self.p("GUID_TIMEOUT"):
            self._hold_here(p_est, v_est)
            self._event("failsafe", "GUIDED velocity timeout: stopping")
        if self.armed and self.behaviour == B_GROUND:
            delay = self.p("COM_DISARM_PRFLT") if self.px4 else self.p("DISARM_DELAY")
            if math.isfinite(self.landed_t):
                land_delay = self.p("COM_DISARM_LAND") if self.px4 else 1.0
                if t - self.landed_t >= land_delay:
                    self._disarm("landed")
            elif delay > 0 and tg - self.armed_tg >= delay:
                self._disarm("no takeoff")

    def velocity_setpoint(self, p_est: np.ndarray) -> np.ndarray:
        """The velocity the autopilot commands the airframe to for the next period (NED)."""
        b = self.behaviour
        if b in (B_GROUND, B_FALL):
            return np.zeros(3)
        if b == B_MISSION:
            return ms.velocity(self, p_est)
        hold = self.hold_ned_m
        if b == B_HOLD and math.isfinite(self.hold_speed_m_s):
            climb = self.p("MPC_TKO_SPEED") if self.px4 else self.p("WPNAV_SPEED_UP") / 100.0
            return ms.goto_velocity(p_est, hold, self.hold_speed_m_s, climb, max(climb, 1.0))
        out = np.empty(3)
        hold_velocity(hold, np.asarray(p_est, dtype=float), out)
        if b == B_TAKEOFF:
            climb = self.p("MPC_TKO_SPEED") if self.px4 else self.p("WPNAV_SPEED_UP") / 100.0
            out[2] = max(-climb, min(climb, KP_POS_1_S * (-self.takeoff_alt_m - p_est[2])))
            out[2] = min(out[2], -0.3) if -p_est[2] < self.takeoff_alt_m - 0.6 else out[2]
        elif b == B_LAND:
            out[2] = self.p("MPC_LAND_SPEED") if self.px4 else self.p("LAND_SPEED") / 100.0
        elif b == B_RTL:
            climb = self.p("MPC_TKO_SPEED") if self.px4 else self.p("WPNAV_SPEED_UP") / 100.0
            out[2] = max(-climb, min(climb, out[2]))
            if p_est[2] < hold[2] + RTL_CLIMB_TOL_M:       # at the return altitude: go home
                cruise = ms.cruise_m_s(self)
                d = self.home_ned_m[:2] - p_est[:2]
                dist = float(np.hypot(*d))
                out[:2] = d * min(cruise, KP_POS_1_S * dist) / dist if dist > 1e-6 else 0.0
        elif b == B_CONTROL:
            pos_err = np.where(np.isnan(self.sp_pos), 0.0, KP_POS_1_S * (self.sp_pos - p_est))
            ff = np.where(np.isnan(self.sp_vel), 0.0, self.sp_vel)
            free = np.isnan(self.sp_pos) & np.isnan(self.sp_vel)
            out = np.where(free, out, pos_err + ff)
        if math.isfinite(self.sp_yaw) and b == B_CONTROL:
            self.yaw_rad = self.sp_yaw
        elif out[0] * out[0] + out[1] * out[1] > 0.25:
            self.yaw_rad = math.atan2(out[1], out[0])
        return out

    def post_tick(self, t: float, p_true: np.ndarray, p_est: np.ndarray,
                  v_est: np.ndarray) -> None:
        """Transitions that depend on where the airframe got to."""
        alt = self.alt_m = -float(p_true[2])
        if self.behaviour == B_MISSION:
            ms.progress(self, t, alt, p_est)
        elif self.behaviour == B_FALL and alt <= 1e-3:
            h = self.fall_from_m
            speed = math.sqrt(2.0 * G_M_S2 * h) if math.isfinite(h) else 0.0
            self.behaviour = B_GROUND
            self.fall_from_m = math.nan
            self._event("crash", f"crashed: fell {h:.1f} m, hit the ground at {speed:.1f} m/s",
                        mav.MAV_SEVERITY_EMERGENCY)
        elif self.behaviour == B_TAKEOFF and -float(p_est[2]) >= self.takeoff_alt_m - 0.25 \
                and abs(float(v_est[2])) < 0.3:
            hold = np.array([self.hold_ned_m[0], self.hold_ned_m[1], -self.takeoff_alt_m])
            self.behaviour = B_HOLD
            self.hold_ned_m = hold
            self._event("takeoff", "takeoff complete")
            if self.px4:
                self._set_mode((fl.PX4_MAIN_AUTO, fl.PX4_SUB_LOITER), "takeoff complete")
        elif self.behaviour == B_RTL and \
                float(np.hypot(*(self.home_ned_m[:2] - p_est[:2]))) < 1.0:
            self._begin(B_LAND, p_est)
            if self.px4:
                self._set_mode((fl.PX4_MAIN_AUTO, fl.PX4_SUB_LAND), "RTL at home")
            else:
                self._set_mode(fl.AP_LAND, "RTL at home")
        elif self.behaviour == B_LAND and alt <= 1e-3:
            self.behaviour = B_GROUND
            self.landed_t = t
            self._event("landed", "landed")

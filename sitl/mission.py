"""Mission logic of one simulated autopilot: the stored plan and how a multirotor flies it.

Pure logic, no sockets: :mod:`sitl.mission_protocol` fills :class:`MissionPlan` from the
wire (upload/download/clear/set-current); :class:`sitl.autopilot.Vehicle` calls
:func:`start`, :func:`velocity` and :func:`progress` while it is in PX4 AUTO.MISSION or
ArduPilot AUTO.  Items: NAV_WAYPOINT (hold time param1, acceptance radius param2),
NAV_LOITER_TIME (param1 s), NAV_TAKEOFF, NAV_LAND, NAV_RETURN_TO_LAUNCH and
DO_CHANGE_SPEED (param2 m/s; −1 no change, −2 default); lat/lon 0 means "here".
ArduPilot keeps the home position as item 0 and flies from item 1; PX4 flies from item 0.
A PX4 vehicle armed on the ground in mission mode climbs to MIS_TAKEOFF_ALT (or the first
item's altitude, if higher) before its first item, as PX4's navigator does.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mav

NAV_WAYPOINT, NAV_LOITER_TIME = mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_LOITER_TIME
NAV_RTL, NAV_LAND = mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, mav.MAV_CMD_NAV_LAND
NAV_TAKEOFF, DO_CHANGE_SPEED = mav.MAV_CMD_NAV_TAKEOFF, mav.MAV_CMD_DO_CHANGE_SPEED
SUPPORTED_ITEMS = (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RTL, NAV_LAND, NAV_TAKEOFF, DO_CHANGE_SPEED)
NAV_ITEMS = (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LAND, NAV_TAKEOFF)   # items with a position
ABS_FRAMES = (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT)
REL_FRAMES = (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
              mav.MAV_FRAME_GLOBAL_TERRAIN_ALT, mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
MAX_ITEMS = 500
STATE_NONE, STATE_NOT_STARTED = mav.MISSION_STATE_NO_MISSION, mav.MISSION_STATE_NOT_STARTED
STATE_ACTIVE, STATE_PAUSED = mav.MISSION_STATE_ACTIVE, mav.MISSION_STATE_PAUSED
STATE_COMPLETE = mav.MISSION_STATE_COMPLETE
KP_1_S = 0.5
Z_TOL_M = 1.0            # altitude tolerance of a reached waypoint (GPS noise ~0.7 m)

# phases of the current item
GO, WAIT, DESCEND, CLIMB = 0, 1, 2, 3


@dataclass
class MissionItem:
    """One stored item: wire fields (x, y in 1e-7 deg, as MISSION_ITEM_INT) and, for items
    with a position, its NED target about the shared origin (NaN where "here")."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    params: tuple          # param1..param4
    x: int
    y: int
    z: float
    target_ned_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))


@dataclass
class MissionPlan:
    """The stored mission and its execution state."""

    items: list = field(default_factory=list)
    seq: int = 0
    state: int = STATE_NONE
    phase: int = GO
    goal_ned_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    wait_until_t: float = math.nan
    reached: list = field(default_factory=list)       # seqs to report (MISSION_ITEM_REACHED)
    current_dirty: bool = False                       # MISSION_CURRENT to send now
    invalid: str | None = None                        # why PX4's feasibility check refused it

    def first(self, px4: bool) -> int:
        return 0 if px4 else min(1, len(self.items))

    def flyable(self, px4: bool) -> bool:
        return len(self.items) > self.first(px4) and self.invalid is None

    def replace(self, items: list, px4: bool, invalid: str | None = None) -> None:
        self.items = items
        self.invalid = invalid
        self.seq = self.first(px4) if items else 0
        self.state = STATE_NOT_STARTED if self.flyable(px4) else STATE_NONE
        self.current_dirty = True

    def set_current(self, seq: int) -> bool:
        if not 0 <= seq < len(self.items):
            return False
        self.seq = seq
        self.phase = GO
        self.current_dirty = True
        if self.state == STATE_COMPLETE:
            self.state = STATE_NOT_STARTED
        return True


def cruise_m_s(v) -> float:
    """Horizontal speed of the auto modes (DO_CHANGE_SPEED overrides the parameter)."""
    if math.isfinite(v.speed_m_s):
        return v.speed_m_s
    return v.p("MPC_XY_CRUISE") if v.px4 else v.p("WPNAV_SPEED") / 100.0


def _climb_m_s(v) -> float:
    return v.p("MPC_TKO_SPEED") if v.px4 else v.p("WPNAV_SPEED_UP") / 100.0


def _land_m_s(v) -> float:
    return v.p("MPC_LAND_SPEED") if v.px4 else v.p("LAND_SPEED") / 100.0


def _radius_m(v, item: MissionItem) -> float:
    r = item.params[1]
    if math.isfinite(r) and r > 0:
        return float(r)
    return v.p("NAV_ACC_RAD") if v.px4 else v.p("WPNAV_RADIUS") / 100.0


def goto_velocity(p_est: np.ndarray, goal: np.ndarray, speed_xy: float, climb: float,
                  descend: float) -> np.ndarray:
    """P-control toward ``goal`` with the horizontal speed and the climb/descent rates capped."""
    out = KP_1_S * (goal - p_est)
    h = float(np.hypot(out[0], out[1]))
    if h > speed_xy > 0:
        out[:2] *= speed_xy / h
    out[2] = min(max(out[2], -climb), descend)
    return out


def start(v, p_est: np.ndarray) -> None:
    """Begin (or resume) the current item; PX4 on the ground first climbs."""
    plan = v.mission
    plan.seq = max(plan.seq, plan.first(v.px4))
    plan.state = STATE_ACTIVE
    plan.current_dirty = True
    _enter(v, p_est)
    if plan.state == STATE_ACTIVE and v.alt_m < 0.5 and v.px4 and \
            plan.items[plan.seq].command != NAV_TAKEOFF:
        alt = max(v.p("MIS_TAKEOFF_ALT"), -float(np.nan_to_num(plan.goal_ned_m[2], nan=0.0))
                  + float(v.home_ned_m[2]))
        plan.phase = CLIMB
        v.takeoff_alt_m = -float(v.home_ned_m[2]) + alt
        v.hold_ned_m = np.array(p_est, dtype=float)


def _enter(v, p_est: np.ndarray) -> None:
    """Set up the current item (DO items execute at once and count as reached)."""
    plan = v.mission
    while plan.seq < len(plan.items):
        item = plan.items[plan.seq]
        if item.command == DO_CHANGE_SPEED:
            sp = item.params[1]
            if sp == -2:
                v.speed_m_s = math.nan
            elif math.isfinite(sp) and sp > 0:
                v.speed_m_s = float(min(sp, v.limits["SIM_V_MAX"]))
            _reached(v, p_est, advance=False)
            if plan.state == STATE_COMPLETE:
                return
            continue
        goal = np.array(item.target_ned_m, dtype=float)
        here = np.isnan(goal)
        goal[here] = p_est[here]
        if item.command == NAV_TAKEOFF:
            goal[:2] = p_est[:2]
        elif item.command == NAV_LAND:
            goal[2] = p_est[2]
        elif item.command == NAV_RTL:
            goal = np.array([v.home_ned_m[0], v.home_ned_m[1], p_est[2]])
        plan.goal_ned_m = goal
        plan.phase = GO
        plan.wait_until_t = math.nan
        return
    _complete(v, p_est)


def _reached(v, p_est: np.ndarray, advance: bool = True) -> None:
    plan = v.mission
    plan.reached.append(plan.seq)
    plan.seq += 1
    plan.current_dirty = True
    if plan.seq >= len(plan.items):
        plan.seq = len(plan.items) - 1
        _complete(v, p_est)
    elif advance:
        _enter(v, p_est)


def _complete(v, p_est: np.ndarray) -> None:
    plan = v.mission
    plan.state = STATE_COMPLETE
    plan.seq = max(0, len(plan.items) - 1)
    plan.current_dirty = True
    v.on_mission_complete(p_est)


def velocity(v, p_est: np.ndarray) -> np.ndarray:
    """Velocity setpoint (NED m/s) for the current item."""
    plan = v.mission
    item = plan.items[plan.seq]
    climb, land = _climb_m_s(v), _land_m_s(v)
    if plan.phase == CLIMB or item.command == NAV_TAKEOFF:
        alt = v.takeoff_alt_m if plan.phase == CLIMB else -float(plan.goal_ned_m[2])
        goal = np.array([v.hold_ned_m[0], v.hold_ned_m[1], -alt])
        return goto_velocity(p_est, goal, 3.0, climb, land)
    if plan.phase == DESCEND:
        out = goto_velocity(p_est, plan.goal_ned_m, 3.0, climb, land)
        out[2] = land
        return out
    return goto_velocity(p_est, plan.goal_ned_m, cruise_m_s(v), climb, max(land, 1.0))


def progress(v, t: float, alt_true_m: float, p_est: np.ndarray) -> None:
    """Item transitions after a control period (what the navigator checks)."""
    plan = v.mission
    item = plan.items[plan.seq]
    d = plan.goal_ned_m - p_est
    horiz = float(np.hypot(d[0], d[1]))
    if plan.phase == CLIMB:
        if -float(p_est[2]) >= v.takeoff_alt_m - 0.5:
            plan.phase = GO
            _enter(v, p_est)
        return
    cmd = item.command
    if cmd == NAV_TAKEOFF:
        if -float(p_est[2]) >= -float(plan.goal_ned_m[2]) - 0.5:
            _reached(v, p_est)
    elif cmd in (NAV_LAND, NAV_RTL):
        if plan.phase == GO and horiz < 1.0:
            plan.phase = DESCEND
        elif plan.phase == DESCEND and alt_true_m <= 1e-3:
            v.on_mission_landed(t)
            _reached(v, p_est)
    elif cmd in (NAV_WAYPOINT, NAV_LOITER_TIME):
        if plan.phase == GO and horiz <= _radius_m(v, item) and abs(float(d[2])) <= Z_TOL_M:
            hold = item.params[0]
            if math.isfinite(hold) and hold > 0:
                plan.phase = WAIT
                plan.wait_until_t = t + float(hold)
            else:
                _reached(v, p_est)
        elif plan.phase == WAIT and t >= plan.wait_until_t:
            _reached(v, p_est)


def next_target(v, p_est: np.ndarray) -> np.ndarray:
    """Where the vehicle is heading (NED): the broadcast's next position."""
    plan = v.mission
    if plan.state == STATE_ACTIVE and np.isfinite(plan.goal_ned_m).all():
        return plan.goal_ned_m
    return np.asarray(p_est, dtype=float)

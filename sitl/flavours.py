"""What distinguishes a simulated PX4 from a simulated ArduPilot Copter on the wire.

Mode encodings follow PX4's ``px4_custom_mode.h`` (custom_mode = main<<16 | sub<<24) and
ArduCopter's ``mode.h`` (custom_mode = mode number).  Parameter defaults are the
firmwares' defaults for the parameters that matter here; the ``SIM_*`` ones are read-only
views of the world model's limits.  Internal behaviours (what the vehicle physically does)
are flavour-neutral: see :mod:`sitl.autopilot`.
"""
from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mav

from sitl.hold import OFFBOARD_LOSS_S

# flavour-neutral behaviour codes (also the uint8 "mode" written to the MCAP fleet state)
B_GROUND, B_TAKEOFF, B_HOLD, B_CONTROL, B_LAND, B_RTL, B_MISSION, B_FALL = range(8)
BEHAVIOUR_NAMES = {B_GROUND: "GROUND", B_TAKEOFF: "TAKEOFF", B_HOLD: "HOLD",
                   B_CONTROL: "OFFBOARD", B_LAND: "LAND", B_RTL: "RTL", B_MISSION: "MISSION",
                   B_FALL: "FALLING"}

# PX4 main / sub modes (px4_custom_mode.h)
PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO = 1, 2, 3, 4
PX4_MAIN_ACRO, PX4_MAIN_OFFBOARD, PX4_MAIN_STABILIZED = 5, 6, 7
PX4_SUB_READY, PX4_SUB_TAKEOFF, PX4_SUB_LOITER, PX4_SUB_MISSION = 1, 2, 3, 4
PX4_SUB_RTL, PX4_SUB_LAND = 5, 6
PX4_MODE_NAMES = {(PX4_MAIN_AUTO, PX4_SUB_LOITER): "HOLD", (PX4_MAIN_AUTO, PX4_SUB_TAKEOFF): "TAKEOFF",
                  (PX4_MAIN_AUTO, PX4_SUB_LAND): "LAND", (PX4_MAIN_AUTO, PX4_SUB_RTL): "RTL",
                  (PX4_MAIN_OFFBOARD, 0): "OFFBOARD", (PX4_MAIN_AUTO, PX4_SUB_READY): "READY",
                  (PX4_MAIN_AUTO, PX4_SUB_MISSION): "MISSION"}

# ArduCopter mode numbers (ArduCopter/mode.h)
AP_STABILIZE, AP_ALT_HOLD, AP_AUTO, AP_GUIDED, AP_LOITER, AP_RTL = 0, 2, 3, 4, 5, 6
AP_LAND, AP_POSHOLD, AP_BRAKE = 9, 16, 17
AP_MODE_NAMES = {AP_STABILIZE: "STABILIZE", AP_ALT_HOLD: "ALT_HOLD", AP_AUTO: "AUTO",
                 AP_GUIDED: "GUIDED", AP_LOITER: "LOITER", AP_RTL: "RTL", AP_LAND: "LAND",
                 AP_POSHOLD: "POSHOLD", AP_BRAKE: "BRAKE"}

F32, I32, I16, I8 = (mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_INT32,
                    mav.MAV_PARAM_TYPE_INT16, mav.MAV_PARAM_TYPE_INT8)
INT_RANGE = {I32: (-2**31, 2**31 - 1), I16: (-2**15, 2**15 - 1), I8: (-128, 127)}

# name: (default, type, min, max) -- min/max are the firmware's documented meaningful range
PX4_PARAMS: dict[str, tuple[float, int, float, float]] = {
    "COM_OF_LOSS_T": (OFFBOARD_LOSS_S, F32, 0.0, 60.0),  # offboard loss timeout (s)
    "COM_OBL_RC_ACT": (5, I32, 0, 7),             # offboard loss action: 5 = Hold (no RC in SITL)
    "COM_DISARM_PRFLT": (10.0, F32, -1.0, 20.0),  # auto-disarm if no takeoff after arming (s)
    "COM_DISARM_LAND": (2.0, F32, -1.0, 20.0),    # auto-disarm after landing (s)
    "COM_FLTMODE1": (-1, I32, -1, 12),            # RC mode slot 1 (-1 unassigned)
    "MIS_TAKEOFF_ALT": (2.5, F32, 0.0, 80.0),     # takeoff altitude above home (m)
    "MPC_TKO_SPEED": (1.5, F32, 1.0, 5.0),        # takeoff climb rate (m/s)
    "MPC_LAND_SPEED": (0.7, F32, 0.6, 5.0),       # landing descent rate (m/s)
    "MPC_XY_CRUISE": (5.0, F32, 3.0, 20.0),       # auto-mode horizontal speed (m/s)
    "NAV_ACC_RAD": (2.0, F32, 0.05, 200.0),       # waypoint acceptance radius (m)
    "MIS_DIST_1WP": (900.0, F32, 0.0, 10000.0),   # max home -> first waypoint (m; 0 = off)
    "RTL_RETURN_ALT": (60.0, F32, 0.0, 150.0),    # RTL climbs to this above home first (m)
    "MAV_SYS_ID": (1, I32, 1, 250),
    "MAV_TYPE": (2, I32, 0, 50),
}
AP_PARAMS: dict[str, tuple[float, int, float, float]] = {
    "GUID_TIMEOUT": (3.0, F32, 0.1, 5.0),         # guided velocity/accel command timeout (s)
    "DISARM_DELAY": (10, I8, 0, 127),             # auto-disarm when landed (s)
    "PILOT_TKOFF_ALT": (0.0, F32, 0.0, 1000.0),
    "WPNAV_SPEED_UP": (250.0, F32, 10.0, 1000.0),  # climb rate (cm/s)
    "WPNAV_SPEED": (500.0, F32, 20.0, 2000.0),     # horizontal speed in auto modes (cm/s)
    "WPNAV_RADIUS": (200.0, F32, 5.0, 1000.0),     # waypoint radius (cm)
    "LAND_SPEED": (50.0, F32, 30.0, 200.0),        # final descent rate (cm/s)
    "RTL_ALT": (1500, I32, 0, 300000),             # RTL altitude above home (cm; 0 = current)
    "SYSID_THISMAV": (1, I16, 1, 255),
    "FRAME_CLASS": (1, I8, 0, 17),
}
SIM_PARAMS = ("SIM_V_MAX", "SIM_A_MAX", "SIM_TAU")  # read-only views of VehicleParams


@dataclass(frozen=True)
class Flavour:
    """Constants of one autopilot flavour."""

    name: str
    autopilot: int
    params: dict
    capabilities: int
    sw_version: int
    bytewise_params: bool

    @property
    def is_px4(self) -> bool:
        return self.name == "px4"


# what the simulated autopilots really implement (nothing more is advertised)
_CAPS = (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
         | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
         | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
         | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
         | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
PX4 = Flavour("px4", mav.MAV_AUTOPILOT_PX4, PX4_PARAMS,
              _CAPS | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
              (1 << 24) | (15 << 16) | (0 << 8) | 255, True)
ARDUPILOT = Flavour("ardupilot", mav.MAV_AUTOPILOT_ARDUPILOTMEGA, AP_PARAMS,
                    _CAPS | mav.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
                    (4 << 24) | (5 << 16) | (0 << 8) | 255, False)
FLAVOURS = {"px4": PX4, "ardupilot": ARDUPILOT}


def px4_custom_mode(main: int, sub: int) -> int:
    return (main << 16) | (sub << 24)


def mode_name(flavour: Flavour, mode) -> str:
    if flavour.is_px4:
        return PX4_MODE_NAMES.get(tuple(mode), f"PX4({mode[0]},{mode[1]})")
    return AP_MODE_NAMES.get(int(mode), f"MODE{mode}")

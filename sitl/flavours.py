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

# flavour-neutral behaviour codes (also the uint8 "mode" written to the MCAP fleet state)
B_GROUND, B_TAKEOFF, B_HOLD, B_CONTROL, B_LAND, B_RTL = 0, 1, 2, 3, 4, 5
BEHAVIOUR_NAMES = {B_GROUND: "GROUND", B_TAKEOFF: "TAKEOFF", B_HOLD: "HOLD",
                   B_CONTROL: "OFFBOARD", B_LAND: "LAND", B_RTL: "RTL"}

# PX4 main / sub modes (px4_custom_mode.h)
PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO = 1, 2, 3, 4
PX4_MAIN_ACRO, PX4_MAIN_OFFBOARD, PX4_MAIN_STABILIZED = 5, 6, 7
PX4_SUB_READY, PX4_SUB_TAKEOFF, PX4_SUB_LOITER, PX4_SUB_MISSION = 1, 2, 3, 4
PX4_SUB_RTL, PX4_SUB_LAND = 5, 6
PX4_MODE_NAMES = {(PX4_MAIN_AUTO, PX4_SUB_LOITER): "HOLD", (PX4_MAIN_AUTO, PX4_SUB_TAKEOFF): "TAKEOFF",
                  (PX4_MAIN_AUTO, PX4_SUB_LAND): "LAND", (PX4_MAIN_AUTO, PX4_SUB_RTL): "RTL",
                  (PX4_MAIN_OFFBOARD, 0): "OFFBOARD", (PX4_MAIN_AUTO, PX4_SUB_READY): "READY"}

# ArduCopter mode numbers (ArduCopter/mode.h)
AP_STABILIZE, AP_ALT_HOLD, AP_AUTO, AP_GUIDED, AP_LOITER, AP_RTL = 0, 2, 3, 4, 5, 6
AP_LAND, AP_POSHOLD, AP_BRAKE = 9, 16, 17
AP_MODE_NAMES = {AP_STABILIZE: "STABILIZE", AP_ALT_HOLD: "ALT_HOLD", AP_AUTO: "AUTO",
                 AP_GUIDED: "GUIDED", AP_LOITER: "LOITER", AP_RTL: "RTL", AP_LAND: "LAND",
                 AP_POSHOLD: "POSHOLD", AP_BRAKE: "BRAKE"}

F32, I32, I8 = mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_INT32, mav.MAV_PARAM_TYPE_INT8

PX4_PARAMS: dict[str, tuple[float, int]] = {
    "COM_OF_LOSS_T": (1.0, F32),       # offboard loss timeout (s)
    "COM_OBL_RC_ACT": (5, I32),        # offboard loss action: 5 = Hold (no RC in SITL)
    "COM_DISARM_PRFLT": (10.0, F32),   # auto-disarm if no takeoff after arming (s)
    "COM_DISARM_LAND": (2.0, F32),     # auto-disarm after landing (s)
    "MIS_TAKEOFF_ALT": (2.5, F32),     # takeoff altitude above home (m)
    "MPC_TKO_SPEED": (1.5, F32),       # takeoff climb rate (m/s)
    "MPC_LAND_SPEED": (0.7, F32),      # landing descent rate (m/s)
    "MPC_XY_CRUISE": (5.0, F32),       # auto-mode horizontal speed (RTL) (m/s)
    "MAV_SYS_ID": (1, I32),
    "MAV_TYPE": (2, I32),
}
AP_PARAMS: dict[str, tuple[float, int]] = {
    "GUID_TIMEOUT": (3.0, F32),        # guided velocity/accel command timeout (s)
    "DISARM_DELAY": (10, I8),          # auto-disarm when landed (s)
    "PILOT_TKOFF_ALT": (0.0, F32),
    "WPNAV_SPEED_UP": (250.0, F32),    # climb rate (cm/s)
    "WPNAV_SPEED": (500.0, F32),       # horizontal speed in auto modes (cm/s)
    "LAND_SPEED": (50.0, F32),         # final descent rate (cm/s)
    "SYSID_THISMAV": (1, I32),
    "FRAME_CLASS": (1, I8),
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


_CAPS = (mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
         | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
         | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)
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

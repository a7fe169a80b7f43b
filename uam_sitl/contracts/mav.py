"""MAVLink set-up and the PX4 constants every process shares.

Import pymavlink through this module: it selects MAVLink 2 *before* pymavlink is imported (docs/CLIENTS.md:
otherwise ``mavutil`` speaks MAVLink 1) and uses the ``common`` dialect.
"""

from __future__ import annotations

import os
import struct

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "common")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

# Components
COMP_AUTOPILOT = mavlink.MAV_COMP_ID_AUTOPILOT1  # 1: QGC ignores heartbeats of other components
COMP_SIM = 51  # the plant, as PX4's simulator side
GCS_SYSID = 255
GCS_COMPID = mavlink.MAV_COMP_ID_MISSIONPLANNER  # 190

# SERVO_OUTPUT_RAW of a motor command u in 0..1: PWM_MIN_US + u (PWM_MAX_US - PWM_MIN_US) us (PX4's
# PWM_MAIN_MIN / PWM_MAIN_MAX)
PWM_MIN_US = 1000
PWM_MAX_US = 2000

# PX4 custom mode encoding: custom_mode = main_mode << 16 | sub_mode << 24 (px4_custom_mode.h)
PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_ACRO = 5
PX4_MAIN_OFFBOARD = 6
PX4_MAIN_STABILIZED = 7

PX4_SUB_AUTO_READY = 1
PX4_SUB_AUTO_TAKEOFF = 2
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_MISSION = 4
PX4_SUB_AUTO_RTL = 5
PX4_SUB_AUTO_LAND = 6
PX4_SUB_POSCTL_ORBIT = 1  # PX4's orbit (MAV_CMD_DO_ORBIT on a multicopter) reports POSCTL / ORBIT


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    return (main_mode << 16) | (sub_mode << 24)


def px4_mode_parts(custom_mode: int) -> tuple[int, int]:
    """(main_mode, sub_mode) of a PX4 custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


# Name -> (main, sub), the modes this autopilot flies.
PX4_MODES = {
    "POSCTL": (PX4_MAIN_POSCTL, 0),
    "OFFBOARD": (PX4_MAIN_OFFBOARD, 0),
    "AUTO.TAKEOFF": (PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF),
    "AUTO.LOITER": (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER),
    "AUTO.MISSION": (PX4_MAIN_AUTO, PX4_SUB_AUTO_MISSION),
    "AUTO.RTL": (PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL),
    "AUTO.LAND": (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND),
}
# Modes entered only by a command, never by SET_MODE (PX4 maps POSCTL with any sub mode to POSCTL).
PX4_COMMAND_MODES = {
    "POSCTL.ORBIT": (PX4_MAIN_POSCTL, PX4_SUB_POSCTL_ORBIT),  # MAV_CMD_DO_ORBIT
}


def mode_name(custom_mode: int) -> str:
    parts = px4_mode_parts(custom_mode)
    for name, mp in (PX4_MODES | PX4_COMMAND_MODES).items():
        if mp == parts:
            return name
    return f"UNKNOWN({parts[0]},{parts[1]})"


def new_mavlink(sysid: int, compid: int, file=None) -> "mavlink.MAVLink":
    """A MAVLink 2 encoder/decoder with our ids; ``file`` gets bytes via ``write`` when sending."""
    mav = mavlink.MAVLink(file, srcSystem=sysid, srcComponent=compid)
    mav.robust_parsing = True  # bad frames are dropped and counted, never raised
    return mav


__all__ = ["mavlink", "mavutil", "px4_custom_mode", "px4_mode_parts", "PX4_MODES", "PX4_COMMAND_MODES", "mode_name",
           "new_mavlink"]


# Integer parameter types travel in PARAM_VALUE/PARAM_SET's float ``param_value`` byte-wise, as PX4
# does: the int32's little-endian bytes reinterpreted as a float32 (not the number converted).
INT_PARAM_TYPES = (mavlink.MAV_PARAM_TYPE_UINT8, mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_UINT16,
                   mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_UINT32, mavlink.MAV_PARAM_TYPE_INT32)


def encode_param_value(value, param_type: int) -> float:
    """The float ``param_value`` that carries ``value`` of MAV_PARAM_TYPE ``param_type``."""
    if param_type in INT_PARAM_TYPES:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_param_value(raw: float, param_type: int):
    """Inverse of :func:`encode_param_value`: int for the integer types, float otherwise."""
    if param_type in INT_PARAM_TYPES:
        return struct.unpack("<i", struct.pack("<f", raw))[0]
    return float(raw)

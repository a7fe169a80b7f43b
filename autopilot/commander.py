"""Modes, arming and failsafes: the commander's pure decisions and the events it reports.

The :class:`~autopilot.vehicle.Vehicle` owns the state and calls these functions; nothing here does
I/O. Modes use PX4's encoding (``uam_sitl.mav.PX4_MODES``; ``custom_mode = main << 16 | sub << 24``).
Severities are MAVLink's MAV_SEVERITY values.
"""

from __future__ import annotations

from dataclasses import dataclass

from uam_sitl.mav import PX4_MODES, mavlink, px4_custom_mode, px4_mode_parts

# MAV_SEVERITY
SEV_EMERGENCY = mavlink.MAV_SEVERITY_EMERGENCY
SEV_CRITICAL = mavlink.MAV_SEVERITY_CRITICAL
SEV_ERROR = mavlink.MAV_SEVERITY_ERROR
SEV_WARNING = mavlink.MAV_SEVERITY_WARNING
SEV_NOTICE = mavlink.MAV_SEVERITY_NOTICE
SEV_INFO = mavlink.MAV_SEVERITY_INFO

# MAV_LANDED_STATE
LANDED_UNDEFINED = mavlink.MAV_LANDED_STATE_UNDEFINED
LANDED_ON_GROUND = mavlink.MAV_LANDED_STATE_ON_GROUND
LANDED_IN_AIR = mavlink.MAV_LANDED_STATE_IN_AIR
LANDED_TAKEOFF = mavlink.MAV_LANDED_STATE_TAKEOFF
LANDED_LANDING = mavlink.MAV_LANDED_STATE_LANDING

# NAV_DLL_ACT, PX4's numbering (PX4 parameter NAV_DLL_ACT: 0 disabled, 1 hold, 2 return, 3 land)
DLL_NONE = 0
DLL_HOLD = 1
DLL_RTL = 2
DLL_LAND = 3

FORCE_ARM_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: arm/disarm without checks (MAVLink spec)

MODE_CUSTOM = {name: px4_custom_mode(*parts) for name, parts in PX4_MODES.items()}


def mode_from_custom(custom_mode: int) -> str | None:
    """The mode name of a PX4 ``custom_mode`` or None when this autopilot does not fly it."""
    parts = px4_mode_parts(custom_mode)
    for name, mp in PX4_MODES.items():
        if mp == parts:
            return name
    return None


def mode_from_parts(main_mode: int, sub_mode: int) -> str | None:
    """Mode name of (PX4 main mode, sub mode); AUTO with sub mode 0 means AUTO.LOITER, as in PX4."""
    main_mode, sub_mode = int(main_mode), int(sub_mode)
    if main_mode == PX4_MODES["AUTO.LOITER"][0] and sub_mode == 0:
        return "AUTO.LOITER"
    if main_mode != PX4_MODES["AUTO.LOITER"][0]:
        sub_mode = 0  # PX4 ignores the sub mode outside AUTO
    return mode_from_custom(px4_custom_mode(main_mode, sub_mode))


@dataclass(frozen=True)
class StatusText:
    """An operator message (MAVLink STATUSTEXT): MAV_SEVERITY and at most 50 characters of text."""

    severity: int
    text: str


@dataclass(frozen=True)
class ModeChanged:
    """The flight mode changed at sim time ``time_us`` (mode names as in ``PX4_MODES``)."""

    time_us: int
    old: str
    new: str
    reason: str


@dataclass(frozen=True)
class ArmedChanged:
    """Armed state changed at sim time ``time_us``."""

    time_us: int
    armed: bool
    reason: str

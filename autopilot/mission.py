"""Mission store and executor on sim time (socket-free).

Items are kept as MISSION_ITEM_INT decodes them (:class:`MissionItem`). Coordinates: global frames
carry latitude/longitude in degE7 integers in ``x``/``y`` and the altitude (m, AMSL or relative to home)
in ``z``; MAV_FRAME_LOCAL_NED carries north/east in metres * 1e4 (MAVLink: "local: x position in
meters * 1e4") and down in metres in ``z``.
"""

from __future__ import annotations

from dataclasses import dataclass

from uam_sitl.mav import mavlink

MISSION_STATE_UNKNOWN = mavlink.MISSION_STATE_UNKNOWN
MISSION_STATE_NO_MISSION = mavlink.MISSION_STATE_NO_MISSION
MISSION_STATE_NOT_STARTED = mavlink.MISSION_STATE_NOT_STARTED
MISSION_STATE_ACTIVE = mavlink.MISSION_STATE_ACTIVE
MISSION_STATE_PAUSED = mavlink.MISSION_STATE_PAUSED
MISSION_STATE_COMPLETE = mavlink.MISSION_STATE_COMPLETE


@dataclass(frozen=True)
class MissionItem:
    """One mission item as MISSION_ITEM_INT carries it (see module docstring for x, y, z)."""

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int | float = 0
    y: int | float = 0
    z: float = 0.0
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION


@dataclass(frozen=True)
class MissionItemReached:
    """Mission item ``seq`` was reached/completed (MISSION_ITEM_REACHED) at sim time ``time_us``."""

    time_us: int
    seq: int


@dataclass(frozen=True)
class MissionCurrent:
    """The current item or mission state changed (MISSION_CURRENT: seq, total, mission_state)."""

    time_us: int
    seq: int
    total: int
    state: int

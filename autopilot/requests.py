"""Typed requests: what a ground station asks of the vehicle, decoded at the MAVLink edge.

``autopilot.command_handler`` turns COMMAND_LONG / COMMAND_INT, the SET_MODE message and
DO_SET_ACTUATOR params into these and hands them to ``Vehicle.request``; the flight logic behind it
never sees MAV_CMD numbers or param tuples. Each request gets exactly one :class:`CommandResult`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class CommandResult:
    """Answer to one request: MAV_RESULT and an optional operator text (also queued as StatusText)."""

    result: int
    text: str | None = None


@dataclass(frozen=True)
class ArmRequest:
    """Arm (``arm``) or disarm; ``force``: skip the prearm checks / the in-air disarm check."""

    arm: bool
    force: bool = False


@dataclass(frozen=True)
class TakeoffRequest:
    """Take off to ``alt_m`` (m; NaN: the MIS_TAKEOFF_ALT parameter, inf: refused), above mean sea
    level when ``amsl`` else above home; ``yaw_deg``: heading (deg, NED; NaN: keep, |yaw| > 360: refused)."""

    alt_m: float
    amsl: bool = True
    yaw_deg: float = math.nan


@dataclass(frozen=True)
class LandRequest:
    """Land where the vehicle is."""


@dataclass(frozen=True)
class RtlRequest:
    """Return to launch (home) and land there."""


@dataclass(frozen=True)
class ModeRequest:
    """Enter mode ``mode`` (a ``PX4_MODES`` name; None: a mode this autopilot does not fly).
    ``reason``: why, for the operator text and ``ModeChanged``."""

    mode: str | None
    reason: str = "command"


@dataclass(frozen=True)
class MissionStartRequest:
    """Start (or resume) the mission in AUTO.MISSION; ``first_item``: the item to start at
    (0 or NaN: the current one, or the first again after a completed mission)."""

    first_item: float = math.nan


@dataclass(frozen=True)
class LandStartRequest:
    """Fly the mission's landing sequence (from its DO_LAND_START item), as PX4's DO_LAND_START."""


@dataclass(frozen=True)
class JointRequest:
    """Joint targets normalised to -1..1 over each joint's ARM_Q*_MIN..MAX range (NaN: leave)."""

    p1: float = math.nan
    p2: float = math.nan


@dataclass(frozen=True)
class RepositionRequest:
    """Go to a point and hold there in AUTO.LOITER (MAV_CMD_DO_REPOSITION). NaN means "keep": NaN
    latitude or longitude keeps the horizontal target, NaN altitude the altitude, NaN yaw the heading.
    ``lat_deg``/``lon_deg`` (deg), ``alt_m`` (m AMSL, whatever the COMMAND_INT frame says, as PX4's
    navigator reads it), ``yaw_deg`` (deg, NED), ``speed_mps`` (ground speed, m/s; <= 0 or NaN: the
    cruise speed in force)."""

    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_m: float = math.nan
    yaw_deg: float = math.nan
    speed_mps: float = math.nan


@dataclass(frozen=True)
class OrbitRequest:
    """Circle a centre (MAV_CMD_DO_ORBIT) in PX4's orbit mode. ``radius_m`` (m; negative: counter-
    clockwise; NaN: the current radius, or the default), ``velocity_mps`` (tangential, m/s; negative:
    counter-clockwise; NaN: current or default), ``yaw_behaviour`` (ORBIT_YAW_BEHAVIOUR; NaN: current or
    default), centre ``lat_deg``/``lon_deg`` (NaN: the vehicle's position, or the current centre),
    ``alt_m`` (m AMSL whatever the frame, as PX4 reads it: MAVSDK's do_orbit sends an absolute altitude
    in a relative-altitude frame; NaN: the current altitude)."""

    radius_m: float = math.nan
    velocity_mps: float = math.nan
    yaw_behaviour: float = math.nan
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_m: float = math.nan


@dataclass(frozen=True)
class SpeedRequest:
    """Cruise speed for repositions, RTL and orbits (MAV_CMD_DO_CHANGE_SPEED param2, m/s; <= 0: back to
    the default)."""

    speed_mps: float


@dataclass(frozen=True)
class SetHomeRequest:
    """Move home (MAV_CMD_DO_SET_HOME): here when ``use_current``, else to ``lat_deg``/``lon_deg``/
    ``alt_m`` (deg, deg, m AMSL; not finite: refused)."""

    use_current: bool
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_m: float = math.nan


@dataclass(frozen=True)
class RefusedRequest:
    """A request the edge could not decode (bad params): refused with ``result`` (MAV_RESULT) and ``text``."""

    result: int
    text: str


@dataclass(frozen=True)
class UnsupportedRequest:
    """A command this vehicle does not know; ``name`` says which (for the log and the answer's text)."""

    name: str


Request = (ArmRequest | TakeoffRequest | LandRequest | RtlRequest | ModeRequest | MissionStartRequest
           | LandStartRequest | JointRequest | RepositionRequest | OrbitRequest | SpeedRequest | SetHomeRequest
           | RefusedRequest | UnsupportedRequest)


def as_float(v) -> float:
    """``v`` as a float; NaN for what is not a number (a MAVLink field that cannot be read)."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan

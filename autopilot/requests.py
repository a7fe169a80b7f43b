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
class RefusedRequest:
    """A request the edge could not decode (bad params): refused with ``result`` (MAV_RESULT) and ``text``."""

    result: int
    text: str


@dataclass(frozen=True)
class UnsupportedRequest:
    """A command this vehicle does not know; ``name`` says which (for the log and the answer's text)."""

    name: str


Request = (ArmRequest | TakeoffRequest | LandRequest | RtlRequest | ModeRequest | MissionStartRequest
           | LandStartRequest | JointRequest | RefusedRequest | UnsupportedRequest)


def as_float(v) -> float:
    """``v`` as a float; NaN for what is not a number (a MAVLink field that cannot be read)."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan

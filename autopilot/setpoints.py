"""Position targets and the setpoint path: raw targets -> shaped references -> controller references.

A :class:`PositionTarget` is what the flight logic wants the vehicle to do, in MAVLink's world NED
frame (metres, m/s, m/s^2; yaw in radians, NED: clockwise from north). The setpoint path turns the
raw target into a smooth reference with the control package's shaper and converts it into the model
frame (world NWU z-up) with ``uam_sitl.frames`` only. Offboard setpoints from
SET_POSITION_TARGET_LOCAL_NED are checked and decoded here (type masks as MAVSDK sends them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def _nan3() -> tuple:
    return (math.nan, math.nan, math.nan)


@dataclass(frozen=True)
class PositionTarget:
    """A raw target, world NED. NaN components are "not commanded" (e.g. velocity-only offboard).

    pos: (north, east, down) m; vel: m/s; acc: m/s^2; yaw: rad (NED); yaw_rate: rad/s.
    """

    pos: tuple = field(default_factory=_nan3)
    vel: tuple = field(default_factory=_nan3)
    acc: tuple = field(default_factory=_nan3)
    yaw: float = math.nan
    yaw_rate: float = math.nan

    def as_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (np.asarray(self.pos, dtype=float), np.asarray(self.vel, dtype=float),
                np.asarray(self.acc, dtype=float))

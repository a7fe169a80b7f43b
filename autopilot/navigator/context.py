"""What the flight behaviours share: the vehicle's state, the setpoint path, home, parameters.

Every behaviour of the navigator gets one :class:`NavContext`. Positions are world NED (m), yaw NED
(rad), times sim time in integer microseconds.
"""

from __future__ import annotations

import math

import numpy as np


class NavContext:
    """Reads: ``intake`` (``autopilot.control_step.StateIntake``: NED position, velocity and yaw of the
    last step and its time), ``land`` (the commander's ``LandDetector``), ``config``
    (``AutopilotConfig``), ``params`` (``ParamStore``). Writes: ``path`` (the
    :class:`~autopilot.setpoints.TargetPath`, i.e. the targets) and ``events`` (operator texts).
    ``home_ned``: home (NED m), set by the commander on the arming tick (and by DO_SET_HOME);
    ``cruise_speed_mps``: the speed DO_CHANGE_SPEED asked for (NaN: none)."""

    def __init__(self, config, params, path, intake, land, events) -> None:
        self.config = config
        self.params = params
        self.path = path
        self.intake = intake
        self.land = land
        self.events = events
        self.home_ned = np.zeros(3)
        self.cruise_speed_mps = math.nan  # DO_CHANGE_SPEED's (m/s; NaN: the configured one)

    def param(self, name: str) -> float:
        return float(self.params.get(name))

    @property
    def pos_ned(self) -> np.ndarray:
        return self.intake.pos_ned

    @property
    def vel_ned(self) -> np.ndarray:
        return self.intake.vel_ned

    @property
    def yaw_ned(self) -> float:
        return self.intake.yaw_ned

    @property
    def landed(self) -> bool:
        return self.land.landed

    @property
    def alt(self) -> float:
        """Height above home (m, up)."""
        return float(self.home_ned[2] - self.intake.pos_ned[2])

    @property
    def ground_down(self) -> float:
        """NED down coordinate of the ground (m)."""
        return -self.config.ground_z_m

    def on_ground_here(self) -> tuple:
        """The ground point below the vehicle (NED m)."""
        pos = self.intake.pos_ned
        return (pos[0], pos[1], self.ground_down)

    def reference_at(self, xy, tol_m: float = 0.01) -> bool:
        """Whether the shaped position reference of the last step has arrived at ``xy`` (NED m) horizontally."""
        ref = self.path.reference_ned(self.intake.time_us)
        return math.hypot(ref[0] - xy[0], ref[1] - xy[1]) <= tol_m

    def settled_at(self, xy) -> bool:
        """Whether the vehicle is within ``rtl_land_radius_m`` of ``xy`` (NED m) and slower than
        ``settled_speed_mps`` horizontally."""
        pos, vel = self.intake.pos_ned, self.intake.vel_ned
        d = math.hypot(pos[0] - xy[0], pos[1] - xy[1])
        return d <= self.config.rtl_land_radius_m and math.hypot(vel[0], vel[1]) <= self.config.settled_speed_mps

"""The vehicle: the autopilot's flight logic behind one socket-free object.

The MAVLink face (``autopilot.main`` and friends) feeds it and forwards what it returns:

* ``step(time_us, estimate, arm)`` once per plant step (sim time from HIL_SENSOR) -> :class:`StepOutput`
  (motor commands for HIL_ACTUATOR_CONTROLS, ``codec.VehicleState`` and ``codec.ArmSetpoint`` for the
  bus, the current raw :class:`~autopilot.setpoints.PositionTarget` for POSITION_TARGET_LOCAL_NED);
* ``command(...)`` for COMMAND_LONG / COMMAND_INT -> one :class:`CommandResult` (exactly one ACK);
* ``set_mode(...)`` for the SET_MODE message; ``offboard_setpoint(...)`` for
  SET_POSITION_TARGET_LOCAL_NED;
* link news: ``gcs_heartbeat(wall_s)``, ``check_links(wall_s)`` (call it regularly, e.g. 10 Hz),
  ``set_arm_controller_alive(alive, time_us)``, ``set_plant_connected(connected)``;
* ``drain_events()``: what happened since the last call, in order (StatusText, ModeChanged,
  ArmedChanged, MissionItemReached, MissionCurrent).

No I/O happens here (the parameter file is written by ``ParamStore``, which the caller creates and
loads). Every time is sim time in integer microseconds unless its name says ``wall``. Positions:
MAVLink world NED on the command side, model frame (NWU z-up) towards the controllers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uam_sitl import codec

from .commander import ArmedChanged, ModeChanged, StatusText  # noqa: F401  (re-exported events)
from .config import AutopilotConfig
from .mission import MissionCurrent, MissionItem, MissionItemReached  # noqa: F401  (re-exported)
from .setpoints import PositionTarget


@dataclass(frozen=True)
class CommandResult:
    """Answer to one command: MAV_RESULT and an optional operator text (also queued as StatusText)."""

    result: int
    text: str | None = None


@dataclass(frozen=True)
class StepOutput:
    """What one step produces.

    motor_commands: (4,) 0..1, PX4 quad-X order (HIL_ACTUATOR_CONTROLS controls[0..3]).
    vehicle_state: model-frame pose/rates/expected acceleration for ``uam/S/vehicle/state``.
    arm_setpoint: joint references (rad) for ``uam/S/arm/setpoint``.
    position_target: the raw target in force (NED), for POSITION_TARGET_LOCAL_NED.
    """

    motor_commands: np.ndarray
    vehicle_state: codec.VehicleState
    arm_setpoint: codec.ArmSetpoint
    position_target: PositionTarget


@dataclass(frozen=True)
class VehicleStatus:
    """A snapshot for telemetry (HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE, HOME_POSITION, ...).

    home_ned: home in local NED (m); home_lat_deg/home_lon_deg/home_alt_m: the same point geodetic (AMSL).
    sensors_present/enabled/healthy: MAV_SYS_STATUS_SENSOR bits (PREARM_CHECK healthy = armable).
    """

    time_us: int
    armed: bool
    mode: str
    base_mode: int
    custom_mode: int
    system_status: int
    landed_state: int
    home_ned: tuple
    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float
    sensors_present: int
    sensors_enabled: int
    sensors_healthy: int
    mission_seq: int
    mission_total: int
    mission_state: int
    position_target: PositionTarget
    joint_targets: tuple
    plant_connected: bool
    arm_controller_alive: bool
    gcs_seen: bool
    counters: dict = field(default_factory=dict)


class Vehicle:
    """The flight logic (see the module docstring). No I/O; sim time in int us."""

    def __init__(self, config: AutopilotConfig, params, *, controller_factory=None) -> None:
        raise NotImplementedError  # being written (H4a)

    def step(self, time_us: int, estimate, arm: codec.ArmState | None) -> StepOutput:
        """Run the flight logic and the controller for the plant state at ``time_us``."""
        raise NotImplementedError

    def command(self, command: int, params: tuple, time_us: int, *, frame: int | None = None) -> CommandResult:
        """COMMAND_LONG/COMMAND_INT with its 7 params (COMMAND_INT: x, y as the ints sent)."""
        raise NotImplementedError

    def set_mode(self, base_mode: int, custom_mode: int, time_us: int) -> int:
        """The SET_MODE message; returns a MAV_RESULT."""
        raise NotImplementedError

    def offboard_setpoint(self, time_us, frame, type_mask, pos, vel, acc, yaw, yaw_rate) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED; False when rejected (counted, logged)."""
        raise NotImplementedError

    def gcs_heartbeat(self, wall_s: float) -> None:
        raise NotImplementedError

    def check_links(self, wall_s: float) -> None:
        raise NotImplementedError

    def set_arm_controller_alive(self, alive: bool, time_us: int) -> None:
        raise NotImplementedError

    def set_plant_connected(self, connected: bool) -> None:
        raise NotImplementedError

    @property
    def status(self) -> VehicleStatus:
        raise NotImplementedError

    def drain_events(self) -> list:
        raise NotImplementedError

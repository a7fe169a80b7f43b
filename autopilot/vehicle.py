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

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from uam_sitl.contracts import codec, frames
from uam_sitl.contracts.mav import mavlink, px4_mode_parts

from .commander import (FORCE_ARM_MAGIC, LANDED_IN_AIR, LANDED_LANDING, LANDED_ON_GROUND, LANDED_TAKEOFF,
                        MODE_CUSTOM, SEV_CRITICAL, SEV_INFO, SEV_WARNING, ArmedChanged, LandDetector, ModeChanged,
                        StatusText, dll_failsafe_mode, mode_from_parts, offboard_stream_ok, prearm_failures)
from .config import AutopilotConfig
from uam_sitl.control.config import ControlConfig
from uam_sitl.control.registry import config_with_params, parameters as control_parameters
from uam_sitl.control.reference import denormalise_joint
from .mission import (MISSION_STATE_ACTIVE, MISSION_STATE_COMPLETE, MISSION_STATE_NOT_STARTED,
                      MISSION_STATE_PAUSED, Goto, Land,
                      MissionCurrent, MissionItem, MissionItemReached, MissionStore, SetJoints, Takeoff)
from .params import ParamStore
from .setpoints import PositionTarget, SetpointError, TargetPath, decode_offboard

log = logging.getLogger(__name__)

__all__ = ["Vehicle", "StepOutput", "CommandResult", "VehicleStatus", "StatusText", "ModeChanged",
           "ArmedChanged", "MissionItemReached", "MissionCurrent", "MissionItem", "PositionTarget"]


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


ARM_SETTLE_US = 500_000  # sim time the arm controller must have been alive before arming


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


def default_controller_factory(control_config):
    """H2's flight cascade with its internal model (``ControlConfig.model`` / ``.params``)."""
    from uam_sitl.model.dynamics import RobotModel

    from uam_sitl.control.cascade import FlightController

    return FlightController(control_config, RobotModel(control_config.model, control_config.params))


def warm_up_controllers(control_config) -> None:
    """Run a throw-away flight controller of every kind for a few ticks, so the compiled kernels it
    uses are loaded before the first step that needs them. Without this, the first armed step loaded
    them (about 0.5 s) and the plant counted late lockstep replies on the arming tick."""
    import dataclasses

    import numpy as np

    from uam_sitl.control.reference import FlightReference
    from uam_sitl.control.estimator import Estimate

    for kind in ("ismc", "smc", "pid"):
        fc = default_controller_factory(dataclasses.replace(control_config, controller=kind))
        fc.reset()
        ref = FlightReference(np.array([0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3), 0.1)
        for k in range(3):
            est = Estimate(k * 10_000, np.array([0.0, 0.0, 0.01 * k, 0.0, 0.0, 0.0]), np.zeros(6))
            fc.update(k * 10_000, est, (0.0, 0.0, 0.0, 0.0), ref)


# MAV_SYS_STATUS sensor bits this vehicle reports (the plant's HIL sensors and the control loops)
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_AHRS
           | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
FAILED = mavlink.MAV_RESULT_FAILED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED

CMD_ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM  # 400
CMD_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF  # 22
CMD_LAND = mavlink.MAV_CMD_NAV_LAND  # 21
CMD_RTL = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH  # 20
CMD_DO_SET_MODE = mavlink.MAV_CMD_DO_SET_MODE  # 176
CMD_DO_SET_ACTUATOR = mavlink.MAV_CMD_DO_SET_ACTUATOR  # 187
CMD_MISSION_START = mavlink.MAV_CMD_MISSION_START  # 300
HOLD_MODES = ("POSCTL", "AUTO.LOITER")


def _num(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


class Vehicle:
    """The flight logic (see the module docstring). No I/O; sim time in int us.

    ``config``: :class:`~autopilot.config.AutopilotConfig`; ``params``: a loaded
    :class:`~autopilot.params.ParamStore` (its control parameters override ``control_config``'s
    values where they differ from their defaults, and later sets take effect in flight);
    ``controller_factory(control_config)`` -> an object with ``reset()``,
    ``update(t_us, estimate, joints[4], FlightReference) -> FlightOutput`` and optionally
    ``update_config(control_config)`` (default: :func:`default_controller_factory`).
    """

    def __init__(self, config: AutopilotConfig, params: ParamStore, *, controller_factory=None,
                 control_config: ControlConfig | None = None) -> None:
        self.config = config
        self.params = params
        base = control_config if control_config is not None else ControlConfig()
        self._control_config = config_with_params(base, self._changed_control_params())
        self._factory = controller_factory or default_controller_factory
        self._controller = self._factory(self._control_config)
        self.mission = MissionStore(config.home, max_distance_m=config.max_distance_m,
                                    max_altitude_m=config.max_altitude_m,
                                    takeoff_tolerance_m=config.takeoff_tolerance_m)
        self.path = TargetPath(self._control_config.shaping_s)
        self.counters: dict[str, int] = {
            "steps": 0, "commands": 0, "commands_refused": 0, "commands_unsupported": 0,
            "offboard_setpoints": 0, "offboard_rejected": 0, "bad_estimates": 0, "bad_arm_states": 0,
            "mode_changes": 0, "failsafes": 0, "param_apply_errors": 0, "controller_nonfinite": 0,
        }
        self._events: list = []
        self._time_us = 0
        self._estimate = None
        self._estimate_ok = False
        self._joints = np.zeros(4)  # q1, q2, dq1, dq2 (last arm state)
        self._arm_state_seen = False
        self._pos_ned = np.zeros(3)
        self._vel_ned = np.zeros(3)
        self._yaw_ned = 0.0
        self._armed = False
        self._arm_tick_pending = False
        self.armed_since_us: int | None = None
        self._mode = "AUTO.LOITER"
        self._land = LandDetector(config.landed_tolerance_m, config.landed_speed_mps, config.landed_time_us)
        self._airborne_since_arming = False
        self._phase = ""  # sub-phase of AUTO.RTL: climb / return / land; of AUTO.LAND: descend / down
        self._rtl_alt = 0.0
        self._takeoff_alt = 0.0
        self._takeoff_request: tuple[float, float] | None = None  # (alt, yaw) of a takeoff before the arming tick
        self._land_xy = (0.0, 0.0)
        self.home_ned = np.zeros(3)
        self._plant_connected = False
        self._arm_alive = bool(config.arm_alive_at_start)
        # sim time the arm controller (last) came alive; alive from the start counts as settled
        self._arm_alive_since_us = -ARM_SETTLE_US
        self._arm_frozen = False
        self._gcs_seen = False
        self._gcs_last_wall: float | None = None
        self._gcs_lost = False
        self._sp_times: list[int] = []
        self._sp_last: PositionTarget | None = None
        self._reject_text_us: int | None = None
        self._last_output: StepOutput | None = None
        params.add_listener(self._on_param)

    # --- parameters -----------------------------------------------------------------------------------
    def _changed_control_params(self) -> dict:
        return {spec.name: self.params.get(spec.name) for spec in control_parameters()
                if spec.name in self.params and not self.params.is_default(spec.name)}

    def _on_param(self, name: str, value) -> None:
        if name not in {spec.name for spec in control_parameters()}:
            return
        try:
            cfg = config_with_params(self._control_config, {name: value})
        except (KeyError, ValueError) as exc:
            self.counters["param_apply_errors"] += 1
            log.error("parameter %s=%r not applied: %s", name, value, exc)
            return
        self._control_config = cfg
        if hasattr(self._controller, "update_config"):
            self._controller.update_config(cfg)
        else:
            self._controller = self._factory(cfg)
        self.path.set_shaping(cfg.shaping_s)
        self._text(SEV_INFO, f"{name} set to {value:g}")

    @property
    def control_config(self) -> ControlConfig:
        return self._control_config

    # --- events ---------------------------------------------------------------------------------------
    def _text(self, severity: int, text: str) -> None:
        text = text[:50]
        log.log(logging.WARNING if severity <= SEV_WARNING else logging.INFO, "%s", text)
        self._events.append(StatusText(severity, text))

    def drain_events(self) -> list:
        """Events since the last call, in order; mission events are merged in where they happened."""
        self._collect_mission_events()
        out, self._events = self._events, []
        return out

    def _collect_mission_events(self) -> None:
        if self.mission.events:
            self._events.extend(self.mission.events)
            self.mission.events.clear()

    # --- geometry helpers -----------------------------------------------------------------------------
    @property
    def _alt(self) -> float:
        """Height above home (m, up)."""
        return float(self.home_ned[2] - self._pos_ned[2])

    @property
    def _ground_down(self) -> float:
        """NED down coordinate of the ground (m)."""
        return -self.config.ground_z_m

    # --- modes ----------------------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        return self._mode

    def _switch(self, new: str, t_us: int, reason: str, *, keep_target: bool = False) -> None:
        """Enter mode ``new`` (already checked) and set its targets (``keep_target``: leave them)."""
        old = self._mode
        if old == "AUTO.MISSION" and new != "AUTO.MISSION":
            self.mission.pause(t_us)
            self._collect_mission_events()
        self._mode = new
        self._phase = ""
        if new != old:
            self.counters["mode_changes"] += 1
            self._events.append(ModeChanged(t_us, old, new, reason))
            self._text(SEV_INFO, f"mode {new} ({reason})" if reason else f"mode {new}")
        if self._armed and not self._arm_tick_pending and not keep_target:
            self._enter_targets(new, t_us)

    def _enter_targets(self, mode: str, t_us: int) -> None:
        """Targets on entering ``mode`` while armed (also on the arming tick)."""
        if mode in HOLD_MODES:
            self._hold_here(t_us)
        elif mode == "AUTO.TAKEOFF":
            alt, yaw = self._takeoff_request or (self._param("MIS_TAKEOFF_ALT"), math.nan)
            self._takeoff_request = None
            self._start_takeoff(t_us, alt, yaw)
        elif mode == "AUTO.LAND":
            self._start_land(t_us)
        elif mode == "AUTO.RTL":
            self._start_rtl(t_us)
        elif mode == "AUTO.MISSION":
            if self.mission.state != MISSION_STATE_ACTIVE:
                self.mission.start(t_us)
            self._run_mission(t_us)
        elif mode == "OFFBOARD" and self._sp_last is not None:
            self._apply_offboard(t_us, self._sp_last)

    def _hold_here(self, t_us: int) -> None:
        if self._landed:
            self.path.set_position(t_us, (self._pos_ned[0], self._pos_ned[1], self._ground_down), math.nan)
        else:
            self.path.set_position(t_us, self._pos_ned, math.nan)

    def _param(self, name: str) -> float:
        return float(self.params.get(name))

    def _mode_check(self, new: str, t_us: int) -> str | None:
        """Why mode ``new`` cannot be entered now (None: it can)."""
        if new == "OFFBOARD" and not self._offboard_stream_ok(t_us):
            return "offboard: no setpoint stream"
        if new == "AUTO.MISSION" and not self.mission.items:
            return "mission: no mission uploaded"
        if new in ("AUTO.LAND", "AUTO.RTL", "AUTO.TAKEOFF", "AUTO.MISSION", "POSCTL", "AUTO.LOITER", "OFFBOARD"):
            if self._armed and not self._estimate_ok:
                return f"{new}: no valid position"
        return None

    def request_mode(self, name: str | None, t_us: int, reason: str = "command") -> CommandResult:
        """Switch to mode ``name`` (a ``PX4_MODES`` key) if allowed; the same mode is ACCEPTED as is."""
        if name is None:
            return self._refuse(DENIED, "mode change denied: unsupported mode")
        if name == self._mode:
            if name == "AUTO.MISSION" and self._armed and not self._arm_tick_pending and \
                    self.mission.state in (MISSION_STATE_PAUSED, MISSION_STATE_NOT_STARTED):
                self.mission.start(t_us)
                self._run_mission(t_us)
            return CommandResult(ACCEPTED)
        why = self._mode_check(name, t_us)
        if why is not None:
            return self._refuse(DENIED, why)
        self._switch(name, t_us, reason)
        return CommandResult(ACCEPTED)

    def set_mode(self, base_mode: int, custom_mode: int, time_us: int) -> int:
        """The SET_MODE message (base_mode must have CUSTOM_MODE_ENABLED; PX4 custom_mode)."""
        self.counters["commands"] += 1
        if not int(base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self._refuse(UNSUPPORTED, "SET_MODE without custom mode unsupported").result
        main, sub = px4_mode_parts(int(custom_mode))
        return self.request_mode(mode_from_parts(main, sub), int(time_us), "SET_MODE").result

    def _refuse(self, result: int, text: str) -> CommandResult:
        self.counters["commands_refused"] += 1
        self._text(SEV_WARNING if result != UNSUPPORTED else SEV_INFO, text)
        return CommandResult(result, text[:50])

    # --- arming ---------------------------------------------------------------------------------------
    def prearm_failures(self) -> list[str]:
        """The prearm checks that fail now (empty: the vehicle may arm)."""
        est = self._estimate
        ok = est is not None and self._estimate_ok
        return prearm_failures(
            plant_connected=self._plant_connected, estimate_ok=ok,
            estimate_age_us=(self._time_us - est.time_us) if est is not None else None,
            state_timeout_us=self.config.state_timeout_us, landed=self._landed,
            arm_required=self.config.require_arm_controller, arm_alive=self._arm_settled(),
            roll=float(est.pose[3]) if ok else 0.0, pitch=float(est.pose[4]) if ok else 0.0)

    def _arm_settled(self) -> bool:
        """The arm controller is alive and has been for ARM_SETTLE_US of sim time. The plant starts
        waiting for its torques when it sees the same liveliness token, at about the same wall time;
        arming before the plant is in torque lockstep made the first steps of a flight depend on
        scheduling (two identical flights parted 40 ms after arming)."""
        return self._arm_alive and self._time_us - self._arm_alive_since_us >= ARM_SETTLE_US

    def _arm(self, t_us: int, force: bool, reason: str) -> CommandResult:
        if self._armed:
            return CommandResult(ACCEPTED)
        if not force:
            fails = self.prearm_failures()
            if self._mode == "OFFBOARD" and not self._offboard_stream_ok(t_us):
                fails.append("no offboard setpoint stream")
            if fails:
                return self._refuse(DENIED, "arming denied: " + ", ".join(fails))
        self._armed = True
        self._arm_tick_pending = True  # targets are set on the next step (the arming tick)
        self._airborne_since_arming = False
        self._events.append(ArmedChanged(t_us, True, reason))
        self._text(SEV_INFO, "armed" + (" (forced)" if force else ""))
        return CommandResult(ACCEPTED)

    def _disarm(self, t_us: int, force: bool, reason: str) -> CommandResult:
        if not self._armed:
            return CommandResult(ACCEPTED)
        if not force and not self._landed:
            return self._refuse(DENIED, "disarm denied: vehicle in air")
        self._armed = False
        self._arm_tick_pending = False
        self.armed_since_us = None
        if self._mode == "AUTO.MISSION":
            self.mission.pause(t_us)
        self._events.append(ArmedChanged(t_us, False, reason))
        self._text(SEV_INFO, f"disarmed ({reason})")
        return CommandResult(ACCEPTED)

    def _on_arming_tick(self, t_us: int) -> None:
        """The first step after arming: rest the references at the vehicle and start the mode."""
        self._arm_tick_pending = False
        self.armed_since_us = t_us
        if self._landed:  # PX4 sets home where it arms (on the ground)
            self.home_ned = np.array([self._pos_ned[0], self._pos_ned[1], self._ground_down])
        self._controller.reset()
        self.path.reset(self._pos_ned if not self._landed else
                        (self._pos_ned[0], self._pos_ned[1], self._ground_down), self._yaw_ned)
        self._enter_targets(self._mode, t_us)

    # --- takeoff / land / RTL ---------------------------------------------------------------------------
    def _start_takeoff(self, t_us: int, alt: float, yaw_ned: float) -> None:
        self._takeoff_alt = alt
        self.path.set_position(t_us, (self._pos_ned[0], self._pos_ned[1], self.home_ned[2] - alt), yaw_ned)

    def _start_land(self, t_us: int, pos_ned=None) -> None:
        self._phase = "descend"
        if pos_ned is not None and math.isfinite(pos_ned[0]) and not self._landed:
            # go above the landing point first, then descend
            self._phase = "approach"
            self._land_xy = (float(pos_ned[0]), float(pos_ned[1]))
            self.path.set_position(t_us, (pos_ned[0], pos_ned[1], self._pos_ned[2]), math.nan)
            return
        if self._landed:
            self._phase = "down"
            self.path.set_position(t_us, (self._pos_ned[0], self._pos_ned[1], self._ground_down), math.nan)
            return
        self.path.set_velocity(t_us, (0.0, 0.0, self.config.land_speed_mps))

    def _start_rtl(self, t_us: int) -> None:
        if self._landed:
            self._start_land(t_us)
            self._phase = "land"
            return
        self._rtl_alt = max(self._param("RTL_RETURN_ALT"), self._alt)
        self._phase = "climb"
        self.path.set_position(t_us, (self._pos_ned[0], self._pos_ned[1], self.home_ned[2] - self._rtl_alt),
                               math.nan)

    def _tick_land(self, t_us: int) -> None:
        if self._phase == "approach":
            if self._reference_at(self._land_xy) and self._settled_at(self._land_xy):
                self._phase = "descend"
                self.path.set_velocity(t_us, (0.0, 0.0, self.config.land_speed_mps))
            return
        if self._phase == "descend":
            tgt, _yaw = self.path.target_ned()
            floor = self._ground_down + self.config.land_target_below_m
            if tgt[2] >= floor:
                self.path.set_position(t_us, (tgt[0], tgt[1], floor), math.nan)
            if self._landed:
                self._phase = "down"
                self.path.set_position(t_us, (self._pos_ned[0], self._pos_ned[1], self._ground_down), math.nan)

    def _tick_rtl(self, t_us: int) -> None:
        if self._phase == "climb" and abs(self._alt - self._rtl_alt) <= self.config.takeoff_tolerance_m * 2:
            self._phase = "return"
        if self._phase == "return":
            home = (self.home_ned[0], self.home_ned[1], self.home_ned[2] - self._rtl_alt)
            # descend from the home position itself: the shaped reference has arrived there and the
            # vehicle has settled (a vehicle swinging ahead of its reference would land off home)
            if self._cruise_to(t_us, home) and self._reference_at(home[:2]) and self._settled_at(home[:2]):
                self._start_land(t_us)
                self._phase = "descend"
        if self._phase in ("descend", "down", "approach"):
            self._tick_land(t_us)

    def _cruise_to(self, t_us: int, target_ned) -> bool:
        """Move the reference towards ``target_ned`` at the cruise speed, then a shaped step onto it;
        True once the reference is on the target."""
        tgt, _ = self.path.target_ned()
        target = np.asarray(target_ned, dtype=float)
        delta = target - tgt
        dist = float(np.linalg.norm(delta))
        if dist <= 1e-9:
            return True
        if dist > self.config.cruise_capture_m:
            self.path.set_velocity(t_us, delta / dist * self.config.cruise_speed_mps)
            return False
        self.path.set_position(t_us, target, math.nan)
        return True

    def _reference_at(self, xy, tol_m: float = 0.01) -> bool:
        """Whether the shaped position reference has arrived at ``xy`` (NED m) horizontally."""
        ref = self.path.reference_ned(self._time_us)
        return math.hypot(ref[0] - xy[0], ref[1] - xy[1]) <= tol_m

    def _settled_at(self, xy) -> bool:
        d = math.hypot(self._pos_ned[0] - xy[0], self._pos_ned[1] - xy[1])
        return d <= self.config.rtl_land_radius_m and \
            math.hypot(self._vel_ned[0], self._vel_ned[1]) <= self.config.settled_speed_mps

    # --- mission --------------------------------------------------------------------------------------
    def _run_mission(self, t_us: int) -> None:
        self.mission.default_acceptance_m = self._param("NAV_ACC_RAD")
        for act in self.mission.tick(t_us, self._pos_ned, self._landed):
            if isinstance(act, (Goto, Takeoff)):
                self._phase = ""  # a landing item before this one is over
            if isinstance(act, Goto):
                self.path.set_position(t_us, act.pos_ned, act.yaw_ned)
            elif isinstance(act, Takeoff):
                n, e, d = act.pos_ned
                if not math.isfinite(n):
                    n, e = self._pos_ned[0], self._pos_ned[1]
                self.path.set_position(t_us, (n, e, d), math.nan)
            elif isinstance(act, Land):
                self._start_land(t_us, act.pos_ned)
            elif isinstance(act, SetJoints):
                self._set_joints_normalised(t_us, act.p1, act.p2, "mission")
        if self._phase in ("approach", "descend", "down"):
            self._tick_land(t_us)
        self._collect_mission_events()

    def _set_joints_normalised(self, t_us: int, p1: float, p2: float, source: str) -> bool:
        if self._arm_frozen:
            self._text(SEV_WARNING, f"arm targets frozen ({source}): arm controller lost")
            return False
        q1 = denormalise_joint(p1, self._param("ARM_Q1_MIN"), self._param("ARM_Q1_MAX"))
        q2 = denormalise_joint(p2, self._param("ARM_Q2_MIN"), self._param("ARM_Q2_MAX"))
        self.path.set_joints(t_us, q1, q2)
        return True

    # --- offboard -------------------------------------------------------------------------------------
    def _offboard_stream_ok(self, t_us: int) -> bool:
        return offboard_stream_ok(self._sp_times, t_us, self.config.offboard_max_gap_us)

    def offboard_setpoint(self, time_us, frame, type_mask, pos, vel, acc, yaw, yaw_rate) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED (NED, m, m/s, rad); False when rejected (counted, logged)."""
        t_us = int(time_us)
        try:
            sp = decode_offboard(int(frame), int(type_mask), pos, vel, acc, _num(yaw), _num(yaw_rate),
                                 self._pos_ned, self._yaw_ned, max_distance_m=self.config.max_distance_m,
                                 max_altitude_m=self.config.max_altitude_m,
                                 max_speed_mps=self.config.max_speed_mps)
        except (SetpointError, TypeError, ValueError) as exc:
            self.counters["offboard_rejected"] += 1
            # an operator text at most once a second (sim time): a bad stream must not flood the link
            if self._reject_text_us is None or t_us - self._reject_text_us >= 1_000_000:
                self._reject_text_us = t_us
                self._text(SEV_WARNING, f"offboard setpoint rejected: {exc}")
            else:
                log.debug("offboard setpoint rejected: %s", exc)
            return False
        self.counters["offboard_setpoints"] += 1
        self._sp_times = (self._sp_times + [t_us])[-5:]
        self._sp_last = sp
        if self._mode == "OFFBOARD" and self._armed and not self._arm_tick_pending:
            self._apply_offboard(t_us, sp)
        return True

    def _apply_offboard(self, t_us: int, sp: PositionTarget) -> None:
        if math.isfinite(sp.pos[0]):
            self.path.set_position(t_us, sp.pos, sp.yaw)
        elif math.isfinite(sp.vel[0]):
            self.path.set_velocity(t_us, sp.vel, sp.yaw, sp.yaw_rate)
        elif math.isfinite(sp.yaw):
            self.path.set_position(t_us, None, sp.yaw)
        else:  # yaw rate only: hold position, turn
            self.path.set_velocity(t_us, (0.0, 0.0, 0.0), math.nan, sp.yaw_rate)

    def _tick_offboard(self, t_us: int) -> None:
        last = self._sp_times[-1] if self._sp_times else None
        if last is None or t_us - last > round(self._param("COM_OF_LOSS_T") * 1e6):
            self.counters["failsafes"] += 1
            self._text(SEV_CRITICAL, "offboard setpoints lost: holding position")
            self._switch("AUTO.LOITER", t_us, "offboard loss")

    # --- commands -------------------------------------------------------------------------------------
    def command(self, command: int, params: tuple, time_us: int, *, frame: int | None = None) -> CommandResult:
        """COMMAND_LONG/COMMAND_INT with its 7 params -> exactly one CommandResult (MAV_RESULT).

        Handled: 400 arm/disarm (p1 1/0, p2 21196 = force), 22 takeoff (p4 yaw deg, p7 altitude AMSL,
        or relative in a COMMAND_INT with a relative-altitude frame; NaN -> MIS_TAKEOFF_ALT), 21 land,
        20 RTL, 176 DO_SET_MODE (p1 flags, p2 PX4 main mode, p3 sub mode), 300 MISSION_START (p1 first
        item), 187 DO_SET_ACTUATOR (p1/p2 joints normalised -1..1, NaN = leave). Anything else:
        UNSUPPORTED (511/512/520 are answered by the MAVLink face, not here).
        """
        self.counters["commands"] += 1
        t_us = int(time_us)
        try:
            p = [_num(v) for v in params]
        except TypeError:
            p = []
        if len(p) != 7:
            return self._refuse(FAILED, f"command {command}: expected 7 params")
        handler = {
            CMD_ARM: self._cmd_arm, CMD_TAKEOFF: self._cmd_takeoff, CMD_LAND: self._cmd_land,
            CMD_RTL: self._cmd_rtl, CMD_DO_SET_MODE: self._cmd_set_mode,
            CMD_MISSION_START: self._cmd_mission_start, CMD_DO_SET_ACTUATOR: self._cmd_actuator,
        }.get(int(command))
        if handler is None:
            self.counters["commands_unsupported"] += 1
            log.info("unsupported command %s", command)
            return CommandResult(UNSUPPORTED, f"command {command} unsupported")
        return handler(p, t_us, frame)

    def _cmd_arm(self, p, t_us, _frame) -> CommandResult:
        force = p[1] == FORCE_ARM_MAGIC
        if p[0] == 1.0:
            return self._arm(t_us, force, "command")
        if p[0] == 0.0:
            return self._disarm(t_us, force, "command")
        return self._refuse(DENIED, f"arm: param1 must be 0 or 1, got {p[0]:g}")

    def _cmd_takeoff(self, p, t_us, frame) -> CommandResult:
        if not self._armed:
            return self._refuse(DENIED, "takeoff denied: not armed")
        if math.isnan(p[6]):
            alt = self._param("MIS_TAKEOFF_ALT")
        elif not math.isfinite(p[6]):
            return self._refuse(DENIED, "takeoff denied: altitude not finite")
        elif frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            alt = p[6]
        else:
            alt = p[6] - self.config.home.alt_m  # AMSL (MAVLink spec, PX4)
        if not 0.0 < alt <= self.config.max_altitude_m:
            return self._refuse(DENIED, f"takeoff denied: altitude {alt:.1f} m above home")
        if not (math.isnan(p[3]) or abs(p[3]) <= 360.0):
            return self._refuse(DENIED, f"takeoff denied: yaw {p[3]:g} deg")
        if self._mode == "AUTO.TAKEOFF" and abs(alt - self._takeoff_alt) < 1e-6:
            return CommandResult(ACCEPTED)  # a retried duplicate
        why = self._mode_check("AUTO.TAKEOFF", t_us)
        if why is not None:
            return self._refuse(DENIED, why)
        self._switch("AUTO.TAKEOFF", t_us, "takeoff")
        yaw = math.radians(p[3]) if math.isfinite(p[3]) else math.nan
        if self._arm_tick_pending:
            self._takeoff_alt = alt
            self._takeoff_request = (alt, yaw)
        else:
            self._start_takeoff(t_us, alt, yaw)
        return CommandResult(ACCEPTED)

    def _cmd_land(self, p, t_us, _frame) -> CommandResult:
        if not self._armed:
            return self._refuse(DENIED, "land denied: not armed")
        return self.request_mode("AUTO.LAND", t_us, "land")

    def _cmd_rtl(self, p, t_us, _frame) -> CommandResult:
        if not self._armed:
            return self._refuse(DENIED, "RTL denied: not armed")
        return self.request_mode("AUTO.RTL", t_us, "RTL")

    def _cmd_set_mode(self, p, t_us, _frame) -> CommandResult:
        if not all(math.isfinite(v) for v in p[0:3]):
            return self._refuse(DENIED, "set mode denied: params not finite")
        if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self._refuse(UNSUPPORTED, "set mode: only custom (PX4) modes")
        return self.request_mode(mode_from_parts(int(p[1]), int(p[2])), t_us, "command")

    def _cmd_mission_start(self, p, t_us, _frame) -> CommandResult:
        if not self.mission.items:
            return self._refuse(DENIED, "mission start denied: no mission")
        first = p[0]
        if math.isfinite(first) and first != 0:
            if not (first == int(first) and 0 <= first < self.mission.count):
                return self._refuse(DENIED, f"mission start denied: item {first:g}")
            self.mission.set_current(int(first), t_us)
        elif self.mission.state == MISSION_STATE_COMPLETE:
            self.mission.set_current(0, t_us)
        if self._mode == "AUTO.MISSION":
            if self._armed and not self._arm_tick_pending and self.mission.state != MISSION_STATE_ACTIVE:
                self.mission.start(t_us)
                self._run_mission(t_us)
            return CommandResult(ACCEPTED)
        return self.request_mode("AUTO.MISSION", t_us, "mission start")

    def _cmd_actuator(self, p, t_us, _frame) -> CommandResult:
        for i, v in enumerate(p[0:2]):
            if not (math.isnan(v) or -1.0 <= v <= 1.0):
                return self._refuse(DENIED, f"actuator denied: param{i + 1} {v:g} outside -1..1")
        if not (math.isnan(p[6]) or p[6] == 0.0):
            return self._refuse(DENIED, f"actuator denied: set index {p[6]:g}")
        if math.isnan(p[0]) and math.isnan(p[1]):
            return CommandResult(ACCEPTED)
        if not self._set_joints_normalised(t_us, p[0], p[1], "command"):
            return self._refuse(DENIED, "actuator denied: arm controller lost")
        return CommandResult(ACCEPTED)

    # --- links ------------------------------------------------------------------------------------------
    def gcs_heartbeat(self, wall_s: float) -> None:
        """A ground station HEARTBEAT arrived at wall time ``wall_s`` (s, monotonic)."""
        self._gcs_seen = True
        self._gcs_last_wall = float(wall_s)
        if self._gcs_lost:
            self._gcs_lost = False
            self._text(SEV_INFO, "GCS link regained")

    def check_links(self, wall_s: float) -> None:
        """Judge the GCS link at wall time ``wall_s``: lost for COM_DL_LOSS_T -> NAV_DLL_ACT (once)."""
        if not self._gcs_seen or self._gcs_lost or self._gcs_last_wall is None:
            return
        if wall_s - self._gcs_last_wall <= self._param("COM_DL_LOSS_T"):
            return
        self._gcs_lost = True
        new = dll_failsafe_mode(int(self.params.get("NAV_DLL_ACT")))
        if not self._armed or self._landed or new is None:
            self._text(SEV_WARNING, "GCS link lost")
            return
        self.counters["failsafes"] += 1
        self._text(SEV_CRITICAL, f"GCS link lost: failsafe {new}")
        if new != self._mode:
            self._switch(new, self._time_us, "GCS link loss")

    def set_arm_controller_alive(self, alive: bool, time_us: int) -> None:
        """Liveliness of the arm controller changed (``uam/S/alive/arm``)."""
        alive = bool(alive)
        if alive == self._arm_alive:
            return
        self._arm_alive = alive
        t_us = int(time_us)
        if alive:
            self._arm_alive_since_us = t_us
            self._arm_frozen = False
            self._text(SEV_INFO, "arm controller alive")
            return
        if self._armed:
            self.counters["failsafes"] += 1
            self._arm_frozen = True
            self.path.freeze_joints(t_us)
            self._text(SEV_CRITICAL, "arm controller lost: hold, arm frozen")
            if self._mode not in HOLD_MODES and not self._landed:
                self._switch("AUTO.LOITER", t_us, "arm controller lost")
        else:
            self._text(SEV_WARNING, "arm controller lost")

    def set_plant_connected(self, connected: bool) -> None:
        """The plant (simulator) link went up or down."""
        connected = bool(connected)
        if connected == self._plant_connected:
            return
        self._plant_connected = connected
        if connected:
            self._text(SEV_INFO, "plant link up")
            self._controller.reset()
            return
        self._estimate_ok = False
        self.counters["failsafes"] += 1
        self._text(SEV_CRITICAL, "plant link lost: sensors unhealthy")
        if self._armed:
            self._disarm(self._time_us, True, "plant link lost")

    # --- the step -----------------------------------------------------------------------------------------
    def _take_estimate(self, estimate) -> None:
        # the sum of finite values is finite; one NaN or inf makes it not (one check instead of twelve)
        ok = estimate is not None and math.isfinite(float(estimate.pose.sum()) + float(estimate.rates.sum()))
        if not ok:
            self.counters["bad_estimates"] += 1
            self._estimate_ok = False
            return
        self._estimate = estimate
        self._estimate_ok = True
        self._pos_ned = frames.vec_ned_from_model(estimate.pose[0:3])
        self._vel_ned = frames.vec_ned_from_model(estimate.rates[0:3])
        self._yaw_ned = float(frames.euler_ned_from_model(estimate.pose[3:6])[2])

    def _take_arm(self, arm) -> None:
        if arm is None:
            return
        vals = np.array([arm.q1, arm.q2, arm.dq1, arm.dq2], dtype=float)
        if not np.all(np.isfinite(vals)):
            self.counters["bad_arm_states"] += 1
            return
        self._joints = vals
        self._arm_state_seen = True

    @property
    def _landed(self) -> bool:
        return self._land.landed

    def _update_landed(self, t_us: int) -> None:
        change = self._land.update(t_us, -self._pos_ned[2] - self.config.ground_z_m, -self._vel_ned[2])
        if change == "takeoff" and self._armed:
            self._airborne_since_arming = True
        elif change == "touchdown":
            self._text(SEV_INFO, "landed")

    def _auto_disarm(self, t_us: int) -> None:
        delay = self._param("COM_DISARM_LAND")
        if (self._armed and self._landed and self._airborne_since_arming and delay >= 0
                and self._land.landed_since_us is not None
                and t_us - self._land.landed_since_us >= round(delay * 1e6)):
            self._disarm(t_us, True, "auto-disarm after landing")

    def _idle(self) -> bool:
        """Motors off: disarmed, no usable state, or resting on the ground with nothing to climb to."""
        if not self._armed or not self._estimate_ok or not self._plant_connected:
            return True
        if self._landed:
            tgt, _ = self.path.target_ned()
            return -(tgt[2] - self._ground_down) <= self.config.landed_tolerance_m
        return False

    def step(self, time_us: int, estimate, arm: codec.ArmState | None) -> StepOutput:
        """Run the flight logic and the controller for the plant state at ``time_us`` (sim us).

        ``estimate``: ``uam_sitl.control.estimator.Estimate`` (model frame) of the same step, ``arm``: the
        newest joint state (None: none yet). A step also counts as news from the plant."""
        t_us = int(time_us)
        self.counters["steps"] += 1
        self._time_us = t_us
        if not self._plant_connected:
            self.set_plant_connected(True)
        self._take_estimate(estimate)
        self._take_arm(arm)
        self._update_landed(t_us)
        if self._armed and self._arm_tick_pending:
            self._on_arming_tick(t_us)
        elif self._armed:
            if self._mode == "OFFBOARD":
                self._tick_offboard(t_us)
            if self._mode == "AUTO.TAKEOFF" and abs(self._alt - self._takeoff_alt) <= self.config.takeoff_tolerance_m:
                self._text(SEV_INFO, f"takeoff done at {self._alt:.1f} m")
                self._switch("AUTO.LOITER", t_us, "takeoff done", keep_target=True)
            elif self._mode == "AUTO.MISSION":
                self._run_mission(t_us)
            elif self._mode == "AUTO.LAND":
                self._tick_land(t_us)
            elif self._mode == "AUTO.RTL":
                self._tick_rtl(t_us)
            self._auto_disarm(t_us)
        ref = self.path.flight_reference(t_us)
        arm_sp = self.path.arm_setpoint(t_us)
        accel = (0.0,) * 6
        if self._idle():
            motors = np.zeros(4)
            self._controller.reset()
        else:
            out = self._controller.update(t_us, self._estimate, self._joints, ref)
            raw = np.asarray(out.motor_commands, dtype=float)
            accel_arr = np.asarray(out.expected_accel, dtype=float)
            if math.isfinite(float(raw.sum()) + float(accel_arr.sum())):
                motors = np.clip(raw, 0.0, 1.0)
                accel = tuple(accel_arr.tolist())
            else:
                self.counters["controller_nonfinite"] += 1
                log.error("flight controller gave non-finite output at %d us: %s", t_us, raw)
                self._controller.reset()
                motors = np.clip(np.nan_to_num(raw, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
                accel = tuple(np.nan_to_num(accel_arr, nan=0.0, posinf=0.0, neginf=0.0).tolist())
        if self._estimate is not None:
            pose = tuple(self._estimate.pose.tolist())
            rates = tuple(self._estimate.rates.tolist())
        else:
            pose, rates = (0.0,) * 6, (0.0,) * 6
        tgt, yaw = self.path.target_ned()
        vel = tuple(frames.vec_ned_from_model(ref.vel).tolist())
        target = PositionTarget(tuple(float(v) for v in tgt), vel, (math.nan,) * 3, float(yaw), math.nan)
        self._last_output = StepOutput(motors, codec.VehicleState(t_us, pose, rates, accel), arm_sp, target)
        self._collect_mission_events()
        return self._last_output

    # --- status -------------------------------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return self._armed

    @property
    def landed_state(self) -> int:
        if not self._armed:
            return LANDED_ON_GROUND if self._landed else LANDED_IN_AIR
        if self._landed:
            tgt, _ = self.path.target_ned()
            climbing = -(tgt[2] - self._ground_down) > self.config.landed_tolerance_m
            return LANDED_TAKEOFF if climbing else LANDED_ON_GROUND
        if self._mode == "AUTO.LAND" or (self._mode == "AUTO.RTL" and self._phase in ("descend", "down")) or \
                self._phase == "descend":
            return LANDED_LANDING
        if self._mode == "AUTO.TAKEOFF":
            return LANDED_TAKEOFF
        return LANDED_IN_AIR

    def sensors_healthy(self) -> int:
        ok = self._plant_connected and self._estimate_ok and self._estimate is not None and \
            self._time_us - self._estimate.time_us <= self.config.state_timeout_us
        bits = SENSORS if ok else 0
        if not self.prearm_failures() or self._armed and ok:
            bits |= PREARM
        return bits

    @property
    def control_config_in_force(self) -> ControlConfig:
        """The controllers' configuration now (defaults + [control] + parameters)."""
        return self._control_config

    @property
    def position_target(self) -> PositionTarget:
        """The raw target in force (NED), as POSITION_TARGET_LOCAL_NED reports it."""
        if self._last_output is not None:
            return self._last_output.position_target
        tgt, yaw = self.path.target_ned()
        return PositionTarget(tuple(float(v) for v in tgt), yaw=float(yaw))

    @property
    def status(self) -> VehicleStatus:
        from uam_sitl.contracts import geo

        lat, lon, alt = geo.geodetic_from_ned(self.config.home, *self.home_ned)
        custom = MODE_CUSTOM[self._mode]
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self._armed else 0)
        if not self._plant_connected:
            sys_status = mavlink.MAV_STATE_CRITICAL
        else:
            sys_status = mavlink.MAV_STATE_ACTIVE if self._armed else mavlink.MAV_STATE_STANDBY
        return VehicleStatus(
            time_us=self._time_us, armed=self._armed, mode=self._mode, base_mode=base, custom_mode=custom,
            system_status=sys_status, landed_state=self.landed_state,
            home_ned=tuple(float(v) for v in self.home_ned), home_lat_deg=float(lat), home_lon_deg=float(lon), home_alt_m=float(alt),
            sensors_present=SENSORS | PREARM, sensors_enabled=SENSORS | PREARM,
            sensors_healthy=self.sensors_healthy(),
            mission_seq=self.mission.current_seq, mission_total=self.mission.count, mission_state=self.mission.state,
            position_target=self.position_target,
            joint_targets=tuple(float(v) for v in self.path.joint_targets()),
            plant_connected=self._plant_connected, arm_controller_alive=self._arm_alive, gcs_seen=self._gcs_seen,
            counters={**self.counters, **{f"params_{k}": v for k, v in self.params.counters.items()},
                      **{f"mission_{k}": v for k, v in self.mission.counters.items()}},
        )

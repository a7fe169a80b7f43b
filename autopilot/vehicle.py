"""The vehicle: the autopilot's flight logic behind one socket-free object.

It wires the parts (PX4's split) and is what the MAVLink face (``autopilot.main`` and friends) feeds:

* ``autopilot.control_step``: the state intake and the flight controller call (-> :class:`StepOutput`);
* ``autopilot.commander``: modes, arming, prearm checks, failsafes, link loss, the answers to requests;
* ``autopilot.navigator``: the flight behaviours (hold, takeoff, land, RTL, mission, offboard) that set
  targets on the setpoint path (``autopilot.setpoints.TargetPath``);
* ``autopilot.status``: the MAVLink status snapshot.

Calls:

* ``step(time_us, estimate, arm)`` once per plant step (sim time from HIL_SENSOR) -> :class:`StepOutput`
  (motor commands for HIL_ACTUATOR_CONTROLS, ``codec.VehicleState`` and ``codec.ArmSetpoint`` for the
  bus, the current raw :class:`~autopilot.setpoints.PositionTarget` for POSITION_TARGET_LOCAL_NED);
* ``request(request, time_us)`` for a typed request of ``autopilot.requests`` (decoded from
  COMMAND_LONG / COMMAND_INT / SET_MODE by ``autopilot.command_handler``) -> one :class:`CommandResult`;
* ``offboard_setpoint(...)`` for SET_POSITION_TARGET_LOCAL_NED;
* link news: ``gcs_heartbeat(wall_s)``, ``check_links(wall_s)`` (call it regularly, e.g. 10 Hz),
  ``set_arm_controller_alive(alive, time_us)``, ``set_plant_connected(connected)``;
* ``drain_events()``: what happened since the last call, in order (StatusText, ModeChanged,
  ArmedChanged, MissionItemReached, MissionCurrent).

No I/O happens here (the parameter file is written by ``ParamStore``, which the caller creates and
loads). Every time is sim time in integer microseconds unless its name says ``wall``. Positions:
MAVLink world NED on the command side, model frame (NWU z-up) towards the controllers.
"""

from __future__ import annotations

import numpy as np

from uam_sitl.contracts import codec, geo
from uam_sitl.control.config import ControlConfig

from .commander import MODE_CUSTOM, Commander, LandDetector, LinkFailsafes, LinkState, RequestHandler
from .config import AutopilotConfig
from .control_step import (ControlStep, StateIntake, StepOutput, control_config_from_params,
                           default_controller_factory, position_target, warm_up_controllers)
from .events import SEV_INFO, ArmedChanged, EventQueue, ModeChanged, StatusText
from .geofence import GeofenceStore, RallyStore
from .mission import MissionCurrent, MissionItem, MissionItemReached, MissionStore
from .navigator import Navigator
from .params import ParamStore
from .requests import CommandResult
from .setpoints import PositionTarget, TargetPath
from .status import (PREARM, SENSORS, VehicleStatus, base_mode, geofence_bits, landed_state, sensors_healthy,
                     system_status)

__all__ = ["Vehicle", "StepOutput", "CommandResult", "VehicleStatus", "StatusText", "ModeChanged",
           "ArmedChanged", "MissionItemReached", "MissionCurrent", "MissionItem", "PositionTarget",
           "default_controller_factory", "warm_up_controllers"]


class Vehicle:
    """The flight logic (see the module docstring). No I/O; sim time in int us.

    ``config``: :class:`~autopilot.config.AutopilotConfig`; ``params``: a loaded
    :class:`~autopilot.params.ParamStore` (its control parameters override ``control_config``'s
    values where they differ from their defaults, and later sets take effect in flight);
    ``controller_factory``: see :class:`~autopilot.control_step.ControlStep`.
    Parts: ``control``, ``intake``, ``commander``, ``navigator``, ``mission``, ``fence``, ``rally``,
    ``path``, ``events``.
    """

    def __init__(self, config: AutopilotConfig, params: ParamStore, *, controller_factory=None,
                 control_config: ControlConfig | None = None) -> None:
        self.config = config
        self.params = params
        base = control_config if control_config is not None else ControlConfig()
        self.control = ControlStep(control_config_from_params(base, params), controller_factory)
        self.mission = MissionStore(config.home, max_distance_m=config.max_distance_m,
                                    max_altitude_m=config.max_altitude_m,
                                    takeoff_tolerance_m=config.takeoff_tolerance_m,
                                    ground_down_m=-config.ground_z_m)
        self.fence = GeofenceStore(config.home, max_distance_m=config.max_distance_m,
                                   max_altitude_m=config.max_altitude_m)
        self.rally = RallyStore(config.home, max_distance_m=config.max_distance_m,
                                max_altitude_m=config.max_altitude_m)
        self.path = TargetPath(self.control.config.shaping_s)
        self.events = EventQueue(self.mission)
        self.intake = StateIntake()
        self.links = LinkState(arm_alive=bool(config.arm_alive_at_start))
        land = LandDetector(config.landed_tolerance_m, config.landed_speed_mps, config.landed_time_us)
        self.navigator = Navigator(config, params, self.path, self.intake, land, self.mission, self.events,
                                   self.rally, arm_alive=lambda: self.links.arm_alive)
        self.commander = Commander(config, params, self.intake, self.links, land, self.navigator, self.mission,
                                   self.events, self.fence)
        self._requests = RequestHandler(config, params, self.commander, self.navigator, self.mission, self.fence)
        self._failsafes = LinkFailsafes(params, self.links, self.commander, self.navigator, self.control,
                                        self.intake, self.events)
        self._last_output: StepOutput | None = None
        params.add_listener(self._on_param)

    def _on_param(self, name: str, value) -> None:
        cfg = self.control.apply_param(name, value)
        if cfg is None:
            return
        self.path.set_shaping(cfg.shaping_s)
        self.events.text(SEV_INFO, f"{name} set to {value:g}")

    # --- the MAVLink face's calls ---------------------------------------------------------------------
    def request(self, request, time_us: int) -> CommandResult:
        """One typed request (``autopilot.requests``) -> exactly one CommandResult (MAV_RESULT)."""
        return self._requests.handle(request, time_us)

    def offboard_setpoint(self, time_us, frame, type_mask, pos, vel, acc, yaw, yaw_rate) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED (NED, m, m/s, rad); False when rejected (counted, logged)."""
        t_us = int(time_us)
        sp = self.navigator.offboard.receive(t_us, frame, type_mask, pos, vel, acc, yaw, yaw_rate)
        if sp is None:
            return False
        if self.commander.mode == "OFFBOARD" and self.commander.targets_active:
            self.navigator.offboard.apply(t_us, sp)
        return True

    def gcs_heartbeat(self, wall_s: float, sysid: int | None = None) -> bool:
        """A ground station HEARTBEAT from system ``sysid`` arrived at wall time ``wall_s`` (s,
        monotonic); it counts only from the first system heard (``LinkFailsafes.gcs_heartbeat``)."""
        return self._failsafes.gcs_heartbeat(wall_s, sysid)

    def check_links(self, wall_s: float) -> None:
        """Judge the GCS link at wall time ``wall_s``: lost for COM_DL_LOSS_T -> NAV_DLL_ACT (once)."""
        self._failsafes.check_links(wall_s)

    def set_arm_controller_alive(self, alive: bool, time_us: int) -> None:
        """Liveliness of the arm controller changed (``uam/S/alive/arm``)."""
        self._failsafes.set_arm_controller_alive(alive, time_us)

    def set_plant_connected(self, connected: bool) -> None:
        """The plant (simulator) link went up or down."""
        self._failsafes.set_plant_connected(connected)

    def drain_events(self) -> list:
        """Events since the last call, in order; mission events are merged in where they happened."""
        return self.events.drain()

    # --- the step -------------------------------------------------------------------------------------
    def step(self, time_us: int, estimate, arm: codec.ArmState | None) -> StepOutput:
        """Run the flight logic and the controller for the plant state at ``time_us`` (sim us).

        ``estimate``: ``uam_sitl.control.estimator.Estimate`` (model frame) of the same step, ``arm``: the
        newest joint state (None: none yet). A step also counts as news from the plant."""
        t_us = int(time_us)
        if not self.links.plant_connected:
            self.set_plant_connected(True)
        self.intake.take(t_us, estimate, arm)
        cmd = self.commander
        cmd.update_landed(t_us)
        cmd.check_failure(t_us)
        if cmd.arming_tick_due:
            self.control.reset()
            cmd.arming_tick(t_us)
        elif cmd.armed:
            cmd.tick(t_us)
        cmd.check_fence(t_us)
        ref, arm_sp = self.path.references(t_us)  # advances a velocity target: once per step
        motors, vehicle_state = self.control.step(t_us, self.intake.estimate, self.intake.joints, ref,
                                                  idle=self._idle())
        self._last_output = StepOutput(motors, vehicle_state, arm_sp, position_target(self.path, ref))
        self.events.collect_mission()
        return self._last_output

    def _idle(self) -> bool:
        """Motors off: disarmed, no usable state, or resting on the ground with nothing to climb to."""
        if not self.commander.armed or not self.intake.ok or not self.links.plant_connected:
            return True
        if self.commander.landed:
            return self.navigator.target_height_m() <= self.config.landed_tolerance_m
        return False

    # --- status ---------------------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        return self.commander.mode

    @property
    def armed(self) -> bool:
        return self.commander.armed

    @property
    def armed_since_us(self) -> int | None:
        """Sim time of the arming tick (None while disarmed)."""
        return self.commander.armed_since_us

    @property
    def home_ned(self) -> np.ndarray:
        return self.navigator.home_ned

    @property
    def control_config(self) -> ControlConfig:
        """The controllers' configuration now (defaults + [control] + parameters)."""
        return self.control.config

    control_config_in_force = control_config

    @property
    def counters(self) -> dict:
        return {**self.intake.counters, **self._requests.counters, **self.commander.counters,
                **self.navigator.offboard.counters, **self.control.counters}

    def prearm_failures(self) -> list[str]:
        """The prearm checks that fail now (empty: the vehicle may arm)."""
        return self.commander.prearm_failures()

    @property
    def landed_state(self) -> int:
        cmd = self.commander
        return landed_state(armed=cmd.armed, landed=cmd.landed,
                            climbing=self.navigator.target_height_m() > self.config.landed_tolerance_m,
                            landing=self.navigator.landing(cmd.mode), taking_off=cmd.mode == "AUTO.TAKEOFF")

    def sensors_healthy(self) -> int:
        est = self.intake.estimate
        ok = self.links.plant_connected and self.intake.ok and est is not None and \
            self.intake.time_us - est.time_us <= self.config.state_timeout_us
        return sensors_healthy(sensors_ok=ok, armable=not self.prearm_failures() or self.armed and ok)

    @property
    def position_target(self) -> PositionTarget:
        """The raw target in force (NED), as POSITION_TARGET_LOCAL_NED reports it."""
        if self._last_output is not None:
            return self._last_output.position_target
        tgt, yaw = self.path.target_ned()
        return PositionTarget(tuple(float(v) for v in tgt), yaw=float(yaw))

    @property
    def status(self) -> VehicleStatus:
        home = self.home_ned
        lat, lon, alt = geo.geodetic_from_ned(self.config.home, *home)
        armed, mode, links = self.armed, self.mode, self.links
        fence = geofence_bits(present=self.fence.present, enabled=int(self.params.get("GF_ACTION")) != 0,
                              breached=self.commander.fence_breached)
        return VehicleStatus(
            time_us=self.intake.time_us, armed=armed, mode=mode, base_mode=base_mode(armed),
            custom_mode=MODE_CUSTOM[mode],
            system_status=system_status(plant_connected=links.plant_connected, armed=armed),
            landed_state=self.landed_state, home_ned=tuple(float(v) for v in home), home_lat_deg=float(lat),
            home_lon_deg=float(lon), home_alt_m=float(alt),
            sensors_present=SENSORS | PREARM | fence[0], sensors_enabled=SENSORS | PREARM | fence[1],
            sensors_healthy=self.sensors_healthy() | fence[2],
            mission_seq=self.mission.current_seq, mission_total=self.mission.count, mission_state=self.mission.state,
            position_target=self.position_target,
            joint_targets=tuple(float(v) for v in self.path.joint_targets()),
            plant_connected=links.plant_connected, arm_controller_alive=links.arm_alive, gcs_seen=links.gcs_seen,
            counters={**self.counters, **{f"params_{k}": v for k, v in self.params.counters.items()},
                      **{f"mission_{k}": v for k, v in self.mission.counters.items()}},
        )

"""The control step: estimate and joint state in, motor commands and the bus samples out.

What one plant step needs around the flight logic, and what an in-process loop would call on its own:

* :class:`StateIntake` takes the step's estimate (model frame, ``uam_sitl.control.estimator.Estimate``)
  and the arm joints of t_{k-1} (``codec.ArmState``), drops non-finite ones, and keeps the NED view
  of the vehicle the flight logic reads;
* :class:`ControlStep` runs the flight controller on that estimate, the joints and the reference
  (``FlightReference``, model frame) -> motor commands (0..1) and the ``codec.VehicleState`` with the
  controller's expected acceleration; the vehicle adds the arm setpoint and the raw target
  (:class:`StepOutput`).

Sim time is integer microseconds.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass

import numpy as np

from uam_sitl.contracts import codec, frames
from uam_sitl.control.config import ControlConfig
from uam_sitl.control.registry import config_with_params, parameters as control_parameters

from .setpoints import PositionTarget

log = logging.getLogger(__name__)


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


def default_controller_factory(control_config):
    """The flight cascade with its internal model (``ControlConfig.model`` / ``.params``)."""
    from uam_sitl.control.cascade import FlightController
    from uam_sitl.model.dynamics import RobotModel

    return FlightController(control_config, RobotModel(control_config.model, control_config.params))


def warm_up_controllers(control_config) -> None:
    """Run the estimator once and a throw-away flight controller of every kind for a few ticks, so the
    compiled kernels they use are loaded before the first step that needs them (loading them on the arming tick took about
    0.5 s, and the plant counted late lockstep replies)."""
    from uam_sitl.control.estimator import Estimate, estimate_from_odometry
    from uam_sitl.control.reference import FlightReference
    from uam_sitl.plant.sensors import Odometry

    f32 = np.float32  # the estimate of an ODOMETRY as the plant link decodes it (float32 fields)
    estimate_from_odometry(Odometry(0, np.zeros(3, f32), np.array([1.0, 0.0, 0.0, 0.0], f32), np.zeros(3, f32),
                                    np.zeros(3, f32)))

    for kind in ("ismc", "smc", "pid"):
        fc = default_controller_factory(dataclasses.replace(control_config, controller=kind))
        fc.reset()
        ref = FlightReference(np.array([0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3), 0.1)
        for k in range(3):
            est = Estimate(k * 10_000, np.array([0.0, 0.0, 0.01 * k, 0.0, 0.0, 0.0]), np.zeros(6))
            fc.update(k * 10_000, est, (0.0, 0.0, 0.0, 0.0), ref)


def control_config_from_params(base: ControlConfig, params) -> ControlConfig:
    """``base`` with the control parameters of ``params`` (a ``ParamStore``) that differ from their defaults."""
    changed = {spec.name: params.get(spec.name) for spec in control_parameters()
               if spec.name in params and not params.is_default(spec.name)}
    return config_with_params(base, changed)


class StateIntake:
    """The vehicle state the flight logic works from, taken once per plant step.

    time_us: sim time of the last step; estimate: the last finite estimate (model frame; None before
    the first); ok: the last step's estimate was usable (and the plant link is up); pos_ned (m),
    vel_ned (m/s): world NED, yaw_ned (rad, NED) of ``estimate``; joints: q1, q2 (rad), dq1, dq2
    (rad/s) of the last finite arm state (zeros before the first).
    """

    def __init__(self) -> None:
        self.time_us = 0
        self.estimate = None
        self.ok = False
        self._ned = (np.zeros(3), np.zeros(3), 0.0)  # of ``estimate``; None: not computed yet
        self.joints = np.zeros(4)
        self.arm_state_seen = False
        self.counters = {"steps": 0, "bad_estimates": 0, "bad_arm_states": 0}

    def take(self, t_us: int, estimate, arm: codec.ArmState | None) -> None:
        """The estimate and arm state (None: none yet) of the step at ``t_us``."""
        self.counters["steps"] += 1
        self.time_us = int(t_us)
        self._take_estimate(estimate)
        self._take_arm(arm)

    def invalidate(self) -> None:
        """The estimate is no longer usable (the plant link went down)."""
        self.ok = False

    def _take_estimate(self, estimate) -> None:
        # the sum of finite values is finite; one NaN or inf makes it not (one check instead of twelve)
        ok = estimate is not None and math.isfinite(sum(estimate.pose.tolist()) + sum(estimate.rates.tolist()))
        if not ok:
            self.counters["bad_estimates"] += 1
            self.ok = False
            return
        self.estimate = estimate
        self.ok = True
        self._ned = None  # the NED view is computed when the flight logic first reads it

    def _ned_view(self) -> tuple:
        if self._ned is None:
            est = self.estimate
            self._ned = (frames.vec_ned_from_model(est.pose[0:3]), frames.vec_ned_from_model(est.rates[0:3]),
                         float(frames.euler_ned_from_model(est.pose[3:6])[2]))
        return self._ned

    @property
    def pos_ned(self) -> np.ndarray:
        return self._ned_view()[0]

    @property
    def vel_ned(self) -> np.ndarray:
        return self._ned_view()[1]

    @property
    def yaw_ned(self) -> float:
        return self._ned_view()[2]

    def _take_arm(self, arm) -> None:
        if arm is None:
            return
        isfinite = math.isfinite  # four scalar checks: a tenth of np.isfinite on an array
        if not (isfinite(arm.q1) and isfinite(arm.q2) and isfinite(arm.dq1) and isfinite(arm.dq2)):
            self.counters["bad_arm_states"] += 1
            return
        self.joints = np.array([arm.q1, arm.q2, arm.dq1, arm.dq2], dtype=float)
        self.arm_state_seen = True


class ControlStep:
    """The flight controller, one call per step.

    ``controller_factory(control_config)`` -> an object with ``reset()``,
    ``update(t_us, estimate, joints[4], FlightReference) -> FlightOutput`` (``motor_commands``,
    ``expected_accel``) and optionally ``update_config(control_config)`` (default:
    :func:`default_controller_factory`). A non-finite output is counted, logged, resets the
    controller and never reaches the motors as NaN. :attr:`last_output`: the controller's
    ``FlightOutput`` of the last step (None when that step was idle), e.g. its attitude target.
    """

    def __init__(self, control_config: ControlConfig, controller_factory=None) -> None:
        self._config = control_config
        self._factory = controller_factory or default_controller_factory
        self.controller = self._factory(control_config)
        self.last_output = None
        self.counters = {"param_apply_errors": 0, "controller_nonfinite": 0}

    @property
    def config(self) -> ControlConfig:
        """The controllers' configuration now (defaults + [control] + parameters)."""
        return self._config

    def apply_param(self, name: str, value) -> ControlConfig | None:
        """Apply control parameter ``name`` in flight; the new configuration, or None when ``name`` is
        not a control parameter or the value cannot be applied (counted, logged)."""
        if name not in {spec.name for spec in control_parameters()}:
            return None
        try:
            cfg = config_with_params(self._config, {name: value})
        except (KeyError, ValueError) as exc:
            self.counters["param_apply_errors"] += 1
            log.error("parameter %s=%r not applied: %s", name, value, exc)
            return None
        self._config = cfg
        if hasattr(self.controller, "update_config"):
            self.controller.update_config(cfg)
        else:
            self.controller = self._factory(cfg)
        return cfg

    def reset(self) -> None:
        self.controller.reset()

    def step(self, t_us: int, estimate, joints, reference, *, idle: bool) -> tuple[np.ndarray, codec.VehicleState]:
        """Motor commands (4,) 0..1 and the vehicle state for ``uam/S/vehicle/state`` at ``t_us``.

        ``estimate``: the last finite estimate (None: none yet; pose and rates are then zeros);
        ``joints``: q1, q2, dq1, dq2 of t_{k-1}; ``reference``: the model-frame ``FlightReference``;
        ``idle``: motors off and the controller reset (disarmed, no usable state, resting on the ground).
        """
        accel = (0.0,) * 6
        if idle:
            motors = np.zeros(4)
            self.controller.reset()
            self.last_output = None
        else:
            self.last_output = out = self.controller.update(t_us, estimate, joints, reference)
            raw = np.asarray(out.motor_commands, dtype=float)
            accel_arr = np.asarray(out.expected_accel, dtype=float)
            accel_list = accel_arr.tolist()
            # one finiteness check of a sum (as for the estimate), over Python floats: a fifth of numpy's
            if math.isfinite(sum(raw.tolist()) + sum(accel_list)):
                motors = np.minimum(np.maximum(raw, 0.0), 1.0)  # np.clip, at a quarter of its cost
                accel = tuple(accel_list)
            else:
                self.counters["controller_nonfinite"] += 1
                log.error("flight controller gave non-finite output at %d us: %s", t_us, raw)
                self.controller.reset()
                motors = np.clip(np.nan_to_num(raw, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
                accel = tuple(np.nan_to_num(accel_arr, nan=0.0, posinf=0.0, neginf=0.0).tolist())
        if estimate is not None:
            pose = tuple(estimate.pose.tolist())
            rates = tuple(estimate.rates.tolist())
        else:
            pose, rates = (0.0,) * 6, (0.0,) * 6
        return motors, codec.VehicleState(t_us, pose, rates, accel)


def position_target(path, reference) -> PositionTarget:
    """The raw target in force (NED) of ``path`` (a ``TargetPath``), with the velocity of the
    ``reference`` sampled from it this step, for POSITION_TARGET_LOCAL_NED."""
    tgt, yaw = path.target_ned()
    vel = tuple(frames.vec_ned_from_model(reference.vel).tolist())
    return PositionTarget(tuple(float(v) for v in tgt), vel, (math.nan,) * 3, float(yaw), math.nan)

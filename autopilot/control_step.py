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
    vel_ned (m/s): world NED, yaw_ned (rad, NED) of ``estimate`` (``ned_floats``: the same as Python
    floats; ``pose_floats``: the estimate's pose as a list of floats); joints: q1, q2 (rad), dq1, dq2
    (rad/s) of the last finite arm state (zeros before the first).
    """

    def __init__(self) -> None:
        self.time_us = 0
        self.estimate = None
        self.ok = False
        self.pose_floats = [0.0] * 6  # ``estimate.pose`` as Python floats
        self._rates_floats = [0.0] * 6
        self._ned = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)  # ``ned_floats``; None: not made yet
        self._ned_arrays = (np.zeros(3), np.zeros(3))  # pos_ned, vel_ned; None: not made yet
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
        pose = estimate.pose.tolist() if estimate is not None else None
        rates = estimate.rates.tolist() if estimate is not None else None
        # the sum of finite values is finite; one NaN or inf makes it not (one check instead of twelve)
        if pose is None or not math.isfinite(sum(pose) + sum(rates)):
            self.counters["bad_estimates"] += 1
            self.ok = False
            return
        self.estimate = estimate
        self.ok = True
        self.pose_floats = pose
        self._ned = self._ned_arrays = None  # made from ``pose`` and ``rates`` when the flight logic reads them
        self._rates_floats = rates

    @property
    def ned_floats(self) -> tuple:
        """((north, east, down) m, (v_n, v_e, v_d) m/s, yaw rad) of ``estimate`` as Python floats:
        ``frames.ned_from_model_floats`` / ``yaw_ned_from_model``, the same bits as the arrays."""
        ned = self._ned
        if ned is None:
            p, r = self.pose_floats, self._rates_floats
            ned = self._ned = (frames.ned_from_model_floats(p[0], p[1], p[2]),
                               frames.ned_from_model_floats(r[0], r[1], r[2]), frames.yaw_ned_from_model(p[5]))
        return ned

    def _arrays(self) -> tuple:
        arrays = self._ned_arrays
        if arrays is None:
            pos, vel, _yaw = self.ned_floats
            arrays = self._ned_arrays = (np.array(pos), np.array(vel))
        return arrays

    @property
    def pos_ned(self) -> np.ndarray:
        return self._arrays()[0]

    @property
    def vel_ned(self) -> np.ndarray:
        return self._arrays()[1]

    @property
    def yaw_ned(self) -> float:
        return self.ned_floats[2]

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
        self._last_out = None  # the compiled tick's output array of the last step (None: not compiled or idle)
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
        A controller with a compiled tick (``FlightController.compiled``) runs it and the check of its
        output as one call (``FlightController.commanded_tick``); any other runs ``update``.
        """
        accel = (0.0,) * 6
        if idle:
            motors = np.zeros(4)
            self.controller.reset()
            self._last_out = self.last_output = None
        elif getattr(self.controller, "compiled", False):
            out, finite = self.controller.commanded_tick(t_us, estimate.pose, estimate.rates, joints, reference)
            self._last_out, self.last_output = out, None  # last_output built from ``out`` when read
            if finite:
                motors = out[0:4]  # clamped to 0..1 in the same call
                accel = tuple(out[11:17].tolist())
            else:
                motors, accel = self._nonfinite(t_us, out[0:4], out[11:17])
        else:
            self._last_out = None
            self.last_output = out = self.controller.update(t_us, estimate, joints, reference)
            raw = np.asarray(out.motor_commands, dtype=float)
            accel_arr = np.asarray(out.expected_accel, dtype=float)
            accel_list = accel_arr.tolist()
            # one finiteness check of a sum (as for the estimate), over Python floats: a fifth of numpy's
            if math.isfinite(sum(raw.tolist()) + sum(accel_list)):
                motors = np.minimum(np.maximum(raw, 0.0), 1.0)  # np.clip, at a quarter of its cost
                accel = tuple(accel_list)
            else:
                motors, accel = self._nonfinite(t_us, raw, accel_arr)
        if estimate is not None:
            pose = tuple(estimate.pose.tolist())
            rates = tuple(estimate.rates.tolist())
        else:
            pose, rates = (0.0,) * 6, (0.0,) * 6
        return motors, codec.VehicleState(t_us, pose, rates, accel)

    def _nonfinite(self, t_us: int, raw, accel_arr) -> tuple[np.ndarray, tuple]:
        """A non-finite controller output: counted, logged, the controller reset; motors and expected
        acceleration with NaN made 0 (an infinite command 1 or 0)."""
        self.counters["controller_nonfinite"] += 1
        log.error("flight controller gave non-finite output at %d us: %s", t_us, raw)
        self.controller.reset()
        motors = np.clip(np.nan_to_num(raw, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
        return motors, tuple(np.nan_to_num(accel_arr, nan=0.0, posinf=0.0, neginf=0.0).tolist())

    @property
    def last_output(self):
        """The controller's ``FlightOutput`` of the last step (None when it was idle); after a
        compiled tick its motor commands are the clamped ones when they were finite."""
        if self._last_output is None and self._last_out is not None:
            from uam_sitl.control.cascade import FlightOutput

            out = self._last_out
            self._last_output = FlightOutput(out[0:4], float(out[4]), out[5:8], out[8:11], out[11:17],
                                             out[17:21] != 0.0)
        return self._last_output

    @last_output.setter
    def last_output(self, value) -> None:
        self._last_output = value

def position_target(path, reference) -> PositionTarget:
    """The raw target in force (NED) of ``path`` (a ``TargetPath``), with the velocity of the
    ``reference`` sampled from it this step, for POSITION_TARGET_LOCAL_NED."""
    tgt, yaw = path.target_ned_floats()
    vx, vy, vz = reference.vel.tolist()
    return PositionTarget(tgt, frames.ned_from_model_floats(vx, vy, vz), _NAN3, yaw, math.nan)


_NAN3 = (math.nan,) * 3

"""The joint controller of the arm (paper Figure 3, "manipulator controller").

The law (``config.controller`` from ``registry``: ISMC / SMC / PID with the paper's gains
``config.ismc`` / ``config.pid``, or ``config.joint_ismc`` / ``config.joint_pid`` when set; or a
plug-in's joint law) on q1, q2 gives
the commanded joint accelerations v (rad/s^2); the joint torques (N m) are the joint rows of the
internal model
    tau_j = D_jj v + D_jv a_v + (C + G)_j
with the vehicle's pose, rates and expected acceleration a_v (model frame, from
``uam/S/vehicle/state``): the coupling with the vehicle's motion is compensated. Which part of a_v is
used is ``config.joint_feedforward``: "translational" (default: x, y, z), "full" (also the attitude
accelerations), "none". The default leaves out the attitude acceleration: it is the attitude loop's
high-bandwidth command, one step old when the arm controller gets it, and fed through D_q1theta
(as large as the arm's own inertia) it closes a fast loop between the two computed-torque
controllers that made even a hover oscillate in the tests; the pose and rates (C + G) stay in. Without a vehicle
state the vehicle is taken as level and at rest (no coupling feed-forward) and the joints are held
on their setpoint. Torques are clipped to ``limits.max_joint_torque``; a clipped joint stops
integrating in that direction (anti-windup).
"""

from __future__ import annotations

import numpy as np

from uam_sitl.control import kernels, registry
from uam_sitl.control.config import ControlConfig
from uam_sitl.control.laws import _Law
from uam_sitl.contracts.linalg import matvec
from uam_sitl.model.dynamics import RobotModel

_FEEDFORWARD = {"none": 0, "translational": 1, "full": 2}  # kernels.joint_kernel's ``ff``


class JointController:
    """Arm state (+ vehicle state) + arm setpoint -> joint torques (see module docstring).

    ``model``: the controller's internal ``RobotModel``. ``step_us``: tick assumed on the first call.
    """

    def __init__(self, config: ControlConfig, model, step_us: int = 10_000):
        self.config = config
        self.model = model
        self.step_us = int(step_us)
        self.law = registry.make_law(config, "joint", 2, config.limits.integral_limit_joint)
        self._last_t = None
        self._zeros6 = (0.0,) * 6  # the vehicle state's pose, rates and accel without one
        self._arm = np.empty(4)
        self._sp = np.empty(6)
        self._out = np.empty(2)
        self._kernel_config()

    def _kernel_config(self) -> None:
        """The compiled tick's constants of ``config``: feed-forward kind, torque limit (N m)."""
        self._ff = _FEEDFORWARD[self.config.joint_feedforward]
        self._tmax = self.config.limits.max_joint_torque

    def reset(self) -> None:
        self.law.reset()
        self._last_t = None

    def update_config(self, config: ControlConfig) -> None:
        """New gains / limits in flight (integrals kept; a new controller kind starts from zero)."""
        if config.controller != self.config.controller:
            self.law = registry.make_law(config, "joint", 2, config.limits.integral_limit_joint)
        else:
            registry.retune(self.law, config, "joint")
            self.law.integral_limit = config.limits.integral_limit_joint
        self.config = config
        self._kernel_config()

    def _dt(self, t_us: int) -> float:
        if self._last_t is None or t_us <= self._last_t:
            dt = self.step_us * 1e-6
        else:
            dt = (t_us - self._last_t) * 1e-6
        self._last_t = t_us
        return dt

    def update(self, t_us: int, arm_state, vehicle_state, arm_setpoint) -> tuple[float, float]:
        """Joint torques (N m) at sim time ``t_us``.

        arm_state: ``codec.ArmState`` (q1, q2, dq1, dq2); vehicle_state: ``codec.VehicleState`` or None;
        arm_setpoint: ``codec.ArmSetpoint`` (targets and their feed-forward rate / acceleration).
        A built-in law runs as one compiled call (``kernels.joint_kernel``), a plug-in law
        ``update_python`` (the same arithmetic in Python).
        """
        law = self.law
        if not self.compiled:
            return self.update_python(t_us, arm_state, vehicle_state, arm_setpoint)
        dt = self._dt(t_us)
        arm, sp, z = self._arm, self._sp, self._zeros6
        arm[0], arm[1], arm[2], arm[3] = arm_state.q1, arm_state.q2, arm_state.dq1, arm_state.dq2
        s = arm_setpoint
        sp[0], sp[1], sp[2], sp[3], sp[4], sp[5] = s.q1, s.q2, s.dq1, s.dq2, s.ddq1, s.ddq2
        if vehicle_state is None:
            has, pose, rates, accel = False, z, z, z
        else:
            # the payload's tuples as they are (a third of converting them to arrays); anything else
            # (arrays, lists) as tuples of floats
            has = True
            pose, rates, accel = vehicle_state.pose, vehicle_state.rates, vehicle_state.accel
            if not (type(pose) is tuple and type(rates) is tuple and type(accel) is tuple):
                pose, rates, accel = (tuple(map(float, v)) for v in (pose, rates, accel))
        out = self._out
        kernels.joint_kernel(self.model.id, self.model.p, law.KIND, law._g, law.integral, law._last_v,
                             law.last_clipped, law.last_s, law.integral_limit, dt, has, self._ff, pose, rates,
                             accel, arm, sp, self._tmax, out)
        tau1, tau2 = out.tolist()
        return tau1, tau2

    @property
    def compiled(self) -> bool:
        """The tick is one compiled call (a built-in law on a ``RobotModel``): ``kernel_state`` holds."""
        return isinstance(self.law, _Law) and isinstance(self.model, RobotModel)

    def kernel_state(self) -> tuple:
        """``kernels.joint_kernel``'s arguments that are not the tick's (``compiled`` only): model id
        and vector, the law's kind, gains, state arrays (updated in place by a tick) and integral
        limit, then the feed-forward kind and the torque limit (N m). A reset or a new law replaces
        the state arrays: take them again after one."""
        law = self.law
        return (self.model.id, self.model.p, law.KIND, law._g, law.integral, law._last_v, law.last_clipped,
                law.last_s, law.integral_limit, self._ff, self._tmax)

    @property
    def last_tick_us(self) -> int | None:
        """Sim time (us) of the last tick, None before the first one (after a reset)."""
        return self._last_t

    def took_ticks(self, last_tick_us: int) -> None:
        """Ticks were made on ``kernel_state()``'s arrays elsewhere (a compiled loop), the last one
        at ``last_tick_us``: the controller goes on from there as if it had made them."""
        self._last_t = int(last_tick_us)

    def update_python(self, t_us: int, arm_state, vehicle_state, arm_setpoint) -> tuple[float, float]:
        """``update`` in plain Python and numpy, for any ``ControlLaw`` (the reference of the compiled tick)."""
        dt = self._dt(t_us)
        q = np.zeros(8)
        dq = np.zeros(8)
        a_v = np.zeros(6)
        if vehicle_state is not None:
            q[0:6] = vehicle_state.pose
            dq[0:6] = vehicle_state.rates
            if self.config.joint_feedforward == "full":
                a_v[:] = vehicle_state.accel
            elif self.config.joint_feedforward == "translational":
                a_v[0:3] = vehicle_state.accel[0:3]
        q[6], q[7], dq[6], dq[7] = arm_state.q1, arm_state.q2, arm_state.dq1, arm_state.dq2
        sp = arm_setpoint
        e = np.array([sp.q1 - q[6], sp.q2 - q[7]])
        de = np.array([sp.dq1 - dq[6], sp.dq2 - dq[7]])
        D, h = self.model.mass_matrix_and_bias(q, dq)
        # the commanded acceleration's room within the torque limit decides the clipping
        rest = matvec(D[6:8, 0:6], a_v) + h[6:8]
        v = self.law.accel(e, de, np.array([sp.ddq1, sp.ddq2]), dt)
        tau = matvec(D[6:8, 6:8], v) + rest
        tmax = self.config.limits.max_joint_torque
        clipped = np.abs(tau) > tmax
        if clipped.any():
            tau = np.clip(tau, -tmax, tmax)
            self.law.last_clipped = clipped
        return float(tau[0]), float(tau[1])

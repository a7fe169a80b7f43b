"""The flight cascade of the paper's Figure 3 for the underactuated quad-X, plus the fully actuated
controller of the paper's numerical experiment.

``FlightController`` (one tick per plant step, commands held between ticks), model frame throughout
(world NWU z-up, body FLU, ZYX Euler; generalised coordinates q = [x, y, z, phi, theta, psi, q1, q2]):

1. position loop: the law (``config.controller`` from ``registry``: ISMC / SMC / PID with
   ``config.ismc`` / ``config.pid``, or a plug-in's position law) on x, y, z gives the
   commanded world acceleration a (m/s^2, clipped to the limits); with the internal model's D, C + G
   the world force the rotors must produce is
       F = D_pp a + D_pj ddq_j + (C + G)_p
   (ddq_j: the joints' expected acceleration, the shaped reference's, as coupling feed-forward; the
   attitude acceleration is left out here: it is not known yet, and last tick's made the loop ring);
2. thrust and attitude target: body z must point along F, so with the yaw reference psi_d
   theta_d = atan2(F'_x, F'_z), phi_d = atan2(-F'_y, |(F'_x, F'_z)|), F' = Rz(-psi_d) F, the tilt
   clipped to ``limits.max_tilt_rad``; the total thrust is T = F . b3 (b3: the current body z axis);
3. attitude loop: the law with ``config.att_ismc`` / ``config.att_pid`` on [phi, theta, psi], with
   the target's rate (finite difference) as feed-forward, gives alpha (rad/s^2); the Euler-coordinate
   torques u_E = M_att alpha + D_ap a + D_aj ddq_j + (C + G)_a become body moments tau = W^-T u_E
   (omega_body = W Euler rates). M_att = D_aa - D_aj D_jj^-1 D_ja (Schur complement) when the joint
   controller does not cancel alpha (``joint_feedforward`` != "full"): the joints then swing with
   the body, and the attitude loop accounts for their inertia;
4. allocation (``allocation.Allocator``): [T, tau] -> 4 motor commands, priorities roll/pitch > thrust
   > yaw; with ``motor_lag_compensation`` within the rotor thrusts reachable in one step, commanding
   the speeds that reach them (the controller's own model of its rotor speeds, reset = motors at
   rest). Where the allocation or the tilt limit cut a demand, the integrals of the loops that asked
   for it stop integrating in that direction (anti-windup).

``FullyActuatedController``: the paper's numerical experiment: the law on all eight coordinates and
u = D v + C + G applied directly as generalised forces (N, N m).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from uam_sitl.contracts import frames

from uam_sitl.control import kernels
from uam_sitl.control.allocation import Allocator
from uam_sitl.control.config import ControlConfig
from uam_sitl.control import registry
from uam_sitl.control.reference import FlightReference
from uam_sitl.contracts.linalg import matmul, matvec
from uam_sitl.control.laws import _Law
from uam_sitl.model.dynamics import RobotModel


class FlightOutput(NamedTuple):
    """One tick of the flight controller (a NamedTuple: one is built every tick, at a third of a
    frozen dataclass's cost).

    motor_commands: (4,) 0..1, PX4 order. thrust: N along body z (allocated). moments: (3,) N m body
    FLU (allocated). attitude_target: [phi_d, theta_d, psi_d] rad. expected_accel: (6,) the
    accelerations the controller expects of [x, y, z, phi, theta, psi] (m/s^2, rad/s^2), the arm
    controller's coupling feed-forward. saturated: (4,) bool, allocation cut [T, tau_x, tau_y, tau_z].
    """

    motor_commands: np.ndarray
    thrust: float
    moments: np.ndarray
    attitude_target: np.ndarray
    expected_accel: np.ndarray
    saturated: np.ndarray


def attitude_from_force(F, yaw: float, max_tilt: float) -> tuple[float, float, bool]:
    """(phi_d, theta_d, clipped): the roll/pitch that point body z along world force F (N, NWU) at yaw
    ``yaw`` (rad), the tilt (angle of body z from the vertical) limited to ``max_tilt`` rad (pure)."""
    c, s = math.cos(yaw), math.sin(yaw)
    fx = c * F[0] + s * F[1]
    fy = -s * F[0] + c * F[1]
    fz = max(float(F[2]), 1e-6)  # never command the vehicle upside down
    horiz = math.hypot(fx, fy)
    clipped = False
    lim = math.tan(max_tilt) * fz
    if horiz > lim:
        fx, fy = fx * lim / horiz, fy * lim / horiz
        clipped = True
    theta = math.atan2(fx, fz)
    phi = math.atan2(-fy, math.hypot(fx, fz))
    return phi, theta, clipped


def body_moments_from_euler_torques(u_E, cf: float, sf: float, ct: float, st: float) -> np.ndarray:
    """tau_body (N m, FLU) with u_E = W^T tau_body, W = [[1, 0, -st], [0, cf, sf ct], [0, -sf, cf ct]]
    (cos/sin of phi and theta given; closed form of W^-T, pure)."""
    u0, u1, u2 = float(u_E[0]), float(u_E[1]), float(u_E[2])
    # W^T = [[1, 0, 0], [0, cf, -sf], [-st, sf ct, cf ct]]: rows 1-2 give tau_y, tau_z from tau_x = u0
    t0 = u0
    r = (u2 + st * t0) / ct  # = sf tau_y + cf tau_z
    t1 = cf * u1 + sf * r
    t2 = -sf * u1 + cf * r
    return np.array([t0, t1, t2])


class FlightController:
    """Position -> thrust + attitude -> moments -> motor commands (module docstring).

    ``model``: a ``uam_sitl.model.dynamics.RobotModel`` (the controller's internal model).
    ``step_us``: the tick used for the integrals on the first call (later: the time between calls).
    """

    def __init__(self, config: ControlConfig, model, step_us: int = 10_000):
        self.model = model
        self.step_us = int(step_us)
        self.allocator = Allocator.from_rotors(config.rotors)
        self.config = config
        self._build_laws()
        self.reset()

    def _build_laws(self) -> None:
        c = self.config
        self._accel_limit = np.array([c.limits.max_accel_xy, c.limits.max_accel_xy, c.limits.max_accel_z])
        self.pos_law = registry.make_law(c, "position", 3, c.limits.integral_limit_pos)
        self.att_law = registry.make_law(c, "attitude", 3, c.limits.integral_limit_att)
        self._compiled_cfg()

    def _compiled_cfg(self) -> None:
        """The compiled tick's configuration vector, or None when a law or the model is not one the
        kernel knows (a plug-in law stays on the Python path, ``update_python``)."""
        c = self.config
        ok = (isinstance(self.pos_law, _Law) and isinstance(self.att_law, _Law)
              and isinstance(self.model, RobotModel))
        self._kcfg = None if not ok else np.array([
            c.limits.max_tilt_rad, float(c.attitude_feedforward), float(c.motor_lag_compensation),
            0.0 if c.joint_feedforward == "full" else 1.0, c.rotors.kf, c.rotors.tau_motor,
            c.rotors.omega_max, self.allocator.f_max])
        self._zeros2 = np.zeros(2)

    @property
    def compiled(self) -> bool:
        """The tick runs compiled (built-in laws and model): :meth:`tick` is there."""
        return self._kcfg is not None

    def reset(self) -> None:
        """Zero the integrals and the memory of the last tick."""
        self.pos_law.reset()
        self.att_law.reset()
        self._last_t = None
        self._alpha = np.zeros(3)
        # the memory between ticks, one array (layout: ``kernels.FLIGHT_MEM``): tilt clipped, the last
        # attitude target and its rate, the rotor-speed model of the lag compensation, saturations
        self._mem = np.zeros(kernels.FLIGHT_MEM)

    def update_config(self, config: ControlConfig) -> None:
        """New gains / limits in flight, keeping the integrals; a new controller kind starts its own
        integrals at zero. The internal model is kept (it is chosen at start)."""
        old = self.config
        self.config = config
        if config.controller != old.controller:
            self._build_laws()
        else:
            registry.retune(self.pos_law, config, "position")
            registry.retune(self.att_law, config, "attitude")
            self.pos_law.integral_limit = config.limits.integral_limit_pos
            self._accel_limit = np.array([config.limits.max_accel_xy, config.limits.max_accel_xy,
                                          config.limits.max_accel_z])
            self.att_law.integral_limit = config.limits.integral_limit_att
        if config.rotors != old.rotors:
            self.allocator = Allocator.from_rotors(config.rotors)
        self._compiled_cfg()

    def _dt(self, t_us: int) -> float:
        if self._last_t is None or t_us <= self._last_t:
            dt = self.step_us * 1e-6
        else:
            dt = (t_us - self._last_t) * 1e-6
        self._last_t = t_us
        return dt

    def update(self, t_us: int, estimate, joints, ref: FlightReference) -> FlightOutput:
        """One tick at sim time ``t_us``.

        estimate: ``uam_sitl.control.estimator.Estimate`` (pose [x, y, z, phi, theta, psi], rates: their
        time derivatives; model frame). joints: [q1, q2, dq1, dq2] (rad, rad/s), e.g. from the last
        ``uam/S/arm/state``; their accelerations are taken as ``ref.joint_acc``. ref: the shaped
        reference (model frame).

        Built-in laws run as one compiled call (``kernels.flight_kernel``); a plug-in law runs
        ``update_python``, the same arithmetic step by step in Python.
        """
        if self._kcfg is None:
            return self.update_python(t_us, estimate, joints, ref)
        out = self.tick(t_us, estimate.pose, estimate.rates, joints, ref)
        return FlightOutput(out[0:4], float(out[4]), out[5:8], out[8:11], out[11:17], out[17:21] != 0.0)

    def tick(self, t_us: int, pose, rates, joints, ref: FlightReference) -> np.ndarray:
        """``update``'s compiled tick (``compiled`` only) on the estimate's pose and rates (6,): its
        output as ``kernels.flight_kernel`` packs it (``kernels.FLIGHT_OUT``), a new array."""
        out = kernels.flight_kernel(*self._kernel_args(t_us, pose, rates, joints, ref))
        self._alpha = out[14:17]
        return out

    def commanded_tick(self, t_us: int, pose, rates, joints, ref: FlightReference) -> tuple:
        """``tick`` and the autopilot's check of its output in one compiled call
        (``kernels.commanded_flight_kernel``): (output, finite), the motor commands in it clamped
        to 0..1 when finite."""
        out, finite = kernels.commanded_flight_kernel(*self._kernel_args(t_us, pose, rates, joints, ref))
        self._alpha = out[14:17]
        return out, finite

    def exact_commanded_tick(self, t_us: int, q, dq, joints, ref: FlightReference) -> tuple:
        """``commanded_tick`` on the estimate of the exact ODOMETRY of the plant's q, dq (8,), made
        and tested in the same compiled call (``kernels.exact_commanded_flight_kernel``): (output
        with the estimate's pose and rates after it, ``kernels.EXACT_OUT``; estimate finite; finite).
        A non-finite estimate leaves the cascade as it was (the caller resets it, as an idle step does)."""
        out, ok, finite = kernels.exact_commanded_flight_kernel(*self._kernel_args(t_us, q, dq, joints, ref))
        if ok:
            self._alpha = out[14:17]
        return out, ok, finite

    def _kernel_args(self, t_us: int, pose, rates, joints, ref: FlightReference) -> tuple:
        """The arguments of ``kernels.flight_kernel`` for the tick at ``t_us`` (advances ``_dt``)."""
        dt = self._dt(t_us)
        return (*self.kernel_state(), dt, pose, rates, np.asarray(joints, dtype=np.float64), ref.pos, ref.vel,
                ref.acc, float(ref.yaw), float(ref.yaw_rate), float(ref.yaw_acc),
                self._zeros2 if ref.joint_acc is None else ref.joint_acc)

    def kernel_state(self) -> tuple:
        """The first 21 arguments of ``kernels.flight_kernel`` (``compiled`` only): the internal
        model, both laws' kinds, gains, state arrays (updated in place by a tick) and limits, the
        cascade's memory and constants, the allocation matrices. A reset replaces the state arrays:
        take them again after one."""
        pl, al = self.pos_law, self.att_law
        return (self.model.id, self.model.p, pl.KIND, pl._g, pl.integral, pl._last_v, pl.last_clipped, pl.last_s,
                pl.integral_limit, self._accel_limit, al.KIND, al._g, al.integral, al._last_v, al.last_clipped,
                al.last_s, al.integral_limit, self._mem, self._kcfg, self.allocator.B, self.allocator.A)

    @property
    def last_tick_us(self) -> int | None:
        """Sim time (us) of the last tick, None before the first one (after a reset)."""
        return self._last_t

    def took_ticks(self, last_tick_us: int, alpha) -> None:
        """Ticks were made on ``kernel_state()``'s arrays elsewhere (a compiled loop), the last one
        at ``last_tick_us`` with the attitude acceleration ``alpha`` (3,): the controller goes on
        from there as if it had made them."""
        self._last_t = int(last_tick_us)
        self._alpha = alpha

    def update_python(self, t_us: int, estimate, joints, ref: FlightReference) -> FlightOutput:
        """``update`` in plain Python and numpy, for any ``ControlLaw`` (the reference of the compiled tick)."""
        dt = self._dt(t_us)
        mem = self._mem
        lim = self.config.limits
        q = np.empty(8)
        dq = np.empty(8)
        q[0:6] = estimate.pose
        dq[0:6] = estimate.rates
        q[6], q[7], dq[6], dq[7] = joints[0], joints[1], joints[2], joints[3]
        D, h = self.model.mass_matrix_and_bias(q, dq)
        ddq_j = np.zeros(2) if ref.joint_acc is None else np.asarray(ref.joint_acc, dtype=float)
        M = D[0:6, 0:6]
        hv = h[0:6] + matvec(D[0:6, 6:8], ddq_j)  # the joints assumed to follow their reference
        if self.config.joint_feedforward == "full":
            M_att = M[3:6, 3:6]
        else:
            # the joint controller does not compensate the attitude acceleration alpha, so the joints
            # also accelerate by -D_jj^-1 D_ja alpha: the attitude sees the Schur complement inertia
            a11, a12, a22 = D[6, 6], D[6, 7], D[7, 7]
            inv = np.array([[a22, -a12], [-a12, a11]]) / (a11 * a22 - a12 * a12)
            M_att = M[3:6, 3:6] - matmul(D[3:6, 6:8], matmul(inv, D[6:8, 3:6]))

        # 1. position loop -> world force
        tilt_clipped = bool(mem[0])
        freeze_p = np.array([tilt_clipped, tilt_clipped, bool(mem[11])])
        a = self.pos_law.accel(ref.pos - q[0:3], ref.vel - dq[0:3], ref.acc, dt,
                               limit=self._accel_limit, freeze=freeze_p)
        F = matvec(M[0:3, 0:3], a) + hv[0:3]

        # 2. attitude target and thrust
        phi_d, theta_d, clipped = attitude_from_force(F, ref.yaw, lim.max_tilt_rad)
        mem[0] = float(clipped)
        cf, sf = math.cos(q[3]), math.sin(q[3])
        ct, st = math.cos(q[4]), math.sin(q[4])
        cp, sp = math.cos(q[5]), math.sin(q[5])
        b3 = (cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf)  # body z in the world
        thrust = float(F[0] * b3[0] + F[1] * b3[1] + F[2] * b3[2])

        # 3. attitude loop -> body moments; the target's rate and acceleration by finite differences
        att_d = np.array([phi_d, theta_d])
        if mem[1] == 0.0 or not self.config.attitude_feedforward:
            rate_d = np.zeros(2)
        else:
            rate_d = (att_d - mem[2:4]) / dt
        acc_d = (rate_d - mem[4:6]) / dt if self.config.attitude_feedforward > 1 else np.zeros(2)
        mem[1] = 1.0
        mem[2:4] = att_d
        mem[4:6] = rate_d
        e_att = np.array([phi_d - q[3], theta_d - q[4], frames.wrap_pi(ref.yaw - q[5])])
        de_att = np.array([rate_d[0] - dq[3], rate_d[1] - dq[4], ref.yaw_rate - dq[5]])
        freeze_a = mem[12:15] != 0.0
        alpha = self.att_law.accel(e_att, de_att, np.array([acc_d[0], acc_d[1], ref.yaw_acc]), dt, freeze=freeze_a)
        u_E = matvec(M_att, alpha) + matvec(M[3:6, 0:3], a) + hv[3:6]
        tau = body_moments_from_euler_torques(u_E, cf, sf, ct, st)

        # 4. allocation
        if self.config.motor_lag_compensation:
            alloc = self._allocate_lag_compensated(thrust, tau, dt)
        else:
            alloc = self.allocator.allocate(thrust, tau)
        mem[11:15] = alloc.saturated
        self._alpha = alpha
        return FlightOutput(alloc.commands, float(alloc.wrench[0]), alloc.wrench[1:4].copy(),
                            np.array([phi_d, theta_d, ref.yaw]), np.concatenate([a, alpha]), alloc.saturated)


    def _allocate_lag_compensated(self, thrust: float, tau, dt: float):
        """Allocation that inverts the first-order motor lag over one step.

        The controller keeps its own model of the rotor speeds (w_hat, rad/s, from its own commands).
        Held over dt, a command c gives the speed c w_max + (w_hat - c w_max) a at the end of the step,
        a = exp(-dt / tau_motor): the thrusts reachable in one step are bounded by c = 0 and c = 1,
        the allocation respects those bounds (same priorities), and the command is the one that
        reaches the allocated thrust at the end of the step.
        """
        rc = self.config.rotors
        a = math.exp(-dt / rc.tau_motor)
        mem = self._mem
        if mem[6] == 0.0:  # first tick after reset: the motors are at rest (disarmed)
            mem[6] = 1.0
            mem[7:11] = 0.0
        omega = mem[7:11].copy()
        w_lo = a * omega
        w_hi = w_lo + (1.0 - a) * rc.omega_max

        def command(f):
            w = np.sqrt(np.maximum(f, 0.0) / rc.kf)
            return (w - a * omega) / ((1.0 - a) * rc.omega_max)

        alloc = self.allocator.allocate(thrust, tau, rc.kf * w_lo * w_lo, rc.kf * w_hi * w_hi, command)
        w_cmd = alloc.commands * rc.omega_max
        mem[7:11] = w_cmd + (omega - w_cmd) * a
        return alloc


class FullyActuatedController:
    """The paper's numerical experiment: the law on all 8 coordinates, u = D(q) v + C + G (N, N m).

    References are arrays of 8 (model frame, rad for angles); no limits besides the integral clamp.
    """

    def __init__(self, config: ControlConfig, model, step_us: int = 1_000):
        self.config = config
        self.model = model
        self.step_us = int(step_us)
        self.law = registry.make_law(config, "full", 8, np.inf)
        self._last_t = None

    def reset(self) -> None:
        self.law.reset()
        self._last_t = None

    def update(self, t_us: int, q, dq, q_ref, dq_ref, ddq_ref) -> np.ndarray:
        """Generalised forces (8,) at sim time ``t_us`` for state (q, dq) and the reference."""
        if self._last_t is None or t_us <= self._last_t:
            dt = self.step_us * 1e-6
        else:
            dt = (t_us - self._last_t) * 1e-6
        self._last_t = t_us
        q = np.asarray(q, dtype=float)
        e = np.asarray(q_ref, dtype=float) - q
        e[5] = frames.wrap_pi(e[5])
        v = self.law.accel(e, np.asarray(dq_ref, dtype=float) - dq, ddq_ref, dt)
        D, h = self.model.mass_matrix_and_bias(q, np.asarray(dq, dtype=float))
        return matvec(D, v) + h

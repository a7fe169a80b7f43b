"""The in-process loop's ordinary steps as one compiled call: plant, flight and joint control together.

``uam_sitl.paper.inprocess`` steps the quad with a Python backend around compiled kernels: the
kernels are about half of a step, the rest is the Python between them. Most steps of a flight are
ordinary: the targets do not switch, the vehicle neither lifts off nor touches down, no command is
cleaned, no estimate or output is bad. :func:`run_steps` makes a run of such steps in one numba call,
with the same kernels, the same arithmetic in the same order and the same records; at the first step
that is not ordinary it puts that step's changes back and returns, and the Python backend makes that
step as before, with every rule and counter it has. So a flight is the same bit for bit with or
without this module (``tests/unit/test_compiled_loop.py`` compares the two, record by record and
counter by counter).

:class:`CompiledSteps` is the seam: ``plant_loop.run``'s ``fast_forward`` hook. It takes the state of
the plant, the autopilot's part (``inprocess.InlineAutopilot``) and the arm side
(``inprocess.LockstepArmSide``) before a run of steps and gives each its state back after it. A step
is ordinary when, at t_k (module docstring of ``inprocess``, steps 1-4):

* the plant's arm state needs no bounding and the pending arm setpoint (the one published at
  t_{k-1}) is applied as it is (no NaN, inside the joint range); the vehicle state of t_{k-1} is
  young enough for the joint controller;
* the estimate is finite (with sensor noise, ``inprocess.NoisyEstimates``: the state also needs no
  bounding before its ODOMETRY is made) and the flight controller's output is finite;
* the plant cleans no command, does not lift off, touch down or diverge, and is not crashed.

Target switches are Python's too: a run ends before the step at which the next target is due.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from arm_controller.targets import JointTargets
from autopilot.arm_link import SETPOINT_REFRESH_US
from uam_sitl.contracts import codec
from uam_sitl.control import kernels
from uam_sitl.control.estimator import Estimate, estimate_kernel
from uam_sitl.control.shaping import _compiled_sample_kernel
from uam_sitl.plant.plant import N_PACKED, _step_commanded, step_disturbance
from uam_sitl.plant.sensors import (ANGLE_LIMIT_RAD, ODOMETRY_NOISE_DRAWS, RATE_LIMIT, STATE_LIMITS, TORQUE_LIMIT_NM,
                                    noisy_odometry_kernel, odometry_kernel, odometry_noise_stds)

_sample_kernel = _compiled_sample_kernel()

# with sensor noise, the steps of one call: their draws are made before it and those of the steps
# not made are drawn again after it (an event ends a call early: lift-offs and touchdowns can come
# every few steps while a noisy vehicle settles on the ground)
NOISY_STEPS_PER_CALL = 250

# why run_steps returned
DONE = 0  # the steps asked for are made
EVENT = 1  # the next step is not ordinary: the caller makes it
DIVERGED = 2  # the last step made ended in a runaway state (runaway)

# int64 times[] of run_steps, sim time us (-1: none)
# (the flight and joint controllers' last ticks, the last arm setpoint published, the one pending, the
# vehicle state of t_{k-1}, the last arm state the arm side answered)
T_FLIGHT_TICK, T_JOINT_TICK, T_PUBLISHED, T_PENDING, T_VEHICLE_STATE, T_ANSWERED = range(6)


@njit(cache=True)
def _sample(coef, start_us, T, target, idle_from_us, t_us):
    """``Shaper.sample`` of the shaper's arrays: (3, n) [position, velocity, acceleration]."""
    if t_us >= idle_from_us:
        pva = np.zeros((3, target.shape[0]))
        pva[0, :] = target
        return pva
    return _sample_kernel(coef, start_us, T, target, t_us)


@njit(cache=True)
def runaway(q):
    """Non-finite model-frame q (8,), 50 m away, or roll / pitch beyond 1.5 rad: the run has diverged
    (``inprocess._diverged``, and the compiled steps' test after each step)."""
    if not math.isfinite(q[0] + q[1] + q[2] + q[3] + q[4] + q[5] + q[6] + q[7]):
        return True
    return abs(q[0]) > 50.0 or abs(q[1]) > 50.0 or abs(q[2]) > 50.0 or abs(q[3]) > 1.5 or abs(q[4]) > 1.5


@njit(cache=True)
def _dt(t_us, last_us, step_us):
    """The controllers' ``_dt``: s since the last tick, or one step without one (or a clock back)."""
    if last_us < 0 or t_us <= last_us:
        return step_us * 1e-6
    return (t_us - last_us) * 1e-6


@njit(cache=True)
def _copy_into(dst, src):
    for i in range(src.shape[0]):
        dst[i] = src[i]


@njit(cache=True)
def _keep(arrays, buf, save):
    """The state arrays a step updates in place, one after the other, into ``buf`` (``save``) or
    back from it (one dtype per call: the float arrays, then the flags)."""
    k = 0
    for a in arrays:
        for i in range(a.shape[0]):
            if save:
                buf[k] = a[i]
            else:
                a[i] = buf[k]
            k += 1


@njit(cache=True)
def _in(v, lim):
    return -lim <= v <= lim  # NaN fails


@njit(cache=True)
def run_steps(n_max, t_us, step_us, t0_us,
              x, on_ground, motor, tau, dist, plant_out, airborne_us, pk,
              fc, ctrl_step_us, jc, joint_step_us, joint_range, max_vs_age_us,
              veh, jts, arm_prev, times, targets, published, pending, vs,
              rec_t, rec_shaped, rec_raw, rec_q, rec_motor, rec_torque, rec_att, rec_i, raw, joints_used, alpha,
              noisy, z, stds, ddq, state_limits):
    """Up to ``n_max`` ordinary steps from sim time ``t_us`` (module docstring): (steps made, DONE |
    EVENT | DIVERGED, arm setpoints published).

    Plant (``Plant.loop_state``): x (20,), on_ground, the last clean motor commands (4,) and joint
    torques (2,), the disturbance held (8,), all updated; plant_out (N_PACKED + 4,): the last step's
    ``_step_commanded`` result; airborne_us: first lift-off (-1: none); pk: ``KernelInputs``.
    Flight: fc ``FlightController.kernel_state()``, its step (us). Joints: jc
    ``JointController.kernel_state()``, its step (us); joint_range [q1_min, q1_max, q2_min, q2_max]
    (rad) and the oldest vehicle state it takes (us) (``ArmConfig``). veh, jts: the vehicle's and the
    joints' shaper (coefficients, starts, durations, targets, idle-from time). The handed-over
    inputs, updated: arm_prev [q1, q2, dq1, dq2, tau1, tau2] of the arm state of t_{k-1}; times
    (``T_*``); targets (6,) the arm controller's joint targets; published, pending (6,): the arm
    setpoint published last, and the one not yet applied; vs (18,): the vehicle state of t_{k-1}
    (pose, rates, accel). Records (``inprocess._Recorder``'s arrays) from row ``rec_i``, the raw
    targets ``raw`` (6,) in every row. Out: joints_used (4,), alpha (3,): the last tick's joints
    and attitude acceleration. The estimate: exact (``noisy`` False: ``InlineAutopilot.step_state``)
    or ``inprocess.NoisyEstimates``' (``InlineAutopilot.step``): ``ODOMETRY_NOISE_DRAWS`` of the
    standard normals ``z`` per step, ``stds`` (``sensors.odometry_noise_stds``), the state's ddq
    (8,; updated) and ``sensors.STATE_LIMITS`` for the bounds ``sensors.bounded_state`` checks.
    """
    a_lim, r_lim, m_lim = ANGLE_LIMIT_RAD, RATE_LIMIT, TORQUE_LIMIT_NM
    floats = (fc[4], fc[5], fc[7], fc[12], fc[13], fc[15], fc[17], jc[4], jc[5], jc[7])
    bools = (fc[6], fc[14], jc[6])
    f_buf = np.empty(sum([a.shape[0] for a in floats]))
    b_buf = np.empty(sum([a.shape[0] for a in bools]), dtype=np.bool_)
    joints = np.empty(4)
    arm = np.empty(4)
    sp = np.empty(6)
    tau_cmd = np.empty(2)
    n_pub = 0
    n = 0
    t = t_us
    while n < n_max:
        # 1. the plant's arm state of t_k, as it is (no bounding), and the arm side's inputs
        q1, q2, dq1, dq2, tau1, tau2 = x[6], x[7], x[14], x[15], tau[0], tau[1]
        if not (_in(q1, a_lim) and _in(q2, a_lim) and _in(dq1, r_lim) and _in(dq2, r_lim)
                and _in(tau1, m_lim) and _in(tau2, m_lim)):
            return n, EVENT, n_pub
        vs_t, answered = times[T_VEHICLE_STATE], times[T_ANSWERED]
        if answered < 0 or t <= answered or vs_t < 0 or vs_t >= t or t - vs_t > max_vs_age_us or vs_t < answered:
            return n, EVENT, n_pub
        new_targets = targets.copy()
        pend_t = times[T_PENDING]
        if pend_t >= 0:
            if pend_t >= t:
                return n, EVENT, n_pub
            for j in range(2):  # arm_controller.targets.apply_setpoint, the case without NaN or clamping
                qj = pending[j]
                if not (joint_range[2 * j] <= qj <= joint_range[2 * j + 1]):
                    return n, EVENT, n_pub
                new_targets[j] = qj
                new_targets[2 + j] = pending[2 + j]
                new_targets[4 + j] = pending[4 + j]
        _keep(floats, f_buf, True)  # both flight laws', the cascade's memory, the joint law's
        _keep(bools, b_buf, True)

        # 2. the autopilot: references, then the tick on the exact estimate and the joints of t_{k-1}
        for i in range(4):
            joints[i] = arm_prev[i]
        pva = _sample(veh[0], veh[1], veh[2], veh[3], veh[4], t)
        jva = _sample(jts[0], jts[1], jts[2], jts[3], jts[4], t)
        ref_pos = pva[0, 0:3].copy()
        ref_vel = pva[1, 0:3].copy()
        ref_acc = pva[2, 0:3].copy()
        ref_jacc = jva[2].copy()
        dt = _dt(t, times[T_FLIGHT_TICK], ctrl_step_us)
        # the estimate as ``InlineAutopilot`` makes it: of the state's ODOMETRY, exact
        # (``estimator.exact_estimate_kernel``) or with this step's draws of ``NoisyEstimates``
        # (bounding the state first would change nothing), then its test and the tick
        odo = odometry_kernel(x[0:8], x[8:16])
        if noisy:
            for j in range(26):
                v = x[j] if j < 16 else (ddq[j - 16] if j < 24 else tau[j - 24])
                if not (-state_limits[j] <= v <= state_limits[j]):
                    return n, EVENT, n_pub
            odo = noisy_odometry_kernel(odo.astype(np.float64),
                                        z[ODOMETRY_NOISE_DRAWS * n:ODOMETRY_NOISE_DRAWS * (n + 1)], stds)
        pose, rates = estimate_kernel(odo)
        s_pose = 0.0
        s_rates = 0.0
        for j in range(6):
            s_pose += pose[j]
            s_rates += rates[j]
        if not math.isfinite(s_pose + s_rates):
            return n, EVENT, n_pub
        out, finite = kernels.commanded_flight_kernel(
            fc[0], fc[1], fc[2], fc[3], fc[4], fc[5], fc[6], fc[7], fc[8], fc[9], fc[10], fc[11], fc[12], fc[13],
            fc[14], fc[15], fc[16], fc[17], fc[18], fc[19], fc[20], dt, pose, rates, joints, ref_pos, ref_vel,
            ref_acc, pva[0, 3], pva[1, 3], pva[2, 3], ref_jacc)
        if not finite:
            _keep(floats, f_buf, False)
            _keep(bools, b_buf, False)
            return n, EVENT, n_pub

        # 3. the arm side answers the arm state of t_k with the vehicle state of t_{k-1}
        arm[0], arm[1], arm[2], arm[3] = q1, q2, dq1, dq2
        for i in range(6):
            sp[i] = new_targets[i]
        dt_j = _dt(t, times[T_JOINT_TICK], joint_step_us)
        kernels.joint_kernel(jc[0], jc[1], jc[2], jc[3], jc[4], jc[5], jc[6], jc[7], jc[8], dt_j, True, jc[9],
                             vs[0:6], vs[6:12], vs[12:18], arm, sp, jc[10], tau_cmd)

        # 4. the plant steps to t_{k+1} with both held
        new_dist = dist
        dist_held = not (pk.dist_code > 0 and airborne_us >= 0)
        if not dist_held:
            new_dist = step_disturbance(pk.dist_code, (t - airborne_us) * 1e-6, x[3], x[4], pk.bias_channels,
                                        pk.bias_onset_s, pk.bias_period_s, pk.bias_phase_rad, pk.sines, pk.gusts)
        motors = out[0:4].copy()
        packed, on_ground_after, _liftoff, n_lift, n_touch, state_finite, _counts, n_cleaned = _step_commanded(
            pk.mid, x, on_ground, motors, motor, tau_cmd.copy(), tau, pk.tau_lim, pk.omega_max, new_dist, pk.p,
            pk.rp, pk.dt, pk.substeps)
        if n_cleaned or not state_finite or n_lift or n_touch or on_ground_after != on_ground:
            _keep(floats, f_buf, False)
            _keep(bools, b_buf, False)
            return n, EVENT, n_pub

        # the step is ordinary: record it and hand its outputs over
        i = rec_i + n
        rec_t[i] = t - t0_us
        rec_shaped[i, 0] = pva[0, 0]
        rec_shaped[i, 1] = pva[0, 1]
        rec_shaped[i, 2] = pva[0, 2]
        rec_shaped[i, 3] = pva[0, 3]
        rec_shaped[i, 4] = jva[0, 0]
        rec_shaped[i, 5] = jva[0, 1]
        rec_raw[i, :] = raw
        rec_q[i, :] = x[0:8]
        rec_motor[i, :] = motors
        rec_torque[i, :] = tau_cmd
        rec_att[i, :] = out[8:11]
        times[T_FLIGHT_TICK] = t
        times[T_JOINT_TICK] = t
        times[T_ANSWERED] = t
        for j in range(4):
            joints_used[j] = joints[j]
        for j in range(3):
            alpha[j] = out[14 + j]
        for j in range(6):
            targets[j] = new_targets[j]
        times[T_PENDING] = -1
        # autopilot.arm_link.setpoint_due: the first, one a refresh period old, or a changed one
        s_new = (jva[0, 0], jva[0, 1], jva[1, 0], jva[1, 1], jva[2, 0], jva[2, 1])
        due = not (0 <= t - times[T_PUBLISHED] < SETPOINT_REFRESH_US) or times[T_PUBLISHED] < 0
        if not due:
            for j in range(6):
                a, b = s_new[j], published[j]
                if not (a == b or (a != a and b != b)):
                    due = True
        if due:
            for j in range(6):
                published[j] = s_new[j]
                pending[j] = s_new[j]
            times[T_PUBLISHED] = t
            times[T_PENDING] = t
            n_pub += 1
        for j in range(6):
            vs[j] = pose[j]
            vs[6 + j] = rates[j]
            vs[12 + j] = out[11 + j]
        times[T_VEHICLE_STATE] = t
        arm_prev[0], arm_prev[1], arm_prev[2], arm_prev[3], arm_prev[4], arm_prev[5] = q1, q2, dq1, dq2, tau1, tau2
        for j in range(20):
            x[j] = packed[j]
        for j in range(4):
            motor[j] = packed[N_PACKED + j]
        tau[0], tau[1] = packed[32], packed[33]
        for j in range(8):
            ddq[j] = packed[20 + j]
        if not dist_held:
            for j in range(8):
                dist[j] = new_dist[j]
        for j in range(N_PACKED + 4):
            plant_out[j] = packed[j]
        n += 1
        t += step_us
        if runaway(x[0:8]):
            return n, DIVERGED, n_pub
    return n, DONE, n_pub


class CompiledSteps:
    """``plant_loop.run``'s ``fast_forward`` for ``inprocess.QuadBackend`` on ``plant``: ``advance(state,
    max_steps) -> (steps made, state, diverged)`` makes the ordinary steps from ``state`` with
    :func:`run_steps` and hands every part its state back.

    ``for_backend`` builds one when the backend's parts are the ones it knows: ``InlineAutopilot`` with
    the exact estimate or ``NoisyEstimates``, ``LockstepArmSide`` on a compiled joint controller, a
    quad ``Plant``.
    """

    def __init__(self, plant, backend):
        self.plant = plant
        self.backend = backend
        self.autopilot = backend.autopilot
        self.arm = backend.arm
        self.steps_made = 0  # steps this made, over the run (the rest were the backend's)
        arm_cfg = self.arm.config
        self._joint_range = np.array([arm_cfg.q1_min, arm_cfg.q1_max, arm_cfg.q2_min, arm_cfg.q2_max], dtype=float)
        self._state_limits = np.array(STATE_LIMITS, dtype=float)
        self._no_draws = np.zeros(4)

    @classmethod
    def for_backend(cls, plant, backend):
        """A ``CompiledSteps`` for ``backend`` (``inprocess.QuadBackend``) on ``plant``, or None when
        a part is not one it knows (class docstring)."""
        from uam_sitl.paper import inprocess
        from uam_sitl.plant.plant import Plant

        ap, arm = backend.autopilot, backend.arm
        estimates = backend._step_state is not None or type(backend._estimate) is inprocess.NoisyEstimates
        if not (type(plant) is Plant and type(ap) is inprocess.InlineAutopilot and estimates
                and type(arm) is inprocess.LockstepArmSide and getattr(arm.law, "compiled", False)
                and plant.kernel_inputs.dist_code >= 0):
            return None
        return cls(plant, backend)

    def advance(self, state, max_steps: int):
        """Ordinary steps from ``state`` (the plant's), at most ``max_steps``: (steps made, the
        plant's state after them, diverged). 0 steps: the next one is the backend's."""
        plant, backend, ap, arm = self.plant, self.backend, self.autopilot, self.arm
        t = state.time_us
        ls = plant.loop_state()
        if (ls is None or max_steps <= 0 or not backend._arm_states or ap.estimate is None or not arm._vehicle_states
                or len(arm._setpoints) > 1 or backend._published is None or t == ap.t0 or ls.time_us != t):
            return 0, state, False
        step_us = plant.config.step_us
        n_max = max_steps
        if ap._next < len(ap.targets):  # the next target switches at the first step with t - t0 >= its time
            due_us = ap.targets[ap._next].time_us + ap.t0
            n_max = min(n_max, max(0, -(-(due_us - t) // step_us)))
        if n_max == 0:
            return 0, state, False
        fc, law = ap.controller, arm.law
        a_prev = backend._arm_states[0]
        arm_prev = np.array([a_prev.q1, a_prev.q2, a_prev.dq1, a_prev.dq2, a_prev.tau1, a_prev.tau2])
        vs0 = arm._vehicle_states[0]
        vs = np.array(vs0.pose + vs0.rates + vs0.accel, dtype=float)
        pub = backend._published
        published = np.array([pub.q1, pub.q2, pub.dq1, pub.dq2, pub.ddq1, pub.ddq2])
        pending = np.zeros(6)
        pend_t = -1
        if arm._setpoints:
            p = arm._setpoints[0]
            pending[:] = (p.q1, p.q2, p.dq1, p.dq2, p.ddq1, p.ddq2)
            pend_t = p.time_us
        tg = arm.targets
        targets = np.array([tg.q1, tg.q2, tg.dq1, tg.dq2, tg.ddq1, tg.ddq2])
        last = lambda v: -1 if v is None else v  # noqa: E731
        times = np.array([last(fc.last_tick_us), last(law.last_tick_us), pub.time_us, pend_t, vs0.time_us,
                          last(arm._prev_us)], dtype=np.int64)
        joints_used = np.empty(4)
        alpha = np.empty(3)
        rec = backend.rec
        path = ap.path
        veh = path.vehicle.kernel_state()
        jts = path.joints.kernel_state()
        plant_out = np.empty(N_PACKED + 4)
        noisy = backend._step_state is None  # NoisyEstimates (for_backend)
        if noisy:
            n_max = min(n_max, NOISY_STEPS_PER_CALL)
            rng = backend._estimate.rng
            drawn_from = rng.bit_generator.state
            z = rng.standard_normal(ODOMETRY_NOISE_DRAWS * n_max)
            stds = odometry_noise_stds(backend._estimate.noise)
        else:
            z, stds = self._no_draws, self._no_draws
        n, why, n_pub = run_steps(
            n_max, t, step_us, ap.t0, ls.x, ls.on_ground, ls.motor, ls.tau, ls.dist, plant_out,
            ls.airborne_since_us, ls.inputs, fc.kernel_state(), fc.step_us, law.kernel_state(), law.step_us,
            self._joint_range, arm._max_age_us, veh, jts, arm_prev, times, targets, published, pending, vs,
            rec.t, rec.shaped, rec.raw, rec.q, rec.motor, rec.torque, rec.att_target, rec.n, np.asarray(ap.raw, dtype=float),
            joints_used, alpha, noisy, z, stds, state.ddq.astype(np.float64), self._state_limits)
        if noisy:  # the generator as if the n steps had drawn from it: the next step's draws are its own
            rng.bit_generator.state = drawn_from
            rng.standard_normal(ODOMETRY_NOISE_DRAWS * n)
        if n == 0:
            return 0, state, False
        last_t = t + (n - 1) * step_us
        # the plant
        new_state = plant.take_steps(n, plant_out, ls.dist)
        # the autopilot (InlineAutopilot.step_state, n times)
        ap.counters["steps"] += n
        ap.estimate = Estimate(last_t, vs[0:6].copy(), vs[6:12].copy())
        ap.joints = joints_used
        fc.took_ticks(last_t, alpha)
        # the arm side (LockstepArmSide.answer and push, n times)
        c = arm.counters
        c["arm_states"] += n
        c["vehicle_states"] += n
        c["setpoints"] += n_pub
        arm.targets = JointTargets(*targets.tolist())
        arm._setpoints = [codec.ArmSetpoint(int(times[T_PENDING]), *pending.tolist())] if times[T_PENDING] >= 0 else []
        arm._vehicle_states = (codec.VehicleState(last_t, tuple(vs[0:6].tolist()), tuple(vs[6:12].tolist()),
                                                  tuple(vs[12:18].tolist())),)
        arm._limit_us = 2 * last_t - (last_t - step_us if n > 1 else arm._prev_us)
        arm._prev_us = last_t
        law.took_ticks(last_t)
        # the backend
        backend._arm_states = (codec.ArmState(last_t, *arm_prev.tolist(), 0),)
        if n_pub:
            backend._published = codec.ArmSetpoint(int(times[T_PUBLISHED]), *published.tolist())
        rec.n += n
        self.steps_made += n
        return n, new_state, why == DIVERGED

"""The controllers' tick as compiled kernels: one numba call per tick, Python only at the edges.

``flight_kernel`` is one tick of the flight cascade (``cascade.FlightController``: position law,
attitude target and thrust, attitude law, body moments, allocation with or without the motor-lag
compensation) and ``joint_kernel`` one tick of the joint controller (``joint.JointController``), both
for the built-in laws (``laws.law_kernel``: ISMC, SMC, PID). They are the same arithmetic, in the
same order, as the controllers' plain-Python path (which plug-in laws take, and which the unit tests
compare them with), so a flight is the same wherever it runs: the autopilot process and the
in-process loop both call these.

Every argument is a preallocated array or a number; state is updated in place. Layouts (float64):

``FLIGHT_MEM`` (the cascade's memory between ticks): [0] tilt clipped last tick (0/1), [1] an
attitude target is remembered (0/1), [2:4] last [phi_d, theta_d] (rad), [4:6] its rate (rad/s),
[6] the rotor-speed model is running (0/1), [7:11] that model's rotor speeds (rad/s), [11:15] the
allocation's saturation flags of [T, tau_x, tau_y, tau_z] (0/1).

``FLIGHT_CFG``: [max tilt (rad), attitude feed-forward (0, 1, 2), motor-lag compensation (0/1),
Schur-complement attitude inertia (0/1: the joint controller does not cancel alpha), kf (N s^2),
tau_motor (s), omega_max (rad/s), largest rotor thrust (N)].

``FLIGHT_OUT``: [motor commands (4) 0..1, thrust N, moments (3) N m body FLU, attitude target (3)
rad, expected accel (6) of x, y, z, phi, theta, psi, saturated (4) 0/1].

``EXACT_OUT``: ``FLIGHT_OUT``, then the estimate the tick ran on: pose (6), rates (6) (model frame).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from uam_sitl.contracts.linalg import matmul, matvec
from uam_sitl.control.allocation import _allocate_kernel
from uam_sitl.control.estimator import exact_estimate_kernel
from uam_sitl.control.laws import law_kernel
from uam_sitl.model.dynamics import mass_and_bias

FLIGHT_MEM = 15
FLIGHT_CFG = 8
FLIGHT_OUT = 21
EXACT_OUT = FLIGHT_OUT + 12
TWO_PI = 2.0 * math.pi


@njit(cache=True)
def wrap_pi(angle):
    """Angle wrapped to [-pi, pi) (``frames.wrap_pi``: Python's float modulo, sign of the divisor)."""
    return (angle + math.pi) % TWO_PI - math.pi


@njit(cache=True)
def _two_product(x, y):
    """(x y rounded, its exact rounding error): Dekker's error-free product."""
    p = x * y
    c = 134217729.0 * x  # 2^27 + 1: splits a double into two 26-bit halves
    xh = c - (c - x)
    xl = x - xh
    c = 134217729.0 * y
    yh = c - (c - y)
    yl = y - yh
    return p, ((xh * yh - p) + xh * yl + xl * yh) + xl * yl


@njit(cache=True)
def hypot(a, b):
    """sqrt(a^2 + b^2) exactly as CPython's ``math.hypot`` computes it (its ``vector_norm``: scaled,
    compensated sum and one correction step), so the compiled tick and the Python one agree to the
    bit; libm's hypot, which numba's ``math.hypot`` calls, differs in the last bit now and then."""
    a, b = abs(a), abs(b)
    mx = max(a, b)
    if math.isinf(mx):
        return mx
    if math.isnan(a) or math.isnan(b):
        return math.nan
    if mx == 0.0:
        return mx
    _m, max_e = math.frexp(mx)
    if max_e < -1023:  # subnormal: never on a flight's data path, libm is exact enough there
        return math.hypot(a, b)
    scale = math.ldexp(1.0, -max_e)
    csum, frac1, frac2 = 1.0, 0.0, 0.0
    for x in (a, b):
        x *= scale
        hi, lo = _two_product(x, x)
        s = csum + hi
        frac2 += (csum - s) + hi
        csum = s
        frac1 += lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _two_product(-h, h)
    s = csum + hi
    frac2 += (csum - s) + hi
    csum = s
    frac1 += lo
    x = csum - 1.0 + (frac1 + frac2)
    h += x / (2.0 * h)
    return h / scale


@njit(cache=True)
def attitude_from_force(fx_w, fy_w, fz_w, yaw, max_tilt):
    """(phi_d, theta_d, clipped) of ``cascade.attitude_from_force`` (world force N, NWU; rad)."""
    c, s = math.cos(yaw), math.sin(yaw)
    fx = c * fx_w + s * fy_w
    fy = -s * fx_w + c * fy_w
    fz = max(fz_w, 1e-6)  # never command the vehicle upside down
    horiz = hypot(fx, fy)
    clipped = False
    lim = math.tan(max_tilt) * fz
    if horiz > lim:
        fx, fy = fx * lim / horiz, fy * lim / horiz
        clipped = True
    theta = math.atan2(fx, fz)
    phi = math.atan2(-fy, hypot(fx, fz))
    return phi, theta, clipped


@njit(cache=True)
def flight_kernel(mid, p, pos_kind, pos_g, pos_int, pos_last_v, pos_clip, pos_s, pos_ilim, acc_lim,
                  att_kind, att_g, att_int, att_last_v, att_clip, att_s, att_ilim,
                  mem, cfg, B, A, dt, pose, rates, joints, ref_pos, ref_vel, ref_acc, ref_yaw, ref_yaw_rate,
                  ref_yaw_acc, ref_joint_acc):
    """One tick of the cascade (module docstring; ``cascade`` gives the maths): a new ``FLIGHT_OUT`` array.

    mid, p: the internal model (``RobotModel.id``, ``.p``). pos_* / att_*: the position and
    attitude laws' kind, gains and state (``laws._Law``: integral, last output, clipped flags,
    sliding variable; updated in place) and integral bounds; acc_lim (3,): |a| bound (m/s^2).
    mem, cfg: the layouts of the module docstring. B, A: the allocation's inverse and wrench
    matrices. dt: s since the last tick. pose, rates (6,), joints [q1, q2, dq1, dq2]. ref_*: the
    fields of the ``FlightReference`` (model frame, world NWU z-up): pos, vel, acc (3,) m, m/s,
    m/s^2; yaw rad, yaw rate rad/s, yaw acc rad/s^2; joint acc (2,) rad/s^2.
    """
    q = np.empty(8)
    dq = np.empty(8)
    for i in range(6):
        q[i] = pose[i]
        dq[i] = rates[i]
    q[6], q[7], dq[6], dq[7] = joints[0], joints[1], joints[2], joints[3]
    D, h = mass_and_bias(mid, q, dq, p)
    ddq_j = ref_joint_acc.copy()
    M = D[0:6, 0:6]
    hv = h[0:6] + matvec(D[0:6, 6:8], ddq_j)
    if cfg[3] == 0.0:
        M_att = M[3:6, 3:6].copy()
    else:
        a11, a12, a22 = D[6, 6], D[6, 7], D[7, 7]
        det = a11 * a22 - a12 * a12
        inv = np.empty((2, 2))
        inv[0, 0] = a22 / det
        inv[0, 1] = -a12 / det
        inv[1, 0] = -a12 / det
        inv[1, 1] = a11 / det
        M_att = M[3:6, 3:6] - matmul(D[3:6, 6:8], matmul(inv, D[6:8, 3:6]))

    # 1. position loop -> world force
    tilt = mem[0] != 0.0
    freeze_p = np.empty(3, dtype=np.bool_)
    freeze_p[0] = tilt
    freeze_p[1] = tilt
    freeze_p[2] = mem[11] != 0.0
    e_p = ref_pos - q[0:3]
    de_p = ref_vel - dq[0:3]
    a = law_kernel(pos_kind, pos_g, e_p, de_p, ref_acc.copy(), pos_int, pos_last_v, pos_clip, freeze_p,
                   acc_lim, dt, pos_ilim, pos_s)
    F = matvec(M[0:3, 0:3], a) + hv[0:3]

    # 2. attitude target and thrust
    yaw = ref_yaw
    phi_d, theta_d, clipped = attitude_from_force(F[0], F[1], F[2], yaw, cfg[0])
    mem[0] = 1.0 if clipped else 0.0
    cf, sf = math.cos(q[3]), math.sin(q[3])
    ct, st = math.cos(q[4]), math.sin(q[4])
    cp, sp = math.cos(q[5]), math.sin(q[5])
    thrust = F[0] * (cp * st * cf + sp * sf) + F[1] * (sp * st * cf - cp * sf) + F[2] * (ct * cf)

    # 3. attitude loop -> body moments
    att_ff = cfg[1]
    if mem[1] == 0.0 or att_ff == 0.0:
        rate0, rate1 = 0.0, 0.0
    else:
        rate0 = (phi_d - mem[2]) / dt
        rate1 = (theta_d - mem[3]) / dt
    if att_ff > 1.0:
        acc0 = (rate0 - mem[4]) / dt
        acc1 = (rate1 - mem[5]) / dt
    else:
        acc0, acc1 = 0.0, 0.0
    mem[1] = 1.0
    mem[2], mem[3], mem[4], mem[5] = phi_d, theta_d, rate0, rate1
    e_a = np.empty(3)
    e_a[0] = phi_d - q[3]
    e_a[1] = theta_d - q[4]
    e_a[2] = wrap_pi(yaw - q[5])
    de_a = np.empty(3)
    de_a[0] = rate0 - dq[3]
    de_a[1] = rate1 - dq[4]
    de_a[2] = ref_yaw_rate - dq[5]
    dd_a = np.empty(3)
    dd_a[0], dd_a[1], dd_a[2] = acc0, acc1, ref_yaw_acc
    freeze_a = np.empty(3, dtype=np.bool_)
    for i in range(3):
        freeze_a[i] = mem[12 + i] != 0.0
    no_limit = np.full(3, np.inf)
    alpha = law_kernel(att_kind, att_g, e_a, de_a, dd_a, att_int, att_last_v, att_clip, freeze_a,
                       no_limit, dt, att_ilim, att_s)
    u_E = matvec(M_att, alpha) + matvec(M[3:6, 0:3], a) + hv[3:6]
    # tau_body = W^-T u_E (cascade.body_moments_from_euler_torques)
    t0 = u_E[0]
    r = (u_E[2] + st * t0) / ct
    t1 = cf * u_E[1] + sf * r
    t2 = -sf * u_E[1] + cf * r

    # 4. allocation
    kf, omega_max = cfg[4], cfg[6]
    lo = np.empty(4)
    hi = np.empty(4)
    if cfg[2] != 0.0:
        decay = math.exp(-dt / cfg[5])
        if mem[6] == 0.0:  # first tick after reset: the motors are at rest
            mem[6] = 1.0
            for i in range(4):
                mem[7 + i] = 0.0
        for i in range(4):
            w_lo = decay * mem[7 + i]
            w_hi = w_lo + (1.0 - decay) * omega_max
            lo[i] = kf * w_lo * w_lo
            hi[i] = kf * w_hi * w_hi
    else:
        for i in range(4):
            lo[i] = 0.0
            hi[i] = cfg[7]
    f, sat = _allocate_kernel(B, thrust, t0, t1, t2, lo, hi)
    out = np.empty(FLIGHT_OUT)
    for i in range(4):
        if cfg[2] != 0.0:
            w = math.sqrt(max(f[i], 0.0) / kf)
            c = (w - decay * mem[7 + i]) / ((1.0 - decay) * omega_max)
        else:
            c = math.sqrt(min(max(f[i], 0.0), cfg[7]) / kf) / omega_max
        out[i] = min(max(c, 0.0), 1.0)
    if cfg[2] != 0.0:
        for i in range(4):
            w_cmd = out[i] * omega_max
            mem[7 + i] = w_cmd + (mem[7 + i] - w_cmd) * decay
    wrench = matvec(A, f)
    for i in range(4):
        out[4 + i] = wrench[i]
        mem[11 + i] = 1.0 if sat[i] else 0.0
        out[17 + i] = mem[11 + i]
    out[8], out[9], out[10] = phi_d, theta_d, yaw
    for i in range(3):
        out[11 + i] = a[i]
        out[14 + i] = alpha[i]
    return out


@njit(cache=True)
def commanded_flight_kernel(mid, p, pos_kind, pos_g, pos_int, pos_last_v, pos_clip, pos_s, pos_ilim, acc_lim,
                            att_kind, att_g, att_int, att_last_v, att_clip, att_s, att_ilim,
                            mem, cfg, B, A, dt, pose, rates, joints, ref_pos, ref_vel, ref_acc, ref_yaw,
                            ref_yaw_rate, ref_yaw_acc, ref_joint_acc):
    """``flight_kernel`` (the same arguments), then the autopilot's check of its output
    (``autopilot.control_step.ControlStep.step``) in the same call: (``FLIGHT_OUT`` array, finite),
    the motor commands out[0:4] clamped to 0..1 when finite (else the raw ones, for the caller's
    clean-up).

    finite: the motor commands and the expected acceleration are finite, tested as ControlStep
    tests them (their sum, added left to right from 0 as Python's ``sum`` of floats does). The
    clamp is ``np.minimum(np.maximum(c, 0.0), 1.0)`` of each command, signed zeros as numpy gives
    them (``checked_commands``).
    """
    out = flight_kernel(mid, p, pos_kind, pos_g, pos_int, pos_last_v, pos_clip, pos_s, pos_ilim, acc_lim,
                        att_kind, att_g, att_int, att_last_v, att_clip, att_s, att_ilim, mem, cfg, B, A, dt,
                        pose, rates, joints, ref_pos, ref_vel, ref_acc, ref_yaw, ref_yaw_rate, ref_yaw_acc,
                        ref_joint_acc)
    motors, finite = checked_commands(out)
    if finite:
        out[0:4] = motors
    return out, finite


@njit(cache=True)
def exact_commanded_flight_kernel(mid, p, pos_kind, pos_g, pos_int, pos_last_v, pos_clip, pos_s, pos_ilim,
                                  acc_lim, att_kind, att_g, att_int, att_last_v, att_clip, att_s, att_ilim,
                                  mem, cfg, B, A, dt, q, dq, joints, ref_pos, ref_vel, ref_acc, ref_yaw,
                                  ref_yaw_rate, ref_yaw_acc, ref_joint_acc):
    """The estimate of the exact ODOMETRY of the plant's q, dq (8,) (``estimator.exact_estimate_kernel``),
    the autopilot's test of it (``StateIntake``: the sum of pose and rates finite, added as Python's
    ``sum``) and, when it passes, ``commanded_flight_kernel`` on it, in one call: (``EXACT_OUT``
    array, estimate finite, finite). With the estimate not finite the cascade does not run (its
    state untouched; the ``FLIGHT_OUT`` part zeros, finite False)."""
    pose, rates = exact_estimate_kernel(q, dq)
    packed = np.zeros(EXACT_OUT)  # one array to hand back: each returned array costs ~0.5 us
    s_pose = 0.0
    s_rates = 0.0
    for i in range(6):
        packed[FLIGHT_OUT + i] = pose[i]
        packed[FLIGHT_OUT + 6 + i] = rates[i]
        s_pose += pose[i]
    for i in range(6):
        s_rates += rates[i]
    if not math.isfinite(s_pose + s_rates):
        return packed, False, False
    out, finite = commanded_flight_kernel(mid, p, pos_kind, pos_g, pos_int, pos_last_v, pos_clip, pos_s,
                                          pos_ilim, acc_lim, att_kind, att_g, att_int, att_last_v, att_clip,
                                          att_s, att_ilim, mem, cfg, B, A, dt, pose, rates, joints, ref_pos,
                                          ref_vel, ref_acc, ref_yaw, ref_yaw_rate, ref_yaw_acc, ref_joint_acc)
    packed[0:FLIGHT_OUT] = out
    return packed, True, finite


@njit(cache=True)
def checked_commands(out):
    """(motor commands (4,) of a ``FLIGHT_OUT`` array clamped to 0..1, finite): the check of
    ``commanded_flight_kernel`` (its docstring)."""
    s_motor = 0.0
    for i in range(4):
        s_motor += out[i]
    s_accel = 0.0
    for i in range(6):
        s_accel += out[11 + i]
    motors = np.empty(4)
    for i in range(4):
        v = out[i]
        v = v if v > 0.0 else 0.0  # np.maximum(v, 0.0): the second when they compare equal (-0.0 -> 0.0)
        motors[i] = v if v < 1.0 else 1.0  # np.minimum(v, 1.0)
    return motors, math.isfinite(s_motor + s_accel)


@njit(cache=True)
def joint_kernel(mid, p, kind, g, integral, last_v, clip, s, ilim, dt, has_vehicle, ff, pose, rates,
                 accel, arm, sp, tmax, out):
    """One tick of ``joint.JointController`` with a built-in law; writes the torques (N m) to ``out`` (2,).

    kind, g, integral, last_v, clip, s, ilim: the law (``laws._Law``; state updated in place).
    has_vehicle: a vehicle state is given (pose, rates, accel: 6 numbers each, model frame; tuples
    or arrays); ff: which of its accelerations are compensated (0 none, 1 translational, 2 full).
    arm: [q1, q2, dq1, dq2];
    sp: the setpoint [q1, q2, dq1, dq2, ddq1, ddq2] (rad, rad/s, rad/s^2); tmax: torque limit (N m).
    """
    q = np.zeros(8)
    dq = np.zeros(8)
    a_v = np.zeros(6)
    if has_vehicle:  # constant indices: a tuple of any numbers indexes so
        q[0], q[1], q[2], q[3], q[4], q[5] = pose[0], pose[1], pose[2], pose[3], pose[4], pose[5]
        dq[0], dq[1], dq[2], dq[3], dq[4], dq[5] = rates[0], rates[1], rates[2], rates[3], rates[4], rates[5]
        if ff >= 1:
            a_v[0], a_v[1], a_v[2] = accel[0], accel[1], accel[2]
        if ff == 2:
            a_v[3], a_v[4], a_v[5] = accel[3], accel[4], accel[5]
    q[6], q[7], dq[6], dq[7] = arm[0], arm[1], arm[2], arm[3]
    e = np.empty(2)
    e[0] = sp[0] - q[6]
    e[1] = sp[1] - q[7]
    de = np.empty(2)
    de[0] = sp[2] - dq[6]
    de[1] = sp[3] - dq[7]
    D, h = mass_and_bias(mid, q, dq, p)
    rest = matvec(D[6:8, 0:6], a_v) + h[6:8]
    no_freeze = np.zeros(2, dtype=np.bool_)
    no_limit = np.full(2, np.inf)
    v = law_kernel(kind, g, e, de, sp[4:6].copy(), integral, last_v, clip, no_freeze, no_limit, dt, ilim, s)
    tau = matvec(D[6:8, 6:8], v) + rest
    c0 = abs(tau[0]) > tmax
    c1 = abs(tau[1]) > tmax
    if c0 or c1:
        clip[0] = c0
        clip[1] = c1
        out[0] = min(max(tau[0], -tmax), tmax)
        out[1] = min(max(tau[1], -tmax), tmax)
    else:
        out[0] = tau[0]
        out[1] = tau[1]

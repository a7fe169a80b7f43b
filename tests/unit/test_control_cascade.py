"""Allocation, the fully actuated closed loop (Lyapunov), the cascade's anti-windup, the joint law."""

import dataclasses
import math

import numpy as np
import pytest

from uam_sitl.control.allocation import Allocator, allocate_thrusts
from uam_sitl.control.cascade import FlightController, FullyActuatedController, attitude_from_force
from uam_sitl.control.config import ControlConfig, IsmcGains
from uam_sitl.control.joint import JointController
from uam_sitl.control.reference import FlightReference, denormalise_joint, normalise_joint
from uam_sitl.contracts import codec, frames
from uam_sitl.model.dynamics import RobotModel
from uam_sitl.model.rotors import RotorConfig, command_from_thrust, thrust_from_command, wrench_matrix

ROT = RotorConfig()


@pytest.fixture(scope="module")
def alloc():
    return Allocator.from_rotors(ROT)


def test_allocation_reproduces_feasible_wrench(alloc):
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(200):
        w = np.array([rng.uniform(8, 26), *rng.uniform(-0.3, 0.3, 2), rng.uniform(-0.05, 0.05)])
        a = alloc.allocate(w[0], w[1:])
        f_exact = np.linalg.solve(wrench_matrix(ROT), w)
        if np.all(f_exact > 0.05) and np.all(f_exact < ROT.thrust_max - 0.05):
            checked += 1
            assert not a.saturated.any()
            assert np.allclose(a.wrench, w, atol=1e-9)
            # the commands give these thrusts through the rotors' own curve
            assert np.allclose(thrust_from_command(ROT, a.commands), a.thrusts, atol=1e-9)
    assert checked > 150


def test_allocation_saturated_respects_limits_and_priorities(alloc):
    fmax = ROT.thrust_max
    # roll demand alone too big: scaled, direction kept, within limits
    a = alloc.allocate(17.0, [5.0, 2.5, 0.0])
    assert a.saturated[1] and a.saturated[2]
    assert np.all(a.thrusts >= -1e-12) and np.all(a.thrusts <= fmax + 1e-12)
    assert a.wrench[2] / a.wrench[1] == pytest.approx(0.5, rel=1e-9)
    # too much thrust plus a yaw demand: roll/pitch kept exactly, thrust cut, yaw cut
    a = alloc.allocate(40.0, [0.3, -0.2, 0.2])
    assert a.wrench[1:3] == pytest.approx([0.3, -0.2], abs=1e-9)
    assert a.saturated[0] and a.wrench[0] < 40.0
    assert np.all(a.commands <= 1.0) and np.all(a.commands >= 0.0)
    # feasible thrust and roll, infeasible yaw: thrust and roll exact, yaw reduced
    a = alloc.allocate(17.0, [0.1, 0.0, 1.0])
    assert a.wrench[0:2] == pytest.approx([17.0, 0.1], abs=1e-9)
    assert a.saturated[3] and 0.0 < a.wrench[3] < 1.0
    # per-rotor bounds (what the lag-compensated cascade passes)
    lo, hi = np.array([1.0, 1.0, 2.0, 2.0]), np.array([5.0, 5.0, 3.0, 3.0])
    f, sat = allocate_thrusts(alloc.B, [30.0, 0.0, 0.0, 0.0], hi, lo)
    assert np.all(f >= lo - 1e-12) and np.all(f <= hi + 1e-12) and sat[0]


def test_attitude_from_force_points_body_z_along_force_and_clips_tilt():
    F = np.array([3.0, -2.0, 15.0])
    for yaw in (0.0, 0.7, -2.0):
        phi, theta, clipped = attitude_from_force(F, yaw, 1.0)
        b3 = frames.rotation_zyx(phi, theta, yaw)[:, 2]
        assert np.allclose(b3, F / np.linalg.norm(F), atol=1e-12) and not clipped
    phi, theta, clipped = attitude_from_force(np.array([30.0, 0.0, 10.0]), 0.0, 0.5)
    assert clipped and theta == pytest.approx(0.5) and phi == pytest.approx(0.0)


def _ideal_loop(controller, steps=1500, dt_us=1000):
    """The paper model under its own computed torque, exact cancellation; records s after each tick."""
    cfg = dataclasses.replace(ControlConfig(), controller=controller, model="paper", params="paper")
    model = RobotModel("paper", "paper")
    ctrl = FullyActuatedController(cfg, model, dt_us)
    q, dq = np.zeros(8), np.zeros(8)
    q_ref = np.array([0.3, -0.2, 0.5, 0.0, 0.0, 0.4, 0.3, -0.2])
    s_hist, q_hist = [], []
    for k in range(steps):
        u = ctrl.update(k * dt_us, q, dq, q_ref, np.zeros(8), np.zeros(8))
        s_hist.append(ctrl.law.last_s.copy())
        for _ in range(4):  # RK4 sub-steps, commands held
            h = dt_us * 1e-6 / 4
            a1 = model.forward_dynamics(q, dq, u)
            a2 = model.forward_dynamics(q + 0.5 * h * dq, dq + 0.5 * h * a1, u)
            a3 = model.forward_dynamics(q + 0.5 * h * (dq + 0.5 * h * a1), dq + 0.5 * h * a2, u)
            a4 = model.forward_dynamics(q + h * (dq + 0.5 * h * a2), dq + h * a3, u)
            q = q + h * dq + h * h / 6 * (a1 + a2 + a3)
            dq = dq + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        q_hist.append(q.copy())
    return np.array(s_hist), np.array(q_hist), q_ref, cfg


@pytest.mark.parametrize("controller", ["ismc", "smc"])
def test_lyapunov_decreases_outside_boundary_layer_closed_loop(controller):
    s, q, q_ref, cfg = _ideal_loop(controller)
    V = 0.5 * np.sum(s * s, axis=1)
    lam = cfg.ismc.lam
    outside = np.max(np.abs(s[:-1]), axis=1) > lam  # some component outside its boundary layer
    outside[0] = False  # the first tick sets s
    assert outside.sum() > 20
    assert np.all(np.diff(V)[outside] < 0.0)
    # per component as well: each |s_i| shrinks while it is outside its boundary layer
    out_i = np.abs(s[1:-1]) > lam
    assert np.all((np.abs(s[2:]) < np.abs(s[1:-1]))[out_i])
    assert np.max(np.abs(q[-1] - q_ref)) < 0.05


def _hover_state(z=1.0):
    from uam_sitl.control.estimator import Estimate

    return Estimate(0, np.array([0.0, 0.0, z, 0.0, 0.0, 0.0]), np.zeros(6))


def test_cascade_hover_commands_weight_and_integrals_bounded_under_saturation():
    cfg = ControlConfig()
    model = RobotModel("full", "physical")
    fc = FlightController(dataclasses.replace(cfg, motor_lag_compensation=False), model)
    ref = FlightReference(np.array([0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3), 0.0, 0.0, 0.0, np.zeros(2))
    out = fc.update(0, _hover_state(), (0.0, 0.0, 0.0, 0.0), ref)
    weight = model.params.total_mass * model.params.g
    assert out.thrust == pytest.approx(weight, rel=1e-6)
    assert np.allclose(out.motor_commands, out.motor_commands[0])
    # a target 140 m away, held for 100 s: accelerations and tilt saturate; integrals stay bounded
    far = FlightReference(np.array([100.0, -100.0, 1.0]), np.zeros(3), np.zeros(3), 0.0, 0.0, 0.0, np.zeros(2))
    for k in range(10_000):
        out = fc.update(k * 10_000, _hover_state(), (0.0, 0.0, 0.0, 0.0), far)
    lim = cfg.limits
    assert np.all(np.abs(fc.pos_law.integral) <= lim.integral_limit_pos + 1e-12)
    # conditional integration: only the first tick (before the limit was seen) integrated
    assert np.all(np.abs(fc.pos_law.integral) <= np.abs(far.pos - [0.0, 0.0, 1.0]) * 0.01 + 1e-9)
    assert np.all(np.abs(fc.att_law.integral) <= lim.integral_limit_att + 1e-12)
    tilt = math.acos(math.cos(out.attitude_target[0]) * math.cos(out.attitude_target[1]))
    assert tilt == pytest.approx(lim.max_tilt_rad, abs=1e-9)
    assert np.all(out.motor_commands >= 0.0) and np.all(out.motor_commands <= 1.0)


def test_update_config_changes_gains_in_flight_without_reset():
    cfg = ControlConfig()
    model = RobotModel("full", "physical")
    fc = FlightController(cfg, model)
    ref = FlightReference(np.array([0.1, 0.0, 1.0]), np.zeros(3), np.zeros(3), 0.0, 0.0, 0.0, np.zeros(2))
    for k in range(5):
        fc.update(k * 10_000, _hover_state(), (0.0, 0.0, 0.0, 0.0), ref)
    integral = fc.pos_law.integral.copy()
    fc.update_config(dataclasses.replace(cfg, ismc=IsmcGains(k1=9.0)))
    assert fc.pos_law.gains.k1 == 9.0 and np.array_equal(fc.pos_law.integral, integral)
    jc = JointController(cfg, model)
    jc.update_config(dataclasses.replace(cfg, controller="pid"))
    assert type(jc.law).__name__ == "PidLaw"


def test_joint_loop_gains_default_to_the_papers_and_can_be_set_alone():
    model = RobotModel("full", "physical")
    cfg = ControlConfig()
    assert JointController(cfg, model).law.gains == cfg.ismc
    stiff = dataclasses.replace(cfg, joint_ismc=IsmcGains(W=80.0))
    jc = JointController(stiff, model)
    assert jc.law.gains.W == 80.0 and FlightController(stiff, model).pos_law.gains.W == 20.0
    jc.update_config(dataclasses.replace(stiff, ismc=IsmcGains(k1=7.0)))
    assert jc.law.gains.W == 80.0 and jc.law.gains.k1 == 5.0  # joint gains win while set


def test_joint_controller_holds_gravity_and_clips_torque():
    cfg = ControlConfig()
    model = RobotModel("full", "physical")
    jc = JointController(cfg, model)
    arm = codec.ArmState(0, 0.4, 0.2, 0.0, 0.0, 0.0, 0.0)
    sp = codec.ArmSetpoint(0, 0.4, 0.2)
    tau = jc.update(0, arm, None, sp)  # on target, vehicle unknown: gravity of a level vehicle
    q = np.array([0, 0, 0, 0, 0, 0, 0.4, 0.2])
    assert tau == pytest.approx(tuple(model.gravity(q)[6:8]), abs=1e-12)
    far = codec.ArmSetpoint(10_000, 3.0, -3.0)
    tau = jc.update(10_000, arm, None, far)
    assert max(abs(tau[0]), abs(tau[1])) == pytest.approx(cfg.limits.max_joint_torque)


def test_actuator_normalisation_roundtrip_is_float32():
    lo, hi = -math.pi / 2, math.pi / 2
    n = normalise_joint(math.pi / 6, lo, hi)
    assert n == float(np.float32(1.0 / 3.0))
    q = denormalise_joint(n, lo, hi)
    assert q == pytest.approx(math.pi / 6, abs=1e-6) and q != math.pi / 6
    assert math.isnan(denormalise_joint(math.nan, lo, hi))
    assert command_from_thrust(ROT, ROT.thrust_max) == pytest.approx(1.0)

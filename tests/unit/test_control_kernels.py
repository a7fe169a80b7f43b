"""The compiled ticks (``uam_sitl.control.kernels``) equal the controllers' Python reference path
(``update_python``) over random states, for every built-in controller and every cascade option."""

import dataclasses
import math

import numpy as np
import pytest

from uam_sitl.contracts import codec
from uam_sitl.control import kernels
from uam_sitl.control.cascade import FlightController
from uam_sitl.control.config import ControlConfig
from uam_sitl.control.estimator import Estimate
from uam_sitl.control.joint import JointController
from uam_sitl.control.reference import FlightReference
from uam_sitl.model.dynamics import RobotModel

CONTROLLERS = ("ismc", "smc", "pid", "pid-matched")
MODEL = RobotModel("full", "physical")
ATOL = 1e-12


def _random_tick(rng, k):
    pose = np.concatenate([rng.normal(0.0, 1.0, 3), rng.normal(0.0, 0.25, 3)])
    rates = rng.normal(0.0, 0.8, 6)
    joints = np.concatenate([rng.uniform(-1.0, 1.0, 2), rng.normal(0.0, 1.0, 2)])
    ref = FlightReference(pose[0:3] + rng.normal(0.0, 2.0, 3), rng.normal(0.0, 1.0, 3), rng.normal(0.0, 2.0, 3),
                          float(rng.uniform(-4.0, 4.0)), float(rng.normal()), float(rng.normal()),
                          None if k % 3 == 0 else rng.normal(0.0, 3.0, 2))
    return Estimate(k * 10_000, pose, rates), joints, ref


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("lag, joint_ff, att_ff", [(True, "translational", 1), (False, "full", 0),
                                                    (True, "none", 2), (False, "translational", 2)])
def test_flight_kernel_equals_the_python_cascade(controller, lag, joint_ff, att_ff):
    cfg = dataclasses.replace(ControlConfig(), controller=controller, motor_lag_compensation=lag,
                              joint_feedforward=joint_ff, attitude_feedforward=att_ff)
    compiled, python = FlightController(cfg, MODEL), FlightController(cfg, MODEL)
    assert compiled._kcfg is not None  # the built-in laws take the compiled tick
    rng = np.random.default_rng(hash((controller, lag, joint_ff, att_ff)) % 2**32)
    saturated = 0
    for k in range(300):
        est, joints, ref = _random_tick(rng, k)
        a = compiled.update(k * 10_000, est, joints, ref)
        b = python.update_python(k * 10_000, est, joints, ref)
        for name in ("motor_commands", "moments", "attitude_target", "expected_accel"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0.0, atol=ATOL, err_msg=name)
        assert a.thrust == pytest.approx(b.thrust, abs=ATOL)
        np.testing.assert_array_equal(a.saturated, b.saturated)
        saturated += int(a.saturated.any())
        for law in ("pos_law", "att_law"):
            la, lb = getattr(compiled, law), getattr(python, law)
            np.testing.assert_allclose(la.integral, lb.integral, rtol=0.0, atol=ATOL)
            np.testing.assert_array_equal(la.last_clipped, lb.last_clipped)
        np.testing.assert_allclose(compiled._mem, python._mem, rtol=0.0, atol=ATOL)
        if k == 150:  # the reset and a retune go the same way on both paths
            compiled.reset(), python.reset()
            tuned = dataclasses.replace(cfg, limits=dataclasses.replace(cfg.limits, max_tilt_rad=0.3))
            compiled.update_config(tuned), python.update_config(tuned)
    assert saturated > 10  # the random states reach the allocation's and the tilt's limits


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("joint_ff", ("translational", "full", "none"))
def test_joint_kernel_equals_the_python_joint_law(controller, joint_ff):
    base = ControlConfig()
    cfg = dataclasses.replace(base, controller=controller, joint_feedforward=joint_ff,
                              limits=dataclasses.replace(base.limits, max_joint_torque=0.1))
    compiled, python = JointController(cfg, MODEL), JointController(cfg, MODEL)
    rng = np.random.default_rng(len(controller) * 7 + len(joint_ff))
    clipped = 0
    for k in range(300):
        arm = codec.ArmState(k * 10_000, *rng.uniform(-1.5, 1.5, 2), *rng.normal(0.0, 2.0, 2), 0.0, 0.0)
        vs = None if k % 4 == 0 else codec.VehicleState(
            k * 10_000, tuple(rng.normal(0.0, 0.3, 6)), tuple(rng.normal(0.0, 0.5, 6)), tuple(rng.normal(0.0, 3.0, 6)))
        sp = codec.ArmSetpoint(k * 10_000, *rng.uniform(-1.5, 1.5, 2), *rng.normal(0.0, 1.0, 4))
        a = compiled.update(k * 10_000, arm, vs, sp)
        b = python.update_python(k * 10_000, arm, vs, sp)
        np.testing.assert_allclose(a, b, rtol=0.0, atol=ATOL)
        np.testing.assert_allclose(compiled.law.integral, python.law.integral, rtol=0.0, atol=ATOL)
        np.testing.assert_array_equal(compiled.law.last_clipped, python.law.last_clipped)
        clipped += int(max(abs(a[0]), abs(a[1])) >= cfg.limits.max_joint_torque)
    assert clipped > 10  # the torque limit is exercised


def test_hypot_is_the_bits_of_pythons():
    rng = np.random.default_rng(3)
    for _ in range(50_000):
        a, b = rng.normal(size=2) * 10.0 ** rng.uniform(-30, 30, 2)
        assert kernels.hypot(a, b) == math.hypot(a, b)
    assert kernels.hypot(0.0, -0.0) == 0.0 and kernels.hypot(3.0, math.inf) == math.inf
    assert math.isnan(kernels.hypot(math.nan, 1.0))


def test_a_plug_in_law_takes_the_python_path():
    fc = FlightController(ControlConfig(), MODEL)

    class Doubled:  # a ControlLaw that is not one of the built-ins
        def __init__(self, law):
            self.law, self.integral_limit, self.last_clipped = law, law.integral_limit, law.last_clipped

        def reset(self):
            self.law.reset()

        def set_params(self, params):
            pass

        def accel(self, *args, **kw):
            return 2.0 * self.law.accel(*args, **kw)

    fc.pos_law = Doubled(fc.pos_law)
    fc._compiled_cfg()
    assert fc._kcfg is None
    est, joints, ref = _random_tick(np.random.default_rng(0), 1)
    ref = ref._replace(pos=est.pose[0:3] + 0.01)  # small error: no limit hides the doubling
    out = fc.update(0, est, joints, ref)
    plain = FlightController(ControlConfig(), MODEL).update(0, est, joints, ref)
    assert not np.allclose(out.expected_accel[0:3], plain.expected_accel[0:3])
    np.testing.assert_allclose(out.expected_accel[0:3], 2.0 * plain.expected_accel[0:3], rtol=1e-12)


def test_checked_commands_are_control_steps_clamp_and_finiteness_test():
    """``kernels.checked_commands``: the motor commands as ControlStep clamps them
    (np.minimum(np.maximum(c, 0), 1), signed zeros included) and its finiteness test (Python's sum)."""
    rng = np.random.default_rng(5)
    specials = [-0.0, 0.0, -1e-300, 1.0, 1.0 + 1e-16, 2.5, -3.0, math.nan, math.inf, -math.inf, 1e308]
    for k in range(2000):
        out = rng.normal(0.5, 0.6, kernels.FLIGHT_OUT)
        for _ in range(k % 4):
            out[rng.choice([0, 1, 2, 3, 11, 12, 13, 14, 15, 16])] = specials[rng.integers(len(specials))]
        motors, finite = kernels.checked_commands(out)
        raw, accel = out[0:4], out[11:17]
        assert finite == math.isfinite(sum(raw.tolist()) + sum(accel.tolist()))
        if finite:
            expected = np.minimum(np.maximum(raw, 0.0), 1.0)
            assert motors.tobytes() == expected.tobytes()  # bit for bit, the sign of a zero too


def test_commanded_tick_is_the_tick_and_its_check():
    fc = FlightController(ControlConfig(), MODEL)
    twin = FlightController(ControlConfig(), MODEL)
    rng = np.random.default_rng(9)
    for k in range(50):
        est, joints, ref = _random_tick(rng, k)
        out, finite = fc.commanded_tick(k * 10_000, est.pose, est.rates, joints, ref)
        expected = twin.tick(k * 10_000, est.pose, est.rates, joints, ref)
        assert out[4:].tobytes() == expected[4:].tobytes() and finite
        assert out[0:4].tobytes() == np.minimum(np.maximum(expected[0:4], 0.0), 1.0).tobytes()


def test_joint_law_takes_the_vehicle_state_as_tuples_arrays_or_lists():
    """The codec's tuples go to the compiled tick as they are; arrays and lists are taken too: the
    same torques and law state, bit for bit."""
    kinds = (lambda v: tuple(float(x) for x in v), tuple, np.array, list)
    laws = [JointController(dataclasses.replace(ControlConfig(), joint_feedforward="full"), MODEL) for _ in kinds]
    rng = np.random.default_rng(21)
    for k in range(100):
        arm = codec.ArmState(k * 10_000, *rng.uniform(-1.0, 1.0, 2), *rng.normal(0.0, 1.0, 2), 0.0, 0.0)
        sp = codec.ArmSetpoint(k * 10_000, *rng.uniform(-1.0, 1.0, 2), *rng.normal(0.0, 1.0, 4))
        pose, rates, accel = rng.normal(0.0, 0.3, 6), rng.normal(0.0, 0.5, 6), rng.normal(0.0, 3.0, 6)
        taus = [law.update(k * 10_000, arm, codec.VehicleState(k * 10_000, kind(pose), kind(rates), kind(accel)), sp)
                for kind, law in zip(kinds, laws)]
        assert all(t == taus[0] for t in taus)
        assert all(law.law.integral.tobytes() == laws[0].law.integral.tobytes() for law in laws)

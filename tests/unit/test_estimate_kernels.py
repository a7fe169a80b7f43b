"""The compiled ODOMETRY (``sensors.odometry_kernel``) and estimate (``estimator.estimate_kernel``)
give the bits of the frame functions they stand for (``uam_sitl.contracts.frames``), on random
states and on the ground (roll = pitch = 0 exactly), from float32 and float64 input."""

import math

import numpy as np
import pytest

from uam_sitl.contracts import frames
from uam_sitl.contracts.linalg import matvec
from uam_sitl.control.estimator import estimate_from_odometry, estimate_kernel
from uam_sitl.plant.sensors import Odometry, odometry_from_state
from uam_sitl.plant.state import PlantState


def _reference_odometry(q, dq):
    """ODOMETRY by the frame functions, step by step."""
    euler_ned = frames.euler_ned_from_model(q[3:6])
    quat = frames.quaternion_from_euler(*euler_ned)
    omega_flu = matvec(frames.euler_rates_to_body_rates_matrix(q[3], q[4]), np.ascontiguousarray(dq[3:6]))
    f32 = np.float32
    return (frames.vec_ned_from_model(q[0:3]).astype(f32), quat.astype(f32),
            frames.vec_ned_from_model(dq[0:3]).astype(f32), frames.vec_ned_from_model(omega_flu).astype(f32))


def _reference_estimate(odo: Odometry):
    pos = frames.vec_model_from_ned(np.asarray(odo.position_ned, dtype=float))
    vel = frames.vec_model_from_ned(np.asarray(odo.velocity_ned, dtype=float))
    euler = frames.euler_model_from_ned(frames.euler_from_quaternion(np.asarray(odo.q_ned_frd, dtype=float)))
    p, q, r = frames.vec_model_from_ned(np.asarray(odo.rates_frd, dtype=float))
    sf, cf = math.sin(euler[0]), math.cos(euler[0])
    a = q * sf + r * cf
    rates = np.array([p + a * math.tan(euler[1]), q * cf - r * sf, a / math.cos(euler[1])])
    return np.concatenate([pos, euler]), np.concatenate([vel, rates])


def _states(n):
    rng = np.random.default_rng(11)
    for i in range(n):
        q = np.concatenate([rng.normal(0, 5, 3), rng.uniform(-1.4, 1.4, 2), rng.uniform(-7, 7, 1), rng.normal(0, 1, 2)])
        dq = rng.normal(0, 2, 8) * 10.0 ** rng.uniform(-4, 1)
        if i % 3 == 0:  # on the ground: level, only yaw and the joints move
            q[3:5] = 0.0
            dq[3:5] = 0.0
            q[5] *= 1e-5
        yield PlantState(i, q, dq, np.zeros(8), np.zeros(4), np.zeros(4), np.zeros(2), np.zeros(8), False, 0)


def test_odometry_and_estimate_are_the_bits_of_the_frame_functions():
    for st in _states(6000):
        odo = odometry_from_state(st)
        ref = _reference_odometry(st.q, st.dq)
        for got, want in zip((odo.position_ned, odo.q_ned_frd, odo.velocity_ned, odo.rates_frd), ref):
            assert got.dtype == np.float32
            np.testing.assert_array_equal(got, want)
        pose_ref, rates_ref = _reference_estimate(odo)
        est = estimate_from_odometry(odo)
        np.testing.assert_array_equal(est.pose, pose_ref)
        np.testing.assert_array_equal(est.rates, rates_ref)
        # the packed float32 array straight in (the in-process path) gives the same bits
        packed = np.concatenate((odo.position_ned, odo.q_ned_frd, odo.velocity_ned, odo.rates_frd))
        pose, rates = estimate_kernel(packed)
        np.testing.assert_array_equal(pose, pose_ref)
        np.testing.assert_array_equal(rates, rates_ref)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_an_odometry_from_the_link_gives_the_reference_estimate(dtype):
    odo = Odometry(5, np.array([1.0, -2.0, -0.5], dtype), np.array([0.99, 0.01, -0.1, 0.05], dtype),
                   np.array([0.1, 0.2, -0.3], dtype), np.array([0.01, -0.02, 0.3], dtype))
    pose_ref, rates_ref = _reference_estimate(odo)
    est = estimate_from_odometry(odo)
    assert est.time_us == 5
    np.testing.assert_array_equal(est.pose, pose_ref)
    np.testing.assert_array_equal(est.rates, rates_ref)

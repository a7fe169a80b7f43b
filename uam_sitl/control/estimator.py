"""State estimate from the plant's full-precision ODOMETRY (the default state source).

Frames: the estimate is in the model frame (world NWU z-up, ZYX Euler) that the controllers use;
the conversion from NED/FRD happens here and in ``uam_sitl.contracts.frames`` only.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from uam_sitl.plant.sensors import Odometry, odometry_kernel


class Estimate(NamedTuple):
    """Vehicle estimate at ``time_us``: pose [x, y, z, phi, theta, psi] and its time derivative
    (Euler-angle rates), model frame, float64 (a NamedTuple: one is built every step)."""

    time_us: int
    pose: np.ndarray
    rates: np.ndarray


@njit(cache=True)
def estimate_kernel(odo):
    """(pose (6,), rates (6,)) model frame of ODOMETRY packed as ``sensors.odometry_kernel`` packs it
    (position_ned, q_ned_frd [w, x, y, z], velocity_ned, rates_frd; any float dtype, widened to
    float64 first: numba's arithmetic on float32 elements is not the float64 of the Python path).

    The arithmetic of ``frames.vec_model_from_ned``, ``frames.euler_from_quaternion`` and
    ``frames.euler_model_from_ned`` in their order (the same bits). Euler-angle rates = W^-1 omega_flu
    (W = frames.euler_rates_to_body_rates_matrix) in closed form.
    """
    o = odo.astype(np.float64)
    pose = np.empty(6)
    rates = np.empty(6)
    pose[0], pose[1], pose[2] = o[0] * 1.0, o[1] * -1.0, o[2] * -1.0
    rates[0], rates[1], rates[2] = o[7] * 1.0, o[8] * -1.0, o[9] * -1.0
    w, x, y, z = o[3], o[4], o[5], o[6]
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    phi, theta = roll, -pitch
    pose[3], pose[4], pose[5] = phi, theta, -yaw
    p, q, r = o[10] * 1.0, o[11] * -1.0, o[12] * -1.0
    sf, cf = math.sin(phi), math.cos(phi)
    a = q * sf + r * cf
    rates[3] = p + a * math.tan(theta)
    rates[4] = q * cf - r * sf
    rates[5] = a / math.cos(theta)
    return pose, rates


@njit(cache=True)
def exact_estimate_kernel(q, dq):
    """(pose, rates) of the exact ODOMETRY of model-frame q, dq (8,): ``estimate_kernel`` of
    ``sensors.odometry_kernel`` (the float32 ODOMETRY between them kept), one compiled call for the
    in-process loop."""
    return estimate_kernel(odometry_kernel(q, dq))


def estimate_from_odometry(odo: Odometry) -> Estimate:
    """The model-frame estimate of ``odo`` (one compiled call)."""
    packed = np.concatenate((odo.position_ned, odo.q_ned_frd, odo.velocity_ned, odo.rates_frd))
    pose, rates = estimate_kernel(packed)
    return Estimate(odo.time_us, pose, rates)

"""State estimate from the plant's full-precision ODOMETRY (the default state source).

Frames: the estimate is in the model frame (world NWU z-up, ZYX Euler) that the controllers use;
the conversion from NED/FRD happens here and in ``uam_sitl.frames`` only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uam_sitl import frames
from uam_sitl.sensors import Odometry


@dataclass(frozen=True)
class Estimate:
    """Vehicle estimate at ``time_us``: pose [x, y, z, phi, theta, psi] and its time derivative
    (Euler-angle rates), model frame, float64."""

    time_us: int
    pose: np.ndarray
    rates: np.ndarray


def estimate_from_odometry(odo: Odometry) -> Estimate:
    pos = frames.vec_model_from_ned(np.asarray(odo.position_ned, dtype=float))
    vel = frames.vec_model_from_ned(np.asarray(odo.velocity_ned, dtype=float))
    euler = frames.euler_model_from_ned(frames.euler_from_quaternion(np.asarray(odo.q_ned_frd, dtype=float)))
    omega_flu = frames.vec_model_from_ned(np.asarray(odo.rates_frd, dtype=float))
    W = frames.euler_rates_to_body_rates_matrix(euler[0], euler[1])
    euler_rates = np.linalg.solve(W, omega_flu)
    return Estimate(odo.time_us, np.concatenate([pos, euler]), np.concatenate([vel, euler_rates]))

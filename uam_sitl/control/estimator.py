"""State estimate from the plant's full-precision ODOMETRY (the default state source).

Frames: the estimate is in the model frame (world NWU z-up, ZYX Euler) that the controllers use;
the conversion from NED/FRD happens here and in ``uam_sitl.contracts.frames`` only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uam_sitl.contracts import frames
from uam_sitl.plant.sensors import Odometry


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
    p, q, r = frames.vec_model_from_ned(np.asarray(odo.rates_frd, dtype=float))
    # Euler-angle rates = W^-1 omega_flu (W = frames.euler_rates_to_body_rates_matrix), in closed form:
    # the same numbers as np.linalg.solve(W, omega) at a third of the cost (the autopilot's hot path)
    sf, cf = math.sin(euler[0]), math.cos(euler[0])
    a = q * sf + r * cf
    euler_rates = np.array([p + a * math.tan(euler[1]), q * cf - r * sf, a / math.cos(euler[1])])
    return Estimate(odo.time_us, np.concatenate([pos, euler]), np.concatenate([vel, euler_rates]))

"""What the plant's sensors report, as pure functions of the plant state (no MAVLink, no sockets).

``odometry_from_state`` is the full-precision pose feed (MAVLink ODOMETRY, float32 fields, NED/FRD,
like a motion-capture system). The in-process reproduction passes its state through exactly this
function and the autopilot's ``estimate_from_odometry``, so SITL and in-process see the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import frames
from .state import PlantState


@dataclass(frozen=True)
class Odometry:
    """Ground-truth pose and twist as MAVLink ODOMETRY carries them (float32).

    position_ned: m, world NED. q_ned_frd: [w, x, y, z] body FRD -> world NED.
    velocity_ned: m/s, world NED (ODOMETRY velocity_frame = MAV_FRAME_LOCAL_NED).
    rates_frd: body angular rates (rad/s), FRD.
    """

    time_us: int
    position_ned: np.ndarray
    q_ned_frd: np.ndarray
    velocity_ned: np.ndarray
    rates_frd: np.ndarray


def odometry_from_state(state: PlantState) -> Odometry:
    q, dq = state.q, state.dq
    euler_ned = frames.euler_ned_from_model(q[3:6])
    quat = frames.quaternion_from_euler(*euler_ned)
    omega_flu = frames.euler_rates_to_body_rates_matrix(q[3], q[4]) @ dq[3:6]
    f32 = np.float32
    return Odometry(
        time_us=state.time_us,
        position_ned=frames.vec_ned_from_model(q[0:3]).astype(f32),
        q_ned_frd=quat.astype(f32),
        velocity_ned=frames.vec_ned_from_model(dq[0:3]).astype(f32),
        rates_frd=frames.vec_ned_from_model(omega_flu).astype(f32),
    )

"""The plant's state snapshot: the one data type that crosses from the physics to its users."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class PlantState(NamedTuple):
    """The vehicle at sim time ``time_us`` (model frame: world NWU z-up, body FLU; see frames.py).

    A NamedTuple (immutable like a frozen dataclass): the plant builds one every step, and a frozen
    dataclass of ten fields takes about 1 us more.

    q:   generalised coordinates [x, y, z, phi, theta, psi, q1, q2]   (m, rad)
    dq:  their time derivatives                                        (m/s, rad/s; Euler rates)
    ddq: their second derivatives at the start of the step             (m/s^2, rad/s^2)
    rotor_speed:  rotor angular speeds, PX4 quad-X order               (rad/s)
    rotor_thrust: rotor thrusts, same order                            (N)
    joint_torque: joint motor torques actually applied (after limits)  (N m)
    disturbance:  the generalised disturbance force acting             (N, N m; 8-vector like q)
    on_ground:    resting on the ground (contact active)
    airborne_since_us: sim time of the first lift-off, None before it
    crashed:      the vehicle crashed and rests on the ground, its motors stopped (plant.py, "Crash")
    """

    time_us: int
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    rotor_speed: np.ndarray
    rotor_thrust: np.ndarray
    joint_torque: np.ndarray
    disturbance: np.ndarray
    on_ground: bool
    airborne_since_us: int | None = None
    crashed: bool = False

"""The setpoint path: raw targets -> shaped references, the same objects in-process and in the autopilot.

``SetpointPath`` shapes the vehicle's [x, y, z, yaw] and the joints' [q1, q2] with
``uam_sitl.control.shaping.Shaper`` (minimum-jerk of ``shaping_s`` seconds, raw steps with 0) and
hands the flight controller a ``FlightReference`` in the model frame (world NWU z-up, ZYX yaw; see
``uam_sitl.contracts.frames``). Raw targets come in the frame MAVLink uses (NED, yaw clockwise from north) and
are converted here with ``uam_sitl.contracts.frames`` only.

DO_SET_ACTUATOR carries joint targets normalised to -1..1 over each joint's range, as float32:
``normalise_joint`` / ``denormalise_joint`` are that mapping (n = -1 -> lo, +1 -> hi), so a target
that went through a mission arrives with exactly the float32 rounding it has in SITL.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from uam_sitl.contracts import codec, frames

from uam_sitl.control.shaping import Shaper


class FlightReference(NamedTuple):
    """What the flight controller tracks at one tick, model frame (world NWU z-up); a NamedTuple (one
    is built every tick, at a third of a frozen dataclass's cost).

    pos, vel, acc: (3,) m, m/s, m/s^2. yaw, yaw_rate, yaw_acc: rad, rad/s, rad/s^2 (ZYX psi, NWU).
    joint_acc: (2,) expected joint accelerations (rad/s^2), the coupling feed-forward of the position
    and attitude loops.
    """

    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    yaw: float
    yaw_rate: float = 0.0
    yaw_acc: float = 0.0
    joint_acc: np.ndarray | None = None


def normalise_joint(q: float, lo: float, hi: float) -> float:
    """Joint angle (rad) -> DO_SET_ACTUATOR value in -1..1 over [lo, hi], rounded to float32."""
    return float(np.float32(2.0 * (q - lo) / (hi - lo) - 1.0))


def denormalise_joint(n: float, lo: float, hi: float) -> float:
    """DO_SET_ACTUATOR value (float32 in -1..1; NaN = leave the joint) -> joint angle (rad)."""
    n = float(np.float32(n))
    if math.isnan(n):
        return math.nan
    return lo + (n + 1.0) * 0.5 * (hi - lo)


class SetpointPath:
    """Shaped references of the vehicle (x, y, z, yaw: model frame) and of the joints (q1, q2).

    ``initial``: the model-frame [x, y, z, yaw] the path rests at; ``joints``: the initial [q1, q2].
    """

    def __init__(self, shaping_s: float, initial=(0.0, 0.0, 0.0, 0.0), joints=(0.0, 0.0)):
        self.vehicle = Shaper(4, shaping_s, initial)
        self.joints = Shaper(2, shaping_s, joints)
        # ``references`` at rest (no transition running): (key, FlightReference, the joints' setpoint
        # values); the key is the shapers and their ``changes``, so a new target or a reset misses it
        self._at_rest: tuple | None = None

    def set_duration(self, shaping_s: float) -> None:
        """Change the shaping time of the next transitions."""
        self.vehicle.set_duration(shaping_s)
        self.joints.set_duration(shaping_s)

    def reset(self, initial, joints) -> None:
        """Rest at model-frame [x, y, z, yaw] ``initial`` and joints ``joints``."""
        self.vehicle.reset(initial)
        self.joints.reset(joints)

    def set_vehicle_target_ned(self, t_us: int, north: float, east: float, down: float, yaw_ned: float) -> None:
        """Raw vehicle target from ``t_us`` (NED m, yaw rad clockwise from north; NaN = keep)."""
        pos = frames.vec_model_from_ned([north, east, down])
        yaw = -yaw_ned  # psi_nwu = -psi_ned (uam_sitl.contracts.frames.euler_model_from_ned)
        if math.isfinite(yaw):
            # the shaper does not wrap angles: take the target nearest to the current one
            cur = self.vehicle.target[3]
            yaw = cur + frames.wrap_pi(yaw - cur)
        self.vehicle.set_target(t_us, np.array([pos[0], pos[1], pos[2], yaw]))

    def set_joint_targets(self, t_us: int, q1: float, q2: float) -> None:
        """Raw joint targets (rad) from ``t_us``; NaN leaves a joint as it is."""
        self.joints.set_target(t_us, np.array([q1, q2], dtype=float))

    def flight_reference(self, t_us: int) -> FlightReference:
        """The vehicle reference (and the joints' expected acceleration) at ``t_us``."""
        p, v, a = self.vehicle.sample(t_us)
        _qj, _dqj, ddqj = self.joints.sample(t_us)
        return FlightReference(p[0:3], v[0:3], a[0:3], float(p[3]), float(v[3]), float(a[3]), ddqj)

    def references(self, t_us: int) -> tuple[FlightReference, codec.ArmSetpoint]:
        """``flight_reference(t_us)`` and ``arm_setpoint(t_us)`` of one tick, each shaper sampled once.

        While both shapers rest on their targets the samples do not change: the FlightReference of
        the first tick at rest is handed out again (its arrays are read, never written, by its users)."""
        veh, jts = self.vehicle, self.joints
        at_rest = t_us >= veh.idle_from_us and t_us >= jts.idle_from_us
        if at_rest:
            cached = self._at_rest
            if cached is not None and cached[0] == (veh, veh.changes, jts, jts.changes):
                return cached[1], codec.ArmSetpoint(t_us, *cached[2])
        p, v, a = veh.sample(t_us)
        q, dq, ddq = jts.sample(t_us)
        ref = FlightReference(p[0:3], v[0:3], a[0:3], float(p[3]), float(v[3]), float(a[3]), ddq)
        joints = (float(q[0]), float(q[1]), float(dq[0]), float(dq[1]), float(ddq[0]), float(ddq[1]))
        if at_rest:
            self._at_rest = ((veh, veh.changes, jts, jts.changes), ref, joints)
        return ref, codec.ArmSetpoint(t_us, *joints)

    def arm_setpoint(self, t_us: int) -> codec.ArmSetpoint:
        """The joints' shaped reference at ``t_us`` as published on ``uam/S/arm/setpoint``."""
        q, dq, ddq = self.joints.sample(t_us)
        return codec.ArmSetpoint(t_us, float(q[0]), float(q[1]), float(dq[0]), float(dq[1]),
                                 float(ddq[0]), float(ddq[1]))

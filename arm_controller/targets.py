"""Joint targets of the arm controller: pure functions, no I/O.

A setpoint (``uam_sitl.contracts.codec.ArmSetpoint``) updates the joint targets: a NaN angle leaves that joint's
target as it is, an angle outside the configured joint range is clamped to it. Angles in rad, rates in
rad/s, accelerations in rad/s^2, joint coordinates q1, q2 of the model (docs/MODEL.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from uam_sitl.contracts.codec import ArmSetpoint

from .config import ArmConfig


@dataclass(frozen=True)
class JointTargets:
    """What the joint law tracks: angles (rad) and their feed-forward rates / accelerations."""

    q1: float = 0.0
    q2: float = 0.0
    dq1: float = 0.0
    dq2: float = 0.0
    ddq1: float = 0.0
    ddq2: float = 0.0

    def as_setpoint(self, time_us: int) -> ArmSetpoint:
        return ArmSetpoint(time_us, self.q1, self.q2, self.dq1, self.dq2, self.ddq1, self.ddq2)


def clamp(value: float, lo: float, hi: float) -> float:
    return lo if value < lo else hi if value > hi else value


def apply_setpoint(current: JointTargets, sp: ArmSetpoint, cfg: ArmConfig) -> tuple[JointTargets, list[str]]:
    """The targets after setpoint ``sp``, and the names of the joints whose target was clamped.

    Per joint: NaN keeps the current target and stops its feed-forward; a target outside
    ``[q*_min, q*_max]`` is clamped and its feed-forward dropped (the joint stops at the limit).
    """
    out = {}
    clamped: list[str] = []
    for j, lo, hi, q, dq, ddq, q_old in (
        (1, cfg.q1_min, cfg.q1_max, sp.q1, sp.dq1, sp.ddq1, current.q1),
        (2, cfg.q2_min, cfg.q2_max, sp.q2, sp.dq2, sp.ddq2, current.q2),
    ):
        if math.isnan(q):
            out[j] = (q_old, 0.0, 0.0)
            continue
        qc = clamp(q, lo, hi)
        if qc != q:
            clamped.append(f"q{j}")
            out[j] = (qc, 0.0, 0.0)
        else:
            out[j] = (q, dq, ddq)
    return JointTargets(out[1][0], out[2][0], out[1][1], out[2][1], out[1][2], out[2][2]), clamped

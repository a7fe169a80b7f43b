"""The arm's joint targets (DO_SET_ACTUATOR, mission actuator items), frozen while the arm controller is lost.

A joint command that is accepted is applied, or the operator is told why not: refused (False) while
the targets are frozen, and kept with a WARNING while no arm controller is alive (the autopilot
publishes the targets again every second, so one that comes applies them).
"""

from __future__ import annotations

from typing import Callable

from uam_sitl.control.reference import denormalise_joint

from ..events import SEV_WARNING


class ArmJoints:
    """``frozen``: the arm controller was lost in flight; joint targets are refused until it is back.
    ``arm_alive()``: whether an arm controller is alive now (answers in lockstep, token there)."""

    def __init__(self, ctx, arm_alive: Callable[[], bool] = lambda: True) -> None:
        self._ctx = ctx
        self._arm_alive = arm_alive
        self.frozen = False

    def set_normalised(self, t_us: int, p1: float, p2: float, source: str) -> bool:
        """Joint targets from -1..1 over ARM_Q1/Q2_MIN..MAX (NaN: leave); False (and a warning naming
        ``source``) when frozen."""
        ctx = self._ctx
        if self.frozen:
            ctx.events.text(SEV_WARNING, f"arm targets frozen ({source}): arm controller lost")
            return False
        q1 = denormalise_joint(p1, ctx.param("ARM_Q1_MIN"), ctx.param("ARM_Q1_MAX"))
        q2 = denormalise_joint(p2, ctx.param("ARM_Q2_MIN"), ctx.param("ARM_Q2_MAX"))
        ctx.path.set_joints(t_us, q1, q2)
        if not self._arm_alive():
            ctx.events.text(SEV_WARNING, f"arm targets kept ({source}): no arm controller alive to apply them")
        return True

    def freeze(self, t_us: int) -> None:
        """Hold the joints where their shaped reference is at ``t_us``; refuse new targets."""
        self.frozen = True
        self._ctx.path.freeze_joints(t_us)

    def thaw(self) -> None:
        self.frozen = False

"""The arm's joint targets (DO_SET_ACTUATOR, mission actuator items), frozen while the arm controller is lost."""

from __future__ import annotations

from uam_sitl.control.reference import denormalise_joint

from ..events import SEV_WARNING


class ArmJoints:
    """``frozen``: the arm controller was lost in flight; joint targets are refused until it is back."""

    def __init__(self, ctx) -> None:
        self._ctx = ctx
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
        return True

    def freeze(self, t_us: int) -> None:
        """Hold the joints where their shaped reference is at ``t_us``; refuse new targets."""
        self.frozen = True
        self._ctx.path.freeze_joints(t_us)

    def thaw(self) -> None:
        self.frozen = False

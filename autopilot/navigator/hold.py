"""Hold (POSCTL, AUTO.LOITER): stay where the mode started; on the ground, stay on the ground."""

from __future__ import annotations

import math


def hold_here(ctx, t_us: int) -> None:
    """Target the vehicle's position (``ctx``: :class:`~autopilot.navigator.context.NavContext`), keep the yaw target."""
    if ctx.landed:
        ctx.path.set_position(t_us, ctx.on_ground_here(), math.nan)
    else:
        ctx.path.set_position(t_us, ctx.pos_ned, math.nan)

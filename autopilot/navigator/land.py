"""Land (AUTO.LAND, the end of RTL, a mission's land item): descend at the landing speed to the ground.

Phases: ``approach`` (fly above the landing point first), ``descend`` (the position target sinks at
``land_speed_mps``, clamped ``land_target_below_m`` below the ground), ``down`` (landed: the target
rests on the ground); "" when not landing.
"""

from __future__ import annotations

import math

APPROACH = "approach"
DESCEND = "descend"
DOWN = "down"


class LandMode:
    def __init__(self, ctx) -> None:
        self._ctx = ctx
        self.phase = ""
        self._xy = (0.0, 0.0)  # landing point of an approach (NED m)

    @property
    def active(self) -> bool:
        return self.phase in (APPROACH, DESCEND, DOWN)

    def reset(self) -> None:
        self.phase = ""

    def start(self, t_us: int, pos_ned=None) -> None:
        """Land here, or at ``pos_ned``'s north/east (NED m; NaN: here) after flying above it."""
        ctx = self._ctx
        self.phase = DESCEND
        if pos_ned is not None and math.isfinite(pos_ned[0]) and not ctx.landed:
            self.phase = APPROACH
            self._xy = (float(pos_ned[0]), float(pos_ned[1]))
            ctx.path.set_position(t_us, (pos_ned[0], pos_ned[1], ctx.pos_ned[2]), math.nan)
            return
        if ctx.landed:
            self.phase = DOWN
            ctx.path.set_position(t_us, ctx.on_ground_here(), math.nan)
            return
        ctx.path.set_velocity(t_us, (0.0, 0.0, ctx.config.land_speed_mps))

    def start_descent(self, t_us: int) -> None:
        """Land here, the descent judging touchdown from now on (also where the detector says landed already)."""
        self.start(t_us)
        self.phase = DESCEND

    def tick(self, t_us: int) -> None:
        ctx = self._ctx
        if self.phase == APPROACH:
            if ctx.reference_at(self._xy) and ctx.settled_at(self._xy):
                self.phase = DESCEND
                ctx.path.set_velocity(t_us, (0.0, 0.0, ctx.config.land_speed_mps))
            return
        if self.phase == DESCEND:
            tgt, _yaw = ctx.path.target_ned()
            floor = ctx.ground_down + ctx.config.land_target_below_m
            if tgt[2] >= floor:
                ctx.path.set_position(t_us, (tgt[0], tgt[1], floor), math.nan)
            if ctx.landed:
                self.phase = DOWN
                ctx.path.set_position(t_us, ctx.on_ground_here(), math.nan)

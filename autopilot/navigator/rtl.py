"""Return to launch (AUTO.RTL): climb to RTL_RETURN_ALT (or stay higher), cruise to above home, land.

Phases: ``climb``, ``return`` (cruise at ``cruise_speed_mps``, then a shaped step onto home),
``landing`` (the land behaviour, from home itself), ``on_ground`` (started landed: nothing to do).
"""

from __future__ import annotations

import math

import numpy as np

CLIMB = "climb"
RETURN = "return"
LANDING = "landing"
ON_GROUND = "on_ground"


class RtlMode:
    """``land``: the navigator's :class:`~autopilot.navigator.land.LandMode`, which lands at the end."""

    def __init__(self, ctx, land) -> None:
        self._ctx = ctx
        self._land = land
        self.phase = ""
        self._alt_m = 0.0  # return height above home (m)

    def reset(self) -> None:
        self.phase = ""

    def start(self, t_us: int) -> None:
        ctx = self._ctx
        self._land.reset()
        if ctx.landed:
            ctx.path.set_position(t_us, ctx.on_ground_here(), math.nan)
            self.phase = ON_GROUND
            return
        self._alt_m = max(ctx.param("RTL_RETURN_ALT"), ctx.alt)
        self.phase = CLIMB
        ctx.path.set_position(t_us, (ctx.pos_ned[0], ctx.pos_ned[1], ctx.home_ned[2] - self._alt_m), math.nan)

    def tick(self, t_us: int) -> None:
        ctx = self._ctx
        if self.phase == CLIMB and abs(ctx.alt - self._alt_m) <= ctx.config.takeoff_tolerance_m * 2:
            self.phase = RETURN
        if self.phase == RETURN:
            home = (ctx.home_ned[0], ctx.home_ned[1], ctx.home_ned[2] - self._alt_m)
            # descend from the home position itself: the shaped reference has arrived there and the
            # vehicle has settled (a vehicle swinging ahead of its reference would land off home)
            if self._cruise_to(t_us, home) and ctx.reference_at(home[:2]) and ctx.settled_at(home[:2]):
                self._land.start_descent(t_us)
                self.phase = LANDING
        if self.phase == LANDING:
            self._land.tick(t_us)

    def _cruise_to(self, t_us: int, target_ned) -> bool:
        """Move the reference towards ``target_ned`` at the cruise speed, then a shaped step onto it;
        True once the reference is on the target."""
        ctx = self._ctx
        tgt, _ = ctx.path.target_ned()
        target = np.asarray(target_ned, dtype=float)
        delta = target - tgt
        dist = float(np.linalg.norm(delta))
        if dist <= 1e-9:
            return True
        if dist > ctx.config.cruise_capture_m:
            ctx.path.set_velocity(t_us, delta / dist * ctx.config.cruise_speed_mps)
            return False
        ctx.path.set_position(t_us, target, math.nan)
        return True

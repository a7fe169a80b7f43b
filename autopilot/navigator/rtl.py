"""Return to launch (AUTO.RTL): climb to RTL_RETURN_ALT (or stay higher), cruise to above the
destination, land. The destination is PX4's closest safe point: home, or a rally point
(``autopilot.geofence.RallyStore``) when one is closer to the vehicle (horizontally) than home.

Phases: ``climb``, ``return`` (cruise at ``cruise_speed_mps``, then a shaped transition onto home),
``landing`` (the land behaviour, from home itself), ``on_ground`` (started landed: nothing to do).
"""

from __future__ import annotations

import math

from .reposition import cruise_to

CLIMB = "climb"
RETURN = "return"
LANDING = "landing"
ON_GROUND = "on_ground"


class RtlMode:
    """``land``: the navigator's :class:`~autopilot.navigator.land.LandMode`, which lands at the end."""

    def __init__(self, ctx, land, rally=None) -> None:
        self._ctx = ctx
        self._land = land
        self._rally = rally
        self.phase = ""
        self._alt_m = 0.0  # return height above home (m)
        self.destination_ne = (0.0, 0.0)  # where it lands (NED m)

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
        self.destination_ne = self._closest_safe_point()
        self.phase = CLIMB
        ctx.path.set_position(t_us, (ctx.pos_ned[0], ctx.pos_ned[1], ctx.home_ned[2] - self._alt_m), math.nan)

    def tick(self, t_us: int) -> None:
        ctx = self._ctx
        # the return starts once the climb's reference has arrived: starting it while the reference
        # still climbs would carry that climb into the cruise (its velocity has no step) past the altitude
        if (self.phase == CLIMB and abs(ctx.alt - self._alt_m) <= ctx.config.takeoff_tolerance_m * 2
                and ctx.path.at_rest(t_us)):
            self.phase = RETURN
        if self.phase == RETURN:
            home = (self.destination_ne[0], self.destination_ne[1], ctx.home_ned[2] - self._alt_m)
            # descend from the home position itself: the shaped reference has arrived there and the
            # vehicle has settled (a vehicle swinging ahead of its reference would land off home)
            if self._cruise_to(t_us, home) and ctx.reference_at(home[:2]) and ctx.settled_at(home[:2]):
                self._land.start_descent(t_us)
                self.phase = LANDING
        if self.phase == LANDING:
            self._land.tick(t_us)

    def _closest_safe_point(self) -> tuple:
        """Home or the closest rally point, whichever is nearer the vehicle horizontally (NED m)."""
        ctx = self._ctx
        pos = ctx.pos_ned
        best = (ctx.home_ned[0], ctx.home_ned[1])
        best_d = math.hypot(best[0] - pos[0], best[1] - pos[1])
        for point in (self._rally.points_ned if self._rally is not None else ()):
            d = math.hypot(point[0] - pos[0], point[1] - pos[1])
            if d < best_d:
                best, best_d = (float(point[0]), float(point[1])), d
        return best

    def _cruise_to(self, t_us: int, target_ned) -> bool:
        """Move the reference towards ``target_ned`` at the configured cruise speed, then a shaped transition
        onto it; True once the reference is on the target."""
        return cruise_to(self._ctx, t_us, target_ned, self._ctx.config.cruise_speed_mps)

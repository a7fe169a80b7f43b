"""Takeoff (AUTO.TAKEOFF): climb straight up to a height above home; done within the tolerance."""

from __future__ import annotations

import math


class TakeoffMode:
    """``alt_m``: the target height above home (m) of the takeoff under way (or the last one)."""

    def __init__(self, ctx) -> None:
        self._ctx = ctx
        self.alt_m = 0.0
        self._queued: tuple[float, float] | None = None  # (alt m, yaw rad NED) of a takeoff before the arming tick

    def queue(self, alt_m: float, yaw_ned: float) -> None:
        """A takeoff asked for between arming and the arming tick: flown when the mode's behaviour starts."""
        self.alt_m = alt_m
        self._queued = (alt_m, yaw_ned)

    def enter(self, t_us: int) -> None:
        """Start the queued takeoff, or one to MIS_TAKEOFF_ALT keeping the heading."""
        alt, yaw = self._queued or (self._ctx.param("MIS_TAKEOFF_ALT"), math.nan)
        self._queued = None
        self.start(t_us, alt, yaw)

    def start(self, t_us: int, alt_m: float, yaw_ned: float) -> None:
        """Climb to ``alt_m`` above home over the vehicle, turning to ``yaw_ned`` (rad; NaN: keep)."""
        ctx = self._ctx
        self.alt_m = alt_m
        ctx.path.set_position(t_us, (ctx.pos_ned[0], ctx.pos_ned[1], ctx.home_ned[2] - alt_m), yaw_ned)

    def reached(self) -> bool:
        """The vehicle is at the takeoff height (within ``takeoff_tolerance_m``)."""
        return abs(self._ctx.alt - self.alt_m) <= self._ctx.config.takeoff_tolerance_m

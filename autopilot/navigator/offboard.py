"""Offboard (OFFBOARD): fly the SET_POSITION_TARGET_LOCAL_NED stream of a companion / MAVSDK.

Setpoints are decoded against the vehicle's position and yaw (``autopilot.setpoints.decode_offboard``)
when they arrive; the newest is flown while the mode is on (position, velocity, yaw or yaw rate).
"""

from __future__ import annotations

import logging
import math

from ..commander.rules import offboard_stream_ok
from ..events import SEV_WARNING
from ..requests import as_float
from ..setpoints import PositionTarget, SetpointError, decode_offboard

log = logging.getLogger(__name__)

REJECT_TEXT_US = 1_000_000  # at most one operator text per second (sim time) about rejected setpoints


class OffboardMode:
    """``times_us``: sim times of the last (up to 5) accepted setpoints, oldest first; ``last``: the
    newest accepted :class:`~autopilot.setpoints.PositionTarget` (NED)."""

    def __init__(self, ctx) -> None:
        self._ctx = ctx
        self.times_us: list[int] = []
        self.last: PositionTarget | None = None
        self._reject_text_us: int | None = None
        self.counters = {"offboard_setpoints": 0, "offboard_rejected": 0}

    def receive(self, t_us: int, frame, type_mask, pos, vel, acc, yaw, yaw_rate) -> PositionTarget | None:
        """Decode one SET_POSITION_TARGET_LOCAL_NED (NED, m, m/s, rad) at sim time ``t_us``; None when
        rejected (counted, logged)."""
        ctx, cfg = self._ctx, self._ctx.config
        try:
            sp = decode_offboard(int(frame), int(type_mask), pos, vel, acc, as_float(yaw), as_float(yaw_rate),
                                 ctx.pos_ned, ctx.yaw_ned, max_distance_m=cfg.max_distance_m,
                                 max_altitude_m=cfg.max_altitude_m, max_speed_mps=cfg.max_speed_mps,
                                 ground_down_m=ctx.ground_down)
        except (SetpointError, TypeError, ValueError) as exc:
            self.counters["offboard_rejected"] += 1
            # a bad stream must not flood the link
            if self._reject_text_us is None or t_us - self._reject_text_us >= REJECT_TEXT_US:
                self._reject_text_us = t_us
                ctx.events.text(SEV_WARNING, f"offboard setpoint rejected: {exc}")
            else:
                log.debug("offboard setpoint rejected: %s", exc)
            return None
        self.counters["offboard_setpoints"] += 1
        self.times_us = (self.times_us + [t_us])[-5:]
        self.last = sp
        return sp

    def stream_ok(self, t_us: int) -> bool:
        """Setpoints arrive as a live stream at ``t_us`` (``offboard_max_gap_us``)."""
        return offboard_stream_ok(self.times_us, t_us, self._ctx.config.offboard_max_gap_us)

    def lost(self, t_us: int) -> bool:
        """No setpoint for COM_OF_LOSS_T (s) at ``t_us``."""
        last = self.times_us[-1] if self.times_us else None
        return last is None or t_us - last > round(self._ctx.param("COM_OF_LOSS_T") * 1e6)

    def enter(self, t_us: int) -> None:
        if self.last is not None:
            self.apply(t_us, self.last)

    def apply(self, t_us: int, sp: PositionTarget) -> None:
        """Fly ``sp``: its position, else its velocity, else its yaw, else its yaw rate in place."""
        path = self._ctx.path
        if math.isfinite(sp.pos[0]):
            path.set_position(t_us, sp.pos, sp.yaw)
        elif math.isfinite(sp.vel[0]):
            path.set_velocity(t_us, sp.vel, sp.yaw, sp.yaw_rate)
        elif math.isfinite(sp.yaw):
            path.set_position(t_us, None, sp.yaw)
        else:  # yaw rate only: hold position, turn
            path.set_velocity(t_us, (0.0, 0.0, 0.0), math.nan, sp.yaw_rate)

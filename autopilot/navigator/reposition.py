"""Reposition (MAV_CMD_DO_REPOSITION, in AUTO.LOITER): cruise to a point, then hold there.

The reference moves towards the point at the cruise speed (the request's ground speed, else the one
DO_CHANGE_SPEED set, else ``cruise_speed_mps``), then a shaped transition that starts at that speed
brings it to rest on the point, as the return of RTL does; the yaw target (NaN: keep) is taken on the point, as a shaped turn in hover (turning while
the unshaped reference moves upsets the vehicle and its arm). Points are world NED (m).

:class:`Brake` brings such a moving reference (a cruise, an orbit) to rest before the next mode's
behaviour starts.
"""

from __future__ import annotations

import math

import numpy as np

MAX_CRUISE_MPS = 5.0  # fastest cruise a request may ask for (m/s)
BRAKE_DECEL_MPS2 = 1.0  # how fast a moving reference is brought to rest on a mode change (m/s^2)
BRAKE_YAW_DECEL_RAD_S2 = math.radians(45.0)


def cruise_speed(ctx, requested_mps: float = math.nan) -> float:
    """The cruise speed (m/s) in force: ``requested_mps`` when > 0, else DO_CHANGE_SPEED's
    (``ctx.cruise_speed_mps``, when set), else the configured one; at most :data:`MAX_CRUISE_MPS`."""
    for v in (requested_mps, ctx.cruise_speed_mps):
        if math.isfinite(v) and v > 0.0:
            return min(float(v), MAX_CRUISE_MPS)
    return ctx.config.cruise_speed_mps


def cruise_to(ctx, t_us: int, target_ned, speed_mps: float, yaw_ned: float = math.nan) -> bool:
    """Move the reference towards ``target_ned`` at ``speed_mps``, then a shaped transition onto it
    (with ``yaw_ned``, NaN: keep); True once the reference is on the target.

    The transition takes over where the shaper, starting at the reference's speed, comes to rest on
    the target (its stopping distance, speed x shaping time / 2), so the reference's velocity has no
    step; with raw steps (no shaping) at ``cruise_capture_m``."""
    path = ctx.path
    tgt, _ = path.target_ned()
    target = np.asarray(target_ned, dtype=float)
    delta = target - tgt
    dist = float(np.linalg.norm(delta))
    if dist <= 1e-9:
        return True
    if path.shaping_s > 0.0:
        speed = float(np.linalg.norm(path.reference_velocity_ned(t_us)))
        capture_m = 0.5 * speed * path.shaping_s
    else:
        capture_m = ctx.config.cruise_capture_m
    if dist > capture_m:
        path.set_velocity(t_us, delta / dist * speed_mps, yaw_ned)
        return False
    path.stop_at(t_us, target, yaw_ned)
    return True


class RepositionMode:
    """A reposition under way in AUTO.LOITER (``active``), its target ``target_ned`` and yaw."""

    def __init__(self, ctx) -> None:
        self._ctx = ctx
        self.active = False
        self.target_ned = (0.0, 0.0, 0.0)
        self._yaw_ned = math.nan
        self._speed_mps = 0.0
        self._last_us = 0

    def reset(self) -> None:
        self.active = False

    def start(self, t_us: int, target_ned, yaw_ned: float, speed_mps: float) -> None:
        """Fly to ``target_ned`` (NED m) with yaw ``yaw_ned`` (rad, NaN: keep) at ``speed_mps``, from the
        navigator's next tick (:meth:`autopilot.navigator.navigator.Navigator.start_reposition`)."""
        self.target_ned = tuple(float(v) for v in target_ned)
        self._yaw_ned = yaw_ned
        self._speed_mps = speed_mps
        self._last_us = t_us
        self.active = True

    def tick(self, t_us: int) -> None:
        if not self.active:
            return
        if cruise_to(self._ctx, t_us, self.target_ned, self._speed_mps):
            if math.isfinite(self._yaw_ned):  # turn on the point, a shaped yaw step in hover
                self._ctx.path.set_position(t_us, self.target_ned, self._yaw_ned)
            self.active = False  # on the point: the shaped transition ends there


class Brake:
    """Bring a moving velocity reference (an orbit's, a reposition's cruise) to rest at
    :data:`BRAKE_DECEL_MPS2` (yaw rate at :data:`BRAKE_YAW_DECEL_RAD_S2`) before the next mode's
    behaviour starts: a mode change would otherwise step the reference's velocity from cruise to 0."""

    def __init__(self, ctx) -> None:
        self._ctx = ctx
        self.active = False
        self._last_us = 0

    def start(self, t_us: int) -> None:
        self.active = True
        self._last_us = t_us

    def tick(self, t_us: int) -> bool:
        """One step of braking; True once at rest (``active`` is then False)."""
        path = self._ctx.path
        dt = max(0, t_us - self._last_us) * 1e-6
        self._last_us = t_us
        vel, rate = path.velocity_ned, path.yaw_rate_ned
        speed = float(np.linalg.norm(vel))
        slower = max(0.0, speed - BRAKE_DECEL_MPS2 * dt)
        vel = vel * (slower / speed) if speed > 1e-9 else vel
        rate = math.copysign(max(0.0, abs(rate) - BRAKE_YAW_DECEL_RAD_S2 * dt), rate)
        path.set_velocity(t_us, vel, math.nan, rate)
        at_rest = float(np.linalg.norm(path.reference_velocity_ned(t_us))) <= 1e-6
        if slower == 0.0 and rate == 0.0 and at_rest:
            self.active = False
        return not self.active

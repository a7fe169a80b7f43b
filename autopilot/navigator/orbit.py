"""Orbit (MAV_CMD_DO_ORBIT, mode POSCTL.ORBIT as PX4 reports it): circle a centre at a radius and a
tangential speed, with one of PX4's yaw behaviours.

The position reference moves (velocity target) along the circle: a tangential velocity of the orbit
speed plus a radial and a vertical correction towards the circle and its altitude, so a start off the
circle converges onto it; the velocity ramps up over :data:`RAMP_US` (a velocity step would jerk the
vehicle and its arm). The yaw turns (once the reference is half way out, where the direction to the
centre is defined) by a yaw-rate target (at most :data:`YAW_RATE_RAD_S`, changing at most
:data:`YAW_ACCEL_RAD_S2`), so the reference carries the yaw rate's feed-forward. Positive radius and
velocity: clockwise seen from above (north -> east); a negative one of them: counter-clockwise.
World NED (m), yaw NED (rad).
"""

from __future__ import annotations

import math

import numpy as np

from uam_sitl.contracts.mav import mavlink

DEFAULT_RADIUS_M = 2.0
MIN_RADIUS_M = 1.0  # PX4's smallest orbit radius
MAX_SPEED_MPS = 5.0
DEFAULT_SPEED_MPS = 1.0
RADIAL_GAIN = 1.0  # 1/s: radial and vertical speed per metre off the circle
MAX_CORRECTION_MPS = 0.5
RAMP_US = 3_000_000  # the orbit's velocity (and yaw rate) ramp up over this long from the mode's start
YAW_RATE_RAD_S = math.radians(45.0)
YAW_ACCEL_RAD_S2 = math.radians(45.0)  # the yaw rate changes at most this fast (a step upsets the arm)
YAW_GAIN = 1.0  # 1/s: yaw rate per radian of yaw error
YAW_TO_CENTRE = mavlink.ORBIT_YAW_BEHAVIOUR_HOLD_FRONT_TO_CIRCLE_CENTER  # 0 (PX4's default)
YAW_INITIAL = mavlink.ORBIT_YAW_BEHAVIOUR_HOLD_INITIAL_HEADING  # 1
YAW_UNCONTROLLED = mavlink.ORBIT_YAW_BEHAVIOUR_UNCONTROLLED  # 2
YAW_TANGENT = mavlink.ORBIT_YAW_BEHAVIOUR_HOLD_FRONT_TANGENT_TO_CIRCLE  # 3
YAW_RC = mavlink.ORBIT_YAW_BEHAVIOUR_RC_CONTROLLED  # 4: no RC here, flown as the initial heading
YAW_BEHAVIOURS = (YAW_TO_CENTRE, YAW_INITIAL, YAW_UNCONTROLLED, YAW_TANGENT, YAW_RC)


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def orbit_velocity(ref_ned, centre_ned, radius_m: float, speed_mps: float) -> np.ndarray:
    """Velocity (NED m/s) for a reference at ``ref_ned`` on an orbit about ``centre_ned`` (its down =
    the orbit's altitude) of ``radius_m`` at signed tangential ``speed_mps`` (> 0 clockwise; inside the
    circle scaled by r / radius). Pure."""
    ref, c = np.asarray(ref_ned, dtype=float), np.asarray(centre_ned, dtype=float)
    rn, re = ref[0] - c[0], ref[1] - c[1]
    r = math.hypot(rn, re)
    un, ue = (rn / r, re / r) if r > 1e-6 else (1.0, 0.0)
    tangent = np.array([-ue, un])  # clockwise direction seen from above
    radial = float(np.clip(RADIAL_GAIN * (radius_m - r), -MAX_CORRECTION_MPS, MAX_CORRECTION_MPS))
    # inside the circle the tangential speed shrinks with r: the angular rate stays that of the orbit
    # (a full speed turn about a point near the centre would ask for an unbounded acceleration)
    horizontal = tangent * speed_mps * min(1.0, r / radius_m) + np.array([un, ue]) * radial
    vertical = float(np.clip(RADIAL_GAIN * (c[2] - ref[2]), -MAX_CORRECTION_MPS, MAX_CORRECTION_MPS))
    return np.array([horizontal[0], horizontal[1], vertical])


class OrbitMode:
    """The orbit's parameters (``centre_ned``, ``radius_m``, ``speed_mps`` signed, ``yaw_behaviour``)
    and its flight. :meth:`configure` takes a request's values (NaN keeps the current or default one)."""

    def __init__(self, ctx) -> None:
        self._ctx = ctx
        self.centre_ned = (0.0, 0.0, 0.0)
        self.radius_m = DEFAULT_RADIUS_M
        self.speed_mps = DEFAULT_SPEED_MPS
        self.yaw_behaviour = YAW_TO_CENTRE
        self._initial_yaw = 0.0
        self.active = False  # flying (reset by the navigator on a mode change)
        self._start_us = 0
        self._last_us = 0
        self._yaw_rate = 0.0  # rad/s, NED

    def configure(self, centre_ned, radius_m: float, speed_mps: float, yaw_behaviour: float,
                  orbiting: bool) -> None:
        """Set the orbit: ``centre_ned`` (NED m; NaN parts: the current centre when ``orbiting``, else the
        vehicle's position), radius/speed/yaw behaviour (NaN: keep when ``orbiting``, else default)."""
        ctx = self._ctx
        pos = ctx.pos_ned
        old = self.centre_ned if orbiting else (float(pos[0]), float(pos[1]), float(pos[2]))
        c = [float(v) for v in centre_ned]
        self.centre_ned = tuple(c[i] if math.isfinite(c[i]) else old[i] for i in range(3))
        if not orbiting:
            self.radius_m, self.speed_mps, self.yaw_behaviour = DEFAULT_RADIUS_M, DEFAULT_SPEED_MPS, YAW_TO_CENTRE
        direction = 1.0
        if math.isfinite(radius_m):
            direction = -1.0 if radius_m < 0 else 1.0
            self.radius_m = max(MIN_RADIUS_M, abs(radius_m))
        if math.isfinite(speed_mps):
            self.speed_mps = float(np.clip(speed_mps, -MAX_SPEED_MPS, MAX_SPEED_MPS)) * direction
        elif direction < 0:
            self.speed_mps = -abs(self.speed_mps)
        if math.isfinite(yaw_behaviour):
            self.yaw_behaviour = int(yaw_behaviour)

    def enter(self, t_us: int) -> None:
        self._initial_yaw = self._ctx.yaw_ned
        self.active = True
        self._start_us = t_us
        self._last_us = t_us
        self._yaw_rate = 0.0
        self.tick(t_us)

    def tick(self, t_us: int) -> None:
        ctx = self._ctx
        ref, cur_yaw = ctx.path.target_ned()
        vel = orbit_velocity(ref, self.centre_ned, self.radius_m, self.speed_mps)
        want = self._yaw_wanted(ref, vel)
        ramp = min(1.0, max(0, t_us - self._start_us) / RAMP_US)
        rate = 0.0
        if math.isfinite(want):  # a yaw rate, so the reference carries its feed-forward
            turning = self.yaw_behaviour in (YAW_TO_CENTRE, YAW_TANGENT)
            follow = self.speed_mps / self.radius_m if turning else 0.0  # the bearing's rate on the circle
            rate = float(np.clip(follow + YAW_GAIN * _wrap(want - cur_yaw), -YAW_RATE_RAD_S, YAW_RATE_RAD_S))
        dv = YAW_ACCEL_RAD_S2 * max(0, t_us - self._last_us) * 1e-6
        self._yaw_rate = float(np.clip(rate * ramp, self._yaw_rate - dv, self._yaw_rate + dv))
        self._last_us = t_us
        ctx.path.set_velocity(t_us, vel * ramp, math.nan, self._yaw_rate)

    def _yaw_wanted(self, ref, vel) -> float:
        b = self.yaw_behaviour
        near_centre = math.hypot(ref[0] - self.centre_ned[0], ref[1] - self.centre_ned[1]) < 0.5 * self.radius_m
        if near_centre and b in (YAW_TO_CENTRE, YAW_TANGENT):
            return math.nan  # the direction to the centre is not defined there: keep the heading
        if b == YAW_TO_CENTRE:
            return math.atan2(self.centre_ned[1] - ref[1], self.centre_ned[0] - ref[0])
        if b == YAW_TANGENT:
            return math.atan2(vel[1], vel[0])
        if b == YAW_UNCONTROLLED:
            return math.nan
        return self._initial_yaw

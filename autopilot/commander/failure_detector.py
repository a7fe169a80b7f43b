"""The failure detector (PX4's FailureDetector): a crash judged from the autopilot's own state.

Pure: :class:`FailureDetector` is fed one sample per step while armed and says when the vehicle has
crashed; the :class:`~autopilot.commander.commander.Commander` then reports "crash detected"
(STATUSTEXT CRITICAL) and disarms. Two checks, each off when its limit is 0:

* attitude, as PX4's: |roll| beyond FD_FAIL_R for FD_FAIL_R_TTRI, or |pitch| beyond FD_FAIL_P for
  FD_FAIL_P_TTRI (roll, pitch: NED Euler angles, ZYX; a flip or a tumble);
* impact (this autopilot's UAM_FD_IMP_SPD): the velocity changed by more than that (m/s) between two
  consecutive samples at most ``IMPACT_SAMPLE_US`` apart. 6 m/s in one 10 ms step is 60 g: no flight
  manoeuvre, only the ground stops a vehicle like that; slower touchdowns are survived (the plant's
  own crash limit is the same 6 m/s).

Times are sim time in integer microseconds; angles in radians, PX4's parameters in degrees and s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

IMPACT_SAMPLE_US = 50_000  # samples further apart (a gap in the plant's steps) are not compared


@dataclass(frozen=True)
class FailureLimits:
    """roll_rad, pitch_rad: |angle| limits (rad; 0: check off); roll_time_us, pitch_time_us: how long
    beyond the limit trips (us); impact_speed_mps: velocity change of an impact (m/s; 0: off)."""

    roll_rad: float = math.radians(60.0)
    pitch_rad: float = math.radians(60.0)
    roll_time_us: int = 300_000
    pitch_time_us: int = 300_000
    impact_speed_mps: float = 6.0

    @classmethod
    def from_params(cls, params) -> "FailureLimits":
        """The limits in force in ``params`` (FD_FAIL_R / _P in deg, FD_FAIL_R_TTRI / P_TTRI in s,
        UAM_FD_IMP_SPD in m/s)."""
        get = params.get
        return cls(math.radians(float(get("FD_FAIL_R"))), math.radians(float(get("FD_FAIL_P"))),
                   round(float(get("FD_FAIL_R_TTRI")) * 1e6), round(float(get("FD_FAIL_P_TTRI")) * 1e6),
                   float(get("UAM_FD_IMP_SPD")))


class FailureDetector:
    """Feed :meth:`update` once per step while armed; :meth:`reset` when disarmed (or without a state)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._roll_since: int | None = None  # sim time the angle went beyond its limit
        self._pitch_since: int | None = None
        self._last: tuple[int, tuple] | None = None  # (t_us, velocity NED) of the previous sample

    def update(self, t_us: int, roll: float, pitch: float, vel_ned, limits: FailureLimits) -> str | None:
        """One sample (sim us; NED roll and pitch, rad; velocity NED, m/s): the reason of a crash,
        as an operator text, or None."""
        vel = (float(vel_ned[0]), float(vel_ned[1]), float(vel_ned[2]))
        last, self._last = self._last, (t_us, vel)
        self._roll_since = _beyond_since(self._roll_since, t_us, roll, limits.roll_rad)
        self._pitch_since = _beyond_since(self._pitch_since, t_us, pitch, limits.pitch_rad)
        if self._roll_since is not None and t_us - self._roll_since >= limits.roll_time_us:
            return f"crash detected: roll {math.degrees(abs(roll)):.0f} deg > FD_FAIL_R " \
                   f"{math.degrees(limits.roll_rad):.0f}"
        if self._pitch_since is not None and t_us - self._pitch_since >= limits.pitch_time_us:
            return f"crash detected: pitch {math.degrees(abs(pitch)):.0f} deg > FD_FAIL_P " \
                   f"{math.degrees(limits.pitch_rad):.0f}"
        if limits.impact_speed_mps > 0 and last is not None and 0 < t_us - last[0] <= IMPACT_SAMPLE_US:
            dv = math.dist(vel, last[1])
            if dv > limits.impact_speed_mps:
                return f"crash detected: impact, {dv:.1f} m/s lost in {(t_us - last[0]) / 1e3:.0f} ms"
        return None


def _beyond_since(since: int | None, t_us: int, angle: float, limit: float) -> int | None:
    """When ``angle`` went beyond ``limit`` (|angle| > limit > 0): ``since`` or now; None when within."""
    if limit > 0 and abs(angle) > limit:
        return t_us if since is None else since
    return None

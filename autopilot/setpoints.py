"""Position targets and the setpoint path: raw targets -> shaped references -> controller references.

A :class:`PositionTarget` is what the flight logic wants the vehicle to do, in MAVLink's world NED
frame (metres, m/s, m/s^2; yaw in radians, NED: clockwise from north). The setpoint path turns the
raw target into a smooth reference with the control package's shaper and converts it into the model
frame (world NWU z-up) with ``uam_sitl.contracts.frames`` only. Offboard setpoints from
SET_POSITION_TARGET_LOCAL_NED are checked and decoded here (type masks as MAVSDK sends them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from uam_sitl.contracts import frames
from uam_sitl.contracts.linalg import matvec
from uam_sitl.control.reference import FlightReference, SetpointPath


def _nan3() -> tuple:
    return (math.nan, math.nan, math.nan)


@dataclass(frozen=True)
class PositionTarget:
    """A raw target, world NED. NaN components are "not commanded" (e.g. velocity-only offboard).

    pos: (north, east, down) m; vel: m/s; acc: m/s^2; yaw: rad (NED); yaw_rate: rad/s.
    """

    pos: tuple = field(default_factory=_nan3)
    vel: tuple = field(default_factory=_nan3)
    acc: tuple = field(default_factory=_nan3)
    yaw: float = math.nan
    yaw_rate: float = math.nan

    def as_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return (np.asarray(self.pos, dtype=float), np.asarray(self.vel, dtype=float),
                np.asarray(self.acc, dtype=float))


# --- the setpoint path: the shaped path plus velocity targets -------------------------------------------

# how fast a velocity reference may change (m/s^2): a step in the reference's velocity would ask the
# position loop for its whole authority at once (the tilt and motor limits) for no reason
VELOCITY_SLEW_MPS2 = 1.0


def slew(change, max_step: float) -> np.ndarray:
    """``change`` (a vector) shortened to at most ``max_step`` in length (pure)."""
    change = np.asarray(change, dtype=float)
    n = float(np.linalg.norm(change))
    return change * (max_step / n) if n > max_step else change


class TargetPath:
    """Raw targets -> the controllers' references, around ``uam_sitl.control.reference.SetpointPath``.

    Position/yaw targets (NED) and joint targets go through the control package's setpoint path (the
    same minimum-jerk path ``uam-sitl reproduce`` runs), so SITL and in-process fly the same references.
    A velocity target (offboard velocity, a cruise, an orbit, the landing descent) moves the position
    reference instead (NaN axes hold). The reference's velocity goes to the target's at most
    :data:`VELOCITY_SLEW_MPS2` fast and starts from the shaped reference's velocity, so neither a
    velocity target nor the switch to one steps the reference's velocity; its acceleration is the
    reference's acceleration feed-forward. :meth:`stop_at` hands a moving reference back to the shaper
    with its velocity. Yaw is unwrapped next to the current target so the vehicle turns the short way.
    """

    def __init__(self, shaping_s: float, initial_ned=(0.0, 0.0, 0.0), initial_yaw_ned: float = 0.0,
                 joints=(0.0, 0.0)) -> None:
        self._path = SetpointPath(shaping_s, self._model4(initial_ned, initial_yaw_ned), joints)
        self._vel_mode = False
        self._vel_ned = np.zeros(3)  # the velocity target (NED m/s)
        self._ref_vel_ned = np.zeros(3)  # the reference's velocity, slewing towards the target's
        self._ref_acc_ned = np.zeros(3)  # and its acceleration over the last sample (NED m/s^2)
        self._yaw_rate_ned = 0.0
        self._vel_point = np.zeros(4)  # NED [n, e, d, yaw] of the moving point
        self._last_us: int | None = None

    @staticmethod
    def _model4(pos_ned, yaw_ned: float) -> np.ndarray:
        p = frames.vec_model_from_ned(pos_ned)
        return np.array([p[0], p[1], p[2], -yaw_ned])

    @property
    def path(self):
        """The wrapped ``uam_sitl.control.reference.SetpointPath``."""
        return self._path

    @property
    def velocity_mode(self) -> bool:
        return self._vel_mode

    @property
    def velocity_ned(self) -> np.ndarray:
        """The velocity target (NED m/s) of velocity mode; zeros otherwise."""
        return self._vel_ned.copy() if self._vel_mode else np.zeros(3)

    def reference_velocity_ned(self, t_us: int) -> np.ndarray:
        """The reference's velocity (NED m/s) at ``t_us``: in velocity mode the slewed one of the last
        sample, else the shaped reference's."""
        if self._vel_mode:
            return self._ref_vel_ned.copy()
        _p, v, _a = self._path.vehicle.sample(t_us)
        return frames.vec_ned_from_model(v[:3])

    def at_rest(self, t_us: int) -> bool:
        """Whether the reference rests on its target at ``t_us`` (no transition running, no velocity target)."""
        return not self._vel_mode and t_us >= self._path.vehicle.idle_from_us

    @property
    def shaping_s(self) -> float:
        """The shaper's transition time (s); 0: raw steps."""
        return self._path.vehicle.duration_s

    @property
    def yaw_rate_ned(self) -> float:
        """The yaw rate target (rad/s, NED) of velocity mode; 0 otherwise."""
        return float(self._yaw_rate_ned) if self._vel_mode else 0.0

    def target_ned(self) -> tuple[np.ndarray, float]:
        """Current raw target: NED position (m) and yaw (rad, NED)."""
        if self._vel_mode:
            return self._vel_point[:3].copy(), float(self._vel_point[3])
        t = self._path.vehicle.target
        return frames.vec_ned_from_model(t[:3]), float(-t[3])

    def reference_ned(self, t_us: int) -> np.ndarray:
        """Where the shaped position reference is at ``t_us`` (NED m): on its way to the target."""
        if self._vel_mode:
            return self._vel_point[:3].copy()
        p, _v, _a = self._path.vehicle.sample(t_us)
        return frames.vec_ned_from_model(p[:3])

    def joint_targets(self) -> np.ndarray:
        return self._path.joints.target.copy()

    def set_shaping(self, shaping_s: float) -> None:
        self._path.set_duration(shaping_s)

    def _leave_velocity_mode(self) -> None:
        if self._vel_mode:
            self._path.vehicle.reset(self._model4(self._vel_point[:3], self._vel_point[3]))
            self._vel_mode = False

    def stop_at(self, t_us: int, pos_ned, yaw_ned: float = math.nan) -> None:
        """Bring the reference to rest at ``pos_ned`` (NED m; yaw ``yaw_ned`` rad, NaN: keep) in one shaped
        transition that starts with the reference's velocity: a moving velocity reference hands over
        without a step (see ``uam_sitl.control.shaping.Shaper.move_from``). At rest it is
        :meth:`set_position`."""
        if not self._vel_mode:
            self.set_position(t_us, pos_ned, yaw_ned)
            return
        yaw = self._vel_point[3]
        target_yaw = yaw + frames.wrap_pi(yaw_ned - yaw) if math.isfinite(yaw_ned) else yaw
        start = self._model4(self._vel_point[:3], yaw)
        vel = self._model4(self._ref_vel_ned, 0.0)
        self._vel_mode = False
        self._path.vehicle.move_from(t_us, start, vel, self._model4(pos_ned, target_yaw))

    def set_position(self, t_us: int, pos_ned=None, yaw_ned: float = math.nan) -> None:
        """Position/yaw target (NED m, rad) from ``t_us``; NaN entries keep their target."""
        self._leave_velocity_mode()
        p = np.full(3, np.nan) if pos_ned is None else np.asarray(pos_ned, dtype=float)
        self._path.set_vehicle_target_ned(t_us, p[0], p[1], p[2], yaw_ned)

    def set_velocity(self, t_us: int, vel_ned, yaw_ned: float = math.nan, yaw_rate_ned: float = math.nan) -> None:
        """Move at ``vel_ned`` (m/s, NaN axes: 0) from ``t_us`` on, with a yaw or a yaw rate (rad, rad/s)."""
        if not self._vel_mode:
            p, v, _a = self._path.vehicle.sample(t_us)
            self._vel_point = np.append(frames.vec_ned_from_model(p[:3]), -p[3])
            self._ref_vel_ned = frames.vec_ned_from_model(v[:3])
            self._ref_acc_ned = np.zeros(3)
            self._vel_mode = True
            self._last_us = int(t_us)
        v = np.asarray(vel_ned, dtype=float).reshape(3)
        self._vel_ned = np.where(np.isfinite(v), v, 0.0)
        if math.isfinite(yaw_ned):
            cur = self._vel_point[3]
            self._vel_point[3] = cur + frames.wrap_pi(yaw_ned - cur)
            self._yaw_rate_ned = 0.0
        else:
            self._yaw_rate_ned = float(yaw_rate_ned) if math.isfinite(yaw_rate_ned) else 0.0

    def set_joints(self, t_us: int, q1: float = math.nan, q2: float = math.nan) -> None:
        """Joint targets (rad) from ``t_us``; NaN keeps a joint's target."""
        self._path.set_joint_targets(t_us, q1, q2)

    def freeze_joints(self, t_us: int) -> None:
        """Hold the joints where their shaped reference is now."""
        q, _dq, _ddq = self._path.joints.sample(t_us)
        self._path.joints.reset(q)

    def reset(self, pos_ned, yaw_ned: float, joints=None) -> None:
        """Rest at ``pos_ned``/``yaw_ned`` (and ``joints``, default: the current joint targets)."""
        self._vel_mode = False
        j = self._path.joints.target.copy() if joints is None else np.asarray(joints, dtype=float)
        self._path.reset(self._model4(pos_ned, yaw_ned), j)

    def flight_reference(self, t_us: int):
        """The model-frame ``FlightReference`` at ``t_us`` (advances a velocity target: once per step)."""
        if not self._vel_mode:
            return self._path.flight_reference(t_us)
        dt = max(0, int(t_us) - (self._last_us if self._last_us is not None else int(t_us))) * 1e-6
        self._last_us = int(t_us)
        before = self._ref_vel_ned
        change = slew(self._vel_ned - before, VELOCITY_SLEW_MPS2 * dt)
        self._ref_vel_ned = before + change
        self._ref_acc_ned = change / dt if dt > 0.0 else np.zeros(3)
        self._vel_point[:3] += 0.5 * (before + self._ref_vel_ned) * dt
        self._vel_point[3] += self._yaw_rate_ned * dt
        _q, _dq, ddqj = self._path.joints.sample(t_us)
        return FlightReference(frames.vec_model_from_ned(self._vel_point[:3]),
                               frames.vec_model_from_ned(self._ref_vel_ned),
                               frames.vec_model_from_ned(self._ref_acc_ned),
                               float(-self._vel_point[3]), float(-self._yaw_rate_ned), 0.0, ddqj)

    def arm_setpoint(self, t_us: int):
        """``codec.ArmSetpoint`` of the joints' shaped reference at ``t_us``."""
        return self._path.arm_setpoint(t_us)

    def references(self, t_us: int) -> tuple:
        """``flight_reference(t_us)`` and ``arm_setpoint(t_us)`` of one step (advances a velocity
        target: once per step); off velocity mode each shaper is sampled once
        (``SetpointPath.references``, the in-process loop's call)."""
        if not self._vel_mode:
            return self._path.references(t_us)
        return self.flight_reference(t_us), self._path.arm_setpoint(t_us)

    def target_ned_floats(self) -> tuple[tuple[float, float, float], float]:
        """:meth:`target_ned` as Python floats: ((north, east, down) m, yaw rad NED), the same values."""
        if self._vel_mode:
            n, e, d, yaw = self._vel_point.tolist()
            return (n, e, d), yaw
        x, y, z, yaw = self._path.vehicle.target.tolist()
        return frames.ned_from_model_floats(x, y, z), -yaw


# --- offboard setpoints (SET_POSITION_TARGET_LOCAL_NED) ----------------------------------------------

IGNORE_PX, IGNORE_PY, IGNORE_PZ = 1, 2, 4
IGNORE_VX, IGNORE_VY, IGNORE_VZ = 8, 16, 32
IGNORE_AX, IGNORE_AY, IGNORE_AZ = 64, 128, 256
FORCE_SET = 512
IGNORE_YAW = 1024
IGNORE_YAW_RATE = 2048
IGNORE_POS = IGNORE_PX | IGNORE_PY | IGNORE_PZ
IGNORE_VEL = IGNORE_VX | IGNORE_VY | IGNORE_VZ
IGNORE_ACC = IGNORE_AX | IGNORE_AY | IGNORE_AZ

# MAVSDK's masks: 2552 position + yaw, 2503 velocity + yaw, 2496 position + velocity + yaw
MASK_POSITION = 2552
MASK_VELOCITY = 2503
MASK_POS_VEL = 2496

FRAME_LOCAL_NED = 1
FRAME_LOCAL_OFFSET_NED = 7
FRAME_BODY_NED = 8
OFFBOARD_FRAMES = (FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED)


class SetpointError(ValueError):
    """An offboard setpoint that cannot be flown; the message says why."""


def decode_offboard(frame: int, type_mask: int, pos, vel, acc, yaw: float, yaw_rate: float,
                    vehicle_ned, vehicle_yaw: float, *, max_distance_m: float, max_altitude_m: float,
                    max_speed_mps: float, ground_down_m: float) -> PositionTarget:
    """SET_POSITION_TARGET_LOCAL_NED fields -> a LOCAL_NED :class:`PositionTarget` (pure).

    Frames (PX4's reading): LOCAL_NED (1) absolute; LOCAL_OFFSET_NED (7) position relative to the
    vehicle, NED axes; BODY_NED (8) position and velocity relative to the vehicle in its yaw-rotated
    axes (forward, right, down). Ignored fields become NaN. Acceleration is accepted as feed-forward
    data only (it is reported, not flown). Raises :class:`SetpointError` for unknown frames, the force
    bit, non-finite used fields, partial position/velocity groups, values past the limits
    (``max_*``: horizontal distance from home, altitude above home, speed), or a position below the
    ground (NED down > ``ground_down_m``, m).
    """
    if frame not in OFFBOARD_FRAMES:
        raise SetpointError(f"unsupported frame {frame}")
    type_mask = int(type_mask)
    if type_mask & FORCE_SET:
        raise SetpointError("force setpoints are not supported")
    use_pos = (type_mask & IGNORE_POS) != IGNORE_POS
    use_vel = (type_mask & IGNORE_VEL) != IGNORE_VEL
    if use_pos and (type_mask & IGNORE_POS):
        raise SetpointError("partial position setpoints are not supported")
    if use_vel and (type_mask & IGNORE_VEL):
        raise SetpointError("partial velocity setpoints are not supported")
    use_acc = (type_mask & IGNORE_ACC) != IGNORE_ACC
    use_yaw = not type_mask & IGNORE_YAW
    use_yaw_rate = not type_mask & IGNORE_YAW_RATE
    if not (use_pos or use_vel or use_yaw or use_yaw_rate):
        raise SetpointError("setpoint commands nothing (type mask ignores every field)")
    p = np.asarray(pos, dtype=float).reshape(3)
    v = np.asarray(vel, dtype=float).reshape(3)
    a = np.asarray(acc, dtype=float).reshape(3)
    for used, arr, what in ((use_pos, p, "position"), (use_vel, v, "velocity"), (use_acc, a, "acceleration")):
        if used and not np.all(np.isfinite(arr)):
            raise SetpointError(f"non-finite {what}")
    if use_yaw and not math.isfinite(yaw):
        raise SetpointError("non-finite yaw")
    if use_yaw_rate and not math.isfinite(yaw_rate):
        raise SetpointError("non-finite yaw rate")
    here = np.asarray(vehicle_ned, dtype=float).reshape(3)
    if frame in (FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED):
        if frame == FRAME_BODY_NED:
            c, s = math.cos(vehicle_yaw), math.sin(vehicle_yaw)
            rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            p, v, a = matvec(rot, p), matvec(rot, v), matvec(rot, a)
        if use_pos:
            p = p + here
    if use_pos:
        if math.hypot(p[0], p[1]) > max_distance_m:
            raise SetpointError(f"position {math.hypot(p[0], p[1]):.1f} m from home > {max_distance_m:g} m")
        if -p[2] > max_altitude_m:
            raise SetpointError(f"altitude {-p[2]:.1f} m > {max_altitude_m:g} m")
        if p[2] > ground_down_m:
            raise SetpointError("below the ground")
    if use_vel and float(np.linalg.norm(v)) > max_speed_mps:
        raise SetpointError(f"speed {float(np.linalg.norm(v)):.1f} m/s > {max_speed_mps:g} m/s")
    if use_yaw_rate and abs(yaw_rate) > 2 * math.pi * 2:
        raise SetpointError(f"yaw rate {yaw_rate:.1f} rad/s is absurd")
    nan3 = (math.nan,) * 3
    return PositionTarget(
        pos=tuple(float(x) for x in p) if use_pos else nan3,
        vel=tuple(float(x) for x in v) if use_vel else nan3,
        acc=tuple(float(x) for x in a) if use_acc else nan3,
        yaw=float(yaw) if use_yaw else math.nan,
        yaw_rate=float(yaw_rate) if (use_yaw_rate and not use_yaw) else math.nan,
    )

"""Mission store and executor on sim time (socket-free).

Items are kept as MISSION_ITEM_INT decodes them (:class:`MissionItem`). Coordinates: global frames
carry latitude/longitude in degE7 integers in ``x``/``y`` and the altitude (m, AMSL or relative to home)
in ``z``; MAV_FRAME_LOCAL_NED carries north/east in metres * 1e4 (MAVLink: "local: x position in
meters * 1e4") and down in metres in ``z``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from uam_sitl.contracts.mav import mavlink

log = logging.getLogger(__name__)

MISSION_STATE_UNKNOWN = mavlink.MISSION_STATE_UNKNOWN
MISSION_STATE_NO_MISSION = mavlink.MISSION_STATE_NO_MISSION
MISSION_STATE_NOT_STARTED = mavlink.MISSION_STATE_NOT_STARTED
MISSION_STATE_ACTIVE = mavlink.MISSION_STATE_ACTIVE
MISSION_STATE_PAUSED = mavlink.MISSION_STATE_PAUSED
MISSION_STATE_COMPLETE = mavlink.MISSION_STATE_COMPLETE


@dataclass(frozen=True)
class MissionItem:
    """One mission item as MISSION_ITEM_INT carries it (see module docstring for x, y, z)."""

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int | float = 0
    y: int | float = 0
    z: float = 0.0
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION


@dataclass(frozen=True)
class MissionItemReached:
    """Mission item ``seq`` was reached/completed (MISSION_ITEM_REACHED) at sim time ``time_us``."""

    time_us: int
    seq: int


@dataclass(frozen=True)
class MissionCurrent:
    """The current item or mission state changed (MISSION_CURRENT: seq, total, mission_state)."""

    time_us: int
    seq: int
    total: int
    state: int


CMD_WAYPOINT = mavlink.MAV_CMD_NAV_WAYPOINT  # 16
CMD_LOITER_UNLIM = mavlink.MAV_CMD_NAV_LOITER_UNLIM  # 17: fly there and hold until the mode changes
CMD_LOITER_TIME = mavlink.MAV_CMD_NAV_LOITER_TIME  # 19: fly there and hold p1 seconds
CMD_RTL = mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH  # 20: the mission hands over to AUTO.RTL
CMD_LAND = mavlink.MAV_CMD_NAV_LAND  # 21
CMD_TAKEOFF = mavlink.MAV_CMD_NAV_TAKEOFF  # 22
CMD_DELAY = mavlink.MAV_CMD_NAV_DELAY  # 93
CMD_CONDITION_YAW = mavlink.MAV_CMD_CONDITION_YAW  # 115
CMD_CHANGE_SPEED = mavlink.MAV_CMD_DO_CHANGE_SPEED  # 178: MAVSDK emits it for items with a speed
CMD_DO_JUMP = mavlink.MAV_CMD_DO_JUMP  # 177
CMD_SET_ACTUATOR = mavlink.MAV_CMD_DO_SET_ACTUATOR  # 187
# DO_LAND_START marks where the mission's landing sequence begins (DO_LAND_START as a command jumps
# there, as in PX4); flown, it is done at once.
CMD_LAND_START = mavlink.MAV_CMD_DO_LAND_START  # 189
# Camera, gimbal, ROI and VTOL items PX4's mission manager stores and, on a vehicle without a camera,
# gimbal or transition, passes over (MAVSDK emits them for MissionItem's camera/gimbal/vehicle fields):
# accepted here, stored, downloaded as sent, and completed at once when reached.
IGNORED_COMMANDS = (
    mavlink.MAV_CMD_DO_SET_ROI_LOCATION, mavlink.MAV_CMD_DO_SET_ROI_WPNEXT_OFFSET, mavlink.MAV_CMD_DO_SET_ROI_NONE,
    mavlink.MAV_CMD_DO_CONTROL_VIDEO, mavlink.MAV_CMD_DO_SET_ROI, mavlink.MAV_CMD_DO_DIGICAM_CONTROL,
    mavlink.MAV_CMD_DO_MOUNT_CONFIGURE, mavlink.MAV_CMD_DO_MOUNT_CONTROL, mavlink.MAV_CMD_DO_SET_CAM_TRIGG_DIST,
    mavlink.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL, mavlink.MAV_CMD_SET_CAMERA_MODE, mavlink.MAV_CMD_SET_CAMERA_ZOOM,
    mavlink.MAV_CMD_SET_CAMERA_FOCUS, mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
    mavlink.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, mavlink.MAV_CMD_IMAGE_START_CAPTURE,
    mavlink.MAV_CMD_IMAGE_STOP_CAPTURE, mavlink.MAV_CMD_DO_TRIGGER_CONTROL, mavlink.MAV_CMD_VIDEO_START_CAPTURE,
    mavlink.MAV_CMD_VIDEO_STOP_CAPTURE, mavlink.MAV_CMD_DO_VTOL_TRANSITION,
)
POSITION_COMMANDS = (CMD_WAYPOINT, CMD_LOITER_UNLIM, CMD_LOITER_TIME, CMD_LAND, CMD_TAKEOFF)
SUPPORTED_COMMANDS = POSITION_COMMANDS + (CMD_RTL, CMD_DELAY, CMD_CONDITION_YAW, CMD_CHANGE_SPEED, CMD_DO_JUMP,
                                          CMD_SET_ACTUATOR, CMD_LAND_START) + IGNORED_COMMANDS
YAW_ACCEPTANCE_RAD = math.radians(12.0)  # CONDITION_YAW is reached within PX4's MIS_YAW_ERR default
MAX_JUMP_REPEATS = 1000

FRAME_GLOBAL = mavlink.MAV_FRAME_GLOBAL  # 0, altitude AMSL
FRAME_LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED  # 1
FRAME_GLOBAL_RELATIVE_ALT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT  # 3, altitude above home
FRAME_GLOBAL_INT = mavlink.MAV_FRAME_GLOBAL_INT  # 5
FRAME_GLOBAL_RELATIVE_ALT_INT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT  # 6
GLOBAL_FRAMES = (FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT)
POSITION_FRAMES = GLOBAL_FRAMES + (FRAME_LOCAL_NED,)
LOCAL_SCALE = 1e4  # MISSION_ITEM_INT local frames: x, y in metres * 1e4


def item_from_float_fields(seq, frame, command, current, autocontinue, p1, p2, p3, p4, x, y, z,
                           mission_type=mavlink.MAV_MISSION_TYPE_MISSION) -> MissionItem:
    """A legacy MISSION_ITEM (float x, y: degrees or metres) in the INT encoding :class:`MissionItem` uses."""
    if frame == FRAME_LOCAL_NED:
        xi, yi = int(round(x * LOCAL_SCALE)), int(round(y * LOCAL_SCALE))
    elif frame in GLOBAL_FRAMES:
        xi, yi = int(round(x * 1e7)), int(round(y * 1e7))
    else:
        xi, yi = x, y
    return MissionItem(seq, frame, command, current, autocontinue, p1, p2, p3, p4, xi, yi, z, mission_type)


def item_position_ned(item: MissionItem, home) -> tuple[float, float, float]:
    """Position of a positional item in local NED (m) about ``home`` (``uam_sitl.contracts.geo.Home``).

    For NAV_LAND/NAV_TAKEOFF a horizontal position of 0, 0 means "here" and comes back as NaN."""
    from uam_sitl.contracts import geo

    if item.frame == FRAME_LOCAL_NED:
        n, e, d = item.x / LOCAL_SCALE, item.y / LOCAL_SCALE, float(item.z)
        if item.command in (CMD_LAND, CMD_TAKEOFF) and item.x == 0 and item.y == 0:
            n = e = math.nan
        return n, e, d
    alt = float(item.z) if item.frame in (FRAME_GLOBAL, FRAME_GLOBAL_INT) else home.alt_m + float(item.z)
    if item.command in (CMD_LAND, CMD_TAKEOFF) and item.x == 0 and item.y == 0:
        return math.nan, math.nan, home.alt_m - alt
    return geo.ned_from_geodetic(home, geo.from_e7(item.x), geo.from_e7(item.y), alt)


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def validate_item(item: MissionItem, home, *, max_distance_m: float, max_altitude_m: float,
                  ground_down_m: float = 0.0) -> int:
    """MAV_MISSION_RESULT for one item (ACCEPTED when it can be flown). Pure.

    ``ground_down_m``: NED down coordinate of the ground (m; home's NED origin); a position below it
    is INVALID_PARAM7, except a NAV_LAND's, whose altitude is not flown (it lands on the ground)."""
    if item.command not in SUPPORTED_COMMANDS:
        return mavlink.MAV_MISSION_UNSUPPORTED
    p1, p2, p4 = item.param1, item.param2, item.param4
    if item.command in IGNORED_COMMANDS or item.command in (CMD_RTL, CMD_LAND_START):
        return mavlink.MAV_MISSION_ACCEPTED
    if item.command == CMD_CONDITION_YAW:  # p1 angle (deg), p2 rate, p3 direction -1/0/1, p4 1 relative
        if not (_finite(p1) and -360.0 <= p1 <= 360.0):
            return mavlink.MAV_MISSION_INVALID_PARAM1
        if not (_finite(item.param3) and item.param3 in (-1.0, 0.0, 1.0)):
            return mavlink.MAV_MISSION_INVALID_PARAM3
        if not (_finite(p4) and p4 in (0.0, 1.0)):
            return mavlink.MAV_MISSION_INVALID_PARAM4
        return mavlink.MAV_MISSION_ACCEPTED
    if item.command == CMD_DO_JUMP:  # p1 target item (checked against the mission), p2 repeat count
        if not (_finite(p1) and p1 == int(p1) and p1 >= 0):
            return mavlink.MAV_MISSION_INVALID_PARAM1
        if not (_finite(p2) and p2 == int(p2) and 0 <= p2 <= MAX_JUMP_REPEATS):
            return mavlink.MAV_MISSION_INVALID_PARAM2
        return mavlink.MAV_MISSION_ACCEPTED
    if item.command == CMD_LOITER_TIME and not (_finite(p1) and 0.0 <= p1 <= 86400.0):
        return mavlink.MAV_MISSION_INVALID_PARAM1
    if item.command == CMD_DELAY:
        return mavlink.MAV_MISSION_ACCEPTED if _finite(p1) and 0.0 <= p1 <= 86400.0 else \
            mavlink.MAV_MISSION_INVALID_PARAM1
    if item.command == CMD_CHANGE_SPEED:  # p2 speed m/s (-1: no change); accepted, completes at once
        ok = _finite(p2) and (p2 == -1.0 or 0.0 <= p2 <= 100.0)
        return mavlink.MAV_MISSION_ACCEPTED if ok else mavlink.MAV_MISSION_INVALID_PARAM2
    if item.command == CMD_SET_ACTUATOR:
        for value, err in ((p1, mavlink.MAV_MISSION_INVALID_PARAM1), (p2, mavlink.MAV_MISSION_INVALID_PARAM2)):
            if not (isinstance(value, (int, float)) and (math.isnan(value) or -1.0 <= value <= 1.0)):
                return err
        if _finite(item.z) and item.z != 0:  # param7: actuator set index; only set 0 exists
            return mavlink.MAV_MISSION_INVALID_PARAM7
        return mavlink.MAV_MISSION_ACCEPTED
    # positional items
    if item.frame not in POSITION_FRAMES:
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    if item.command == CMD_WAYPOINT:
        if not (_finite(p1) and 0.0 <= p1 <= 86400.0) and not (isinstance(p1, float) and math.isnan(p1)):
            return mavlink.MAV_MISSION_INVALID_PARAM1
        if not (isinstance(p2, float) and math.isnan(p2)) and not (_finite(p2) and 0.0 <= p2 <= 100_000.0):
            return mavlink.MAV_MISSION_INVALID_PARAM2
    if item.command != CMD_LOITER_TIME and not (isinstance(p4, float) and math.isnan(p4)) and \
            not (_finite(p4) and -360.0 <= p4 <= 360.0):  # yaw (LOITER_TIME's p4 is an exit option)
        return mavlink.MAV_MISSION_INVALID_PARAM4
    if not _finite(item.x):
        return mavlink.MAV_MISSION_INVALID_PARAM5_X
    if not _finite(item.y):
        return mavlink.MAV_MISSION_INVALID_PARAM6_Y
    if not _finite(item.z):
        return mavlink.MAV_MISSION_INVALID_PARAM7
    if item.frame in GLOBAL_FRAMES:
        if not -900_000_000 <= item.x <= 900_000_000:
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if not -1_800_000_000 <= item.y <= 1_800_000_000:
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y
    n, e, d = item_position_ned(item, home)
    if math.isfinite(n) and math.hypot(n, e) > max_distance_m:
        return mavlink.MAV_MISSION_INVALID_PARAM5_X
    up = -d
    if up > max_altitude_m or (item.command == CMD_TAKEOFF and up <= 0.0):
        return mavlink.MAV_MISSION_INVALID_PARAM7
    if d > ground_down_m and item.command != CMD_LAND:  # below the ground
        return mavlink.MAV_MISSION_INVALID_PARAM7
    return mavlink.MAV_MISSION_ACCEPTED


# --- actions the executor asks of the vehicle -----------------------------------------------------------

@dataclass(frozen=True)
class Goto:
    """Fly to ``pos_ned`` (m) with yaw ``yaw_ned`` (rad, NaN = keep)."""

    pos_ned: tuple
    yaw_ned: float


@dataclass(frozen=True)
class Takeoff:
    """Climb to ``altitude_m`` above home (horizontal position NaN = here)."""

    pos_ned: tuple


@dataclass(frozen=True)
class Land:
    """Land at ``pos_ned`` (north/east NaN = here)."""

    pos_ned: tuple


@dataclass(frozen=True)
class TurnTo:
    """Turn on the spot to yaw ``yaw_ned`` (rad, NED), keeping the position target (CONDITION_YAW)."""

    yaw_ned: float


@dataclass(frozen=True)
class ReturnToLaunch:
    """Hand over to AUTO.RTL (a NAV_RETURN_TO_LAUNCH item; MAVSDK's return-to-launch after the mission)."""


@dataclass(frozen=True)
class SetJoints:
    """Joint targets normalised -1..1 (NaN = leave as is), as DO_SET_ACTUATOR param1/param2."""

    p1: float
    p2: float


class MissionStore:
    """The uploaded mission and its execution on sim time.

    ``replace(items)`` validates and stores a whole mission (MAV_MISSION_RESULT); ``start(t_us)``,
    ``tick(t_us, pos_ned, landed, yaw_ned)`` run it: each tick returns the actions (:class:`Goto`,
    :class:`Takeoff`, :class:`Land`, :class:`SetJoints`, :class:`TurnTo`, :class:`ReturnToLaunch`) for
    the vehicle, in order. Items whose
    condition already holds complete in the same tick, so a waypoint inside its acceptance radius and
    the delay after it start at the same microsecond. Events (MissionItemReached, MissionCurrent) are
    collected in ``events``; the vehicle drains them.

    Item semantics: NAV_WAYPOINT p1 hold time (s, after reaching), p2 acceptance radius (m, 3-D; 0 or
    NaN = ``default_acceptance_m``), p4 yaw (deg NED, NaN = keep); NAV_TAKEOFF z altitude, reached
    within ``takeoff_tolerance_m``; NAV_LAND done when the vehicle is landed; NAV_DELAY p1 seconds;
    DO_SET_ACTUATOR p1/p2 joints (normalised); DO_CHANGE_SPEED is accepted and completes at once
    (waypoint moves are shaped in time, not by speed); NAV_LOITER_TIME flies there and holds p1 s;
    NAV_LOITER_UNLIM flies there (p4 yaw) and holds until the mode changes; NAV_RETURN_TO_LAUNCH
    completes at once and hands over to AUTO.RTL; CONDITION_YAW p1 angle (deg; p4 = 1: relative to
    the yaw at its start, turning p3 = -1 counter-clockwise, else clockwise) done within
    ``YAW_ACCEPTANCE_RAD``; DO_JUMP jumps to item p1, p2 times, then goes on (its counters restart with
    a new upload or a run from the start); the camera, gimbal and VTOL items of ``IGNORED_COMMANDS``
    complete at once. autocontinue is not used (every item continues, as PX4).
    After the last item the state is COMPLETE and the vehicle holds the last target.
    """

    def __init__(self, home, *, max_distance_m: float = 1000.0, max_altitude_m: float = 120.0,
                 takeoff_tolerance_m: float = 0.1, ground_down_m: float = 0.0) -> None:
        self.home = home
        self.max_distance_m = max_distance_m
        self.max_altitude_m = max_altitude_m
        self.ground_down_m = ground_down_m  # NED down of the ground (m): no item position below it
        self.takeoff_tolerance_m = takeoff_tolerance_m
        self.default_acceptance_m = 2.0
        self.items: list[MissionItem] = []
        self.current_seq = 0
        self.state = MISSION_STATE_NO_MISSION
        self.events: list = []
        self.counters = {"uploads_accepted": 0, "uploads_rejected": 0}
        self._item_start_us = 0
        self._reached_us: int | None = None
        self._activated = False
        self._jumps: dict[int, int] = {}  # DO_JUMP item seq -> jumps made
        self._yaw_target = math.nan  # CONDITION_YAW in progress (rad, NED)
        self.rejected_index: int | None = None  # the first bad item of the last refused upload

    @property
    def count(self) -> int:
        return len(self.items)

    @property
    def active(self) -> bool:
        return self.state == MISSION_STATE_ACTIVE

    def _current_event(self, t_us: int) -> None:
        self.events.append(MissionCurrent(t_us, self.current_seq, len(self.items), self.state))

    def validate(self, items) -> tuple[int, int | None]:
        """(MAV_MISSION_RESULT, index of the first bad item or None)."""
        for i, it in enumerate(items):
            if it.mission_type != mavlink.MAV_MISSION_TYPE_MISSION:
                return mavlink.MAV_MISSION_UNSUPPORTED, i
            if it.seq != i:
                return mavlink.MAV_MISSION_INVALID_SEQUENCE, i
            res = validate_item(it, self.home, max_distance_m=self.max_distance_m,
                                max_altitude_m=self.max_altitude_m, ground_down_m=self.ground_down_m)
            if res == mavlink.MAV_MISSION_ACCEPTED and it.command == CMD_DO_JUMP and \
                    not (int(it.param1) < len(items) and int(it.param1) != i):
                res = mavlink.MAV_MISSION_INVALID_PARAM1  # a jump outside the mission or onto itself
            if res != mavlink.MAV_MISSION_ACCEPTED:
                return res, i
        return mavlink.MAV_MISSION_ACCEPTED, None

    def replace(self, items, t_us: int = 0) -> int:
        """Validate and store ``items`` (the old mission stays when any item is bad)."""
        items = list(items)
        res, bad = self.validate(items)
        self.rejected_index = bad
        if res != mavlink.MAV_MISSION_ACCEPTED:
            self.counters["uploads_rejected"] += 1
            log.warning("mission upload refused: item %s: result %d", bad, res)
            return res
        self.items = items
        self.counters["uploads_accepted"] += 1
        start = next((i for i, it in enumerate(items) if it.current), 0)
        self.current_seq = start if items else 0
        self.state = MISSION_STATE_NOT_STARTED if items else MISSION_STATE_NO_MISSION
        self._activated = False
        self._jumps = {}
        self._current_event(t_us)
        return res

    def clear(self, t_us: int = 0) -> None:
        self.items = []
        self.current_seq = 0
        self.state = MISSION_STATE_NO_MISSION
        self._activated = False
        self._current_event(t_us)

    def set_current(self, seq: int, t_us: int = 0) -> bool:
        """Make ``seq`` the current item (restarting it when the mission runs); False when out of range."""
        if not 0 <= seq < len(self.items):
            return False
        self.current_seq = int(seq)
        self._activated = False
        if self.state == MISSION_STATE_COMPLETE:
            self.state = MISSION_STATE_NOT_STARTED
        self._current_event(t_us)
        return True

    def start(self, t_us: int, seq: int | None = None) -> bool:
        """Run from ``seq`` (default: the current item; from 0 after a completed run)."""
        if not self.items:
            return False
        if seq is not None:
            if not 0 <= seq < len(self.items):
                return False
            self.current_seq = int(seq)
        elif self.state == MISSION_STATE_COMPLETE:
            self.current_seq = 0
        if self.current_seq == 0:
            self._jumps = {}
        self.state = MISSION_STATE_ACTIVE
        self._activated = False
        self._current_event(t_us)
        return True

    def pause(self, t_us: int) -> None:
        if self.state == MISSION_STATE_ACTIVE:
            self.state = MISSION_STATE_PAUSED
            self._activated = False  # the current item starts again on resume
            self._current_event(t_us)

    def tick(self, t_us: int, pos_ned, landed: bool, yaw_ned: float = math.nan) -> list:
        """Advance the running mission at sim time ``t_us`` (vehicle at ``pos_ned``, NED m, heading
        ``yaw_ned``, rad); returns the actions for the vehicle."""
        actions: list = []
        guard = 0
        while self.state == MISSION_STATE_ACTIVE and guard <= len(self.items):
            guard += 1
            item = self.items[self.current_seq]
            if item.command == CMD_DO_JUMP and self._jumps.get(item.seq, 0) < int(item.param2):
                self._jumps[item.seq] = self._jumps.get(item.seq, 0) + 1
                self.current_seq = int(item.param1)
                self._activated = False
                self._current_event(t_us)
                continue
            if not self._activated:
                self._activated = True
                self._item_start_us = t_us
                self._reached_us = None
                act = self._activate(item, yaw_ned)
                if act is not None:
                    actions.append(act)
            if not self._done(item, t_us, pos_ned, landed, yaw_ned):
                break
            self.events.append(MissionItemReached(t_us, item.seq))
            if self.current_seq + 1 >= len(self.items):
                self.state = MISSION_STATE_COMPLETE
                self._current_event(t_us)
                break
            self.current_seq += 1
            self._activated = False
            self._current_event(t_us)
        return actions

    def _activate(self, item: MissionItem, yaw_ned: float):
        if item.command in (CMD_WAYPOINT, CMD_LOITER_UNLIM):
            yaw = math.radians(item.param4) if math.isfinite(item.param4) else math.nan
            return Goto(item_position_ned(item, self.home), yaw)
        if item.command == CMD_LOITER_TIME:
            return Goto(item_position_ned(item, self.home), math.nan)
        if item.command == CMD_RTL:
            return ReturnToLaunch()
        if item.command == CMD_CONDITION_YAW:
            angle = math.radians(item.param1)
            if item.param4 == 1.0:
                start = yaw_ned if math.isfinite(yaw_ned) else 0.0
                angle = start + (-angle if item.param3 == -1.0 else angle)
            self._yaw_target = math.atan2(math.sin(angle), math.cos(angle))
            return TurnTo(self._yaw_target)
        if item.command == CMD_TAKEOFF:
            return Takeoff(item_position_ned(item, self.home))
        if item.command == CMD_LAND:
            return Land(item_position_ned(item, self.home))
        if item.command == CMD_SET_ACTUATOR:
            return SetJoints(float(item.param1), float(item.param2))
        return None  # NAV_DELAY

    def _done(self, item: MissionItem, t_us: int, pos_ned, landed: bool, yaw_ned: float) -> bool:
        if item.command == CMD_DELAY:
            return t_us - self._item_start_us >= round(item.param1 * 1e6)
        if item.command in (CMD_SET_ACTUATOR, CMD_CHANGE_SPEED, CMD_RTL, CMD_DO_JUMP, CMD_LAND_START) or \
                item.command in IGNORED_COMMANDS:
            return True
        if item.command == CMD_CONDITION_YAW:
            err = yaw_ned - self._yaw_target
            return math.isfinite(err) and abs(math.atan2(math.sin(err), math.cos(err))) <= YAW_ACCEPTANCE_RAD
        if item.command == CMD_LAND:
            return landed
        target = item_position_ned(item, self.home)
        here = np.asarray(pos_ned, dtype=float)
        if item.command == CMD_TAKEOFF:
            return abs(here[2] - target[2]) <= self.takeoff_tolerance_m
        if self._reached_us is None:
            radius = item.param2 if item.command == CMD_WAYPOINT and math.isfinite(item.param2) and \
                item.param2 > 0 else self.default_acceptance_m
            if float(np.linalg.norm(here - np.asarray(target))) > radius:
                return False
            self._reached_us = t_us
        if item.command == CMD_LOITER_UNLIM:
            return False
        hold = item.param1 if math.isfinite(item.param1) else 0.0
        return t_us - self._reached_us >= round(hold * 1e6)

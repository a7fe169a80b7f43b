"""Geofence and rally points: the stores the mission protocol fills for mission_type FENCE and RALLY,
their file beside the parameters, and the fence's breach test (socket-free).

Items are :class:`~autopilot.mission.MissionItem` as MISSION_ITEM_INT carries them (global frames:
degE7; MAV_FRAME_LOCAL_NED: m * 1e4). Fence items (PX4's): NAV_FENCE_POLYGON_VERTEX_INCLUSION /
EXCLUSION (param1 = the polygon's vertex count, >= 3, the same on each of its consecutive vertices),
NAV_FENCE_CIRCLE_INCLUSION / EXCLUSION (param1 = radius, m). Rally items: NAV_RALLY_POINT (a position;
RTL goes to the closest of home and the rally points). A store answers ``replace(items, t_us)`` with a
MAV_MISSION_RESULT and keeps the old contents when any item is bad (``rejected_index`` says which).

The file ``<state dir>/geofence.json`` (:func:`load_plan`, :func:`save_plan`) holds both lists; one
that cannot be read is moved aside to ``geofence.json.bad`` and both stores stay empty.
"""

from __future__ import annotations

import json
import logging
import math
import os
import tempfile
from dataclasses import asdict
from pathlib import Path

from uam_sitl.contracts.mav import mavlink

from . import fence_geometry as fg
from .mission import GLOBAL_FRAMES, FRAME_LOCAL_NED, MissionItem, item_position_ned

log = logging.getLogger(__name__)

PLAN_FILE = "geofence.json"
PLAN_FILE_VERSION = 1

FENCE = mavlink.MAV_MISSION_TYPE_FENCE
RALLY = mavlink.MAV_MISSION_TYPE_RALLY
POLY_INCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION  # 5001
POLY_EXCLUSION = mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION  # 5002
CIRCLE_INCLUSION = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION  # 5003
CIRCLE_EXCLUSION = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION  # 5004
RALLY_POINT = mavlink.MAV_CMD_NAV_RALLY_POINT  # 5100
FENCE_FRAMES = GLOBAL_FRAMES + (FRAME_LOCAL_NED,)
MAX_FENCE_RADIUS_M = 100_000.0

# GF_ACTION, PX4's numbering: 0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land
GF_NONE, GF_WARNING, GF_HOLD, GF_RETURN, GF_TERMINATE, GF_LAND = range(6)
# the mode each action switches to; terminate is flown as a landing (this vehicle has no flight
# termination: cutting the motors would only drop the aircraft and its arm)
GF_MODES = {GF_HOLD: "AUTO.LOITER", GF_RETURN: "AUTO.RTL", GF_TERMINATE: "AUTO.LAND", GF_LAND: "AUTO.LAND"}


def geofence_mode(action: int) -> str | None:
    """The mode GF_ACTION ``action`` switches to on a breach (None: none or warning only)."""
    return GF_MODES.get(int(action))


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def _position_result(item: MissionItem, home, max_distance_m: float) -> int:
    if item.frame not in FENCE_FRAMES:
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    if not _finite(item.x) or (item.frame in GLOBAL_FRAMES and not -900_000_000 <= item.x <= 900_000_000):
        return mavlink.MAV_MISSION_INVALID_PARAM5_X
    if not _finite(item.y) or (item.frame in GLOBAL_FRAMES and not -1_800_000_000 <= item.y <= 1_800_000_000):
        return mavlink.MAV_MISSION_INVALID_PARAM6_Y
    n, e = fg.ne_of_item(item.frame, item.x, item.y, home)
    if math.hypot(n, e) > max_distance_m:
        return mavlink.MAV_MISSION_INVALID_PARAM5_X
    return mavlink.MAV_MISSION_ACCEPTED


def validate_fence(items, home, max_distance_m: float) -> tuple[int, int | None]:
    """(MAV_MISSION_RESULT, index of the first bad item or None) for a whole fence. Pure."""
    i = 0
    while i < len(items):
        it = items[i]
        if it.mission_type != FENCE:
            return mavlink.MAV_MISSION_UNSUPPORTED, i
        if it.seq != i:
            return mavlink.MAV_MISSION_INVALID_SEQUENCE, i
        if it.command not in (POLY_INCLUSION, POLY_EXCLUSION, CIRCLE_INCLUSION, CIRCLE_EXCLUSION):
            return mavlink.MAV_MISSION_UNSUPPORTED, i
        res = _position_result(it, home, max_distance_m)
        if res != mavlink.MAV_MISSION_ACCEPTED:
            return res, i
        if it.command in (CIRCLE_INCLUSION, CIRCLE_EXCLUSION):
            if not (_finite(it.param1) and 0.0 < it.param1 <= MAX_FENCE_RADIUS_M):
                return mavlink.MAV_MISSION_INVALID_PARAM1, i
            i += 1
            continue
        count = it.param1
        if not (_finite(count) and count == int(count) and count >= 3 and i + int(count) <= len(items)):
            return mavlink.MAV_MISSION_INVALID_PARAM1, i
        for j in range(i + 1, i + int(count)):  # the polygon's other vertices
            v = items[j]
            if v.mission_type != FENCE:
                return mavlink.MAV_MISSION_UNSUPPORTED, j
            if v.seq != j:
                return mavlink.MAV_MISSION_INVALID_SEQUENCE, j
            if v.command != it.command or v.param1 != count:
                return mavlink.MAV_MISSION_INVALID_PARAM1, j
            res = _position_result(v, home, max_distance_m)
            if res != mavlink.MAV_MISSION_ACCEPTED:
                return res, j
        i += int(count)
    return mavlink.MAV_MISSION_ACCEPTED, None


def fence_regions(items, home) -> tuple:
    """The regions (:class:`~autopilot.fence_geometry.Polygon`, :class:`~autopilot.fence_geometry.Circle`)
    of a valid fence."""
    regions = []
    i = 0
    while i < len(items):
        it = items[i]
        if it.command in (CIRCLE_INCLUSION, CIRCLE_EXCLUSION):
            regions.append(fg.Circle(it.command == CIRCLE_INCLUSION, fg.ne_of_item(it.frame, it.x, it.y, home),
                                     float(it.param1)))
            i += 1
            continue
        count = int(it.param1)
        verts = tuple(fg.ne_of_item(v.frame, v.x, v.y, home) for v in items[i:i + count])
        regions.append(fg.Polygon(it.command == POLY_INCLUSION, verts))
        i += count
    return tuple(regions)


def validate_rally(items, home, max_distance_m: float, max_altitude_m: float) -> tuple[int, int | None]:
    """(MAV_MISSION_RESULT, index of the first bad item or None) for rally points. Pure."""
    for i, it in enumerate(items):
        if it.mission_type != RALLY:
            return mavlink.MAV_MISSION_UNSUPPORTED, i
        if it.seq != i:
            return mavlink.MAV_MISSION_INVALID_SEQUENCE, i
        if it.command != RALLY_POINT:
            return mavlink.MAV_MISSION_UNSUPPORTED, i
        res = _position_result(it, home, max_distance_m)
        if res != mavlink.MAV_MISSION_ACCEPTED:
            return res, i
        if not _finite(it.z) or -item_position_ned(it, home)[2] > max_altitude_m:
            return mavlink.MAV_MISSION_INVALID_PARAM7, i
    return mavlink.MAV_MISSION_ACCEPTED, None


class _ItemStore:
    """What the mission protocol needs of a store: ``items``, ``replace``, ``clear``, ``rejected_index``."""

    kind = ""

    def __init__(self, home, *, max_distance_m: float, max_altitude_m: float) -> None:
        self.home = home
        self.max_distance_m = max_distance_m
        self.max_altitude_m = max_altitude_m
        self.items: list[MissionItem] = []
        self.rejected_index: int | None = None
        self.counters = {"uploads_accepted": 0, "uploads_rejected": 0}

    @property
    def count(self) -> int:
        return len(self.items)

    def validate(self, items) -> tuple[int, int | None]:
        raise NotImplementedError

    def _stored(self) -> None:
        """The items changed."""

    def replace(self, items, t_us: int = 0) -> int:
        """Validate and store ``items`` (the old ones stay when any item is bad) -> MAV_MISSION_RESULT."""
        items = list(items)
        res, bad = self.validate(items)
        self.rejected_index = bad
        if res != mavlink.MAV_MISSION_ACCEPTED:
            self.counters["uploads_rejected"] += 1
            log.warning("%s upload refused: item %s: result %d", self.kind, bad, res)
            return res
        self.items = items
        self.counters["uploads_accepted"] += 1
        self._stored()
        return res

    def clear(self, t_us: int = 0) -> None:
        self.items = []
        self._stored()


class GeofenceStore(_ItemStore):
    """The uploaded geofence; ``regions`` its geometry, :meth:`inside` PX4's test of a NED position."""

    kind = "geofence"

    def __init__(self, home, *, max_distance_m: float, max_altitude_m: float) -> None:
        super().__init__(home, max_distance_m=max_distance_m, max_altitude_m=max_altitude_m)
        self.regions: tuple = ()

    def validate(self, items) -> tuple[int, int | None]:
        return validate_fence(items, self.home, self.max_distance_m)

    def _stored(self) -> None:
        self.regions = fence_regions(self.items, self.home)

    @property
    def present(self) -> bool:
        return bool(self.regions)

    def inside(self, pos_ned) -> bool:
        """Whether ``pos_ned`` (NED m about home) is inside the fence (no fence: True)."""
        return fg.inside_fence(self.regions, (float(pos_ned[0]), float(pos_ned[1])))


class RallyStore(_ItemStore):
    """The uploaded rally points; ``points_ned`` their NED positions (m)."""

    kind = "rally"

    def __init__(self, home, *, max_distance_m: float, max_altitude_m: float) -> None:
        super().__init__(home, max_distance_m=max_distance_m, max_altitude_m=max_altitude_m)
        self.points_ned: tuple = ()

    def validate(self, items) -> tuple[int, int | None]:
        return validate_rally(items, self.home, self.max_distance_m, self.max_altitude_m)

    def _stored(self) -> None:
        self.points_ned = tuple(item_position_ned(it, self.home) for it in self.items)


# --- the file beside params.json ---------------------------------------------------------------------

def _item_from_dict(d: dict) -> MissionItem:
    return MissionItem(**{k: (float(v) if isinstance(v, float) else v) for k, v in d.items()})


def load_plan(path: Path) -> tuple[list, list, str | None]:
    """(fence items, rally items, error text or None) from ``path``; a missing file is empty lists.

    An unreadable file (not JSON of this schema) is moved aside to ``<name>.bad`` and both lists come
    back empty with the error."""
    path = Path(path)
    if not path.exists():
        return [], [], None
    try:
        data = json.loads(path.read_text())
        if not isinstance(data, dict) or data.get("version") != PLAN_FILE_VERSION:
            raise ValueError(f"not a uam-sitl geofence file of version {PLAN_FILE_VERSION}")
        fence = [_item_from_dict(d) for d in data.get("fence", [])]
        rally = [_item_from_dict(d) for d in data.get("rally", [])]
    except (OSError, ValueError, TypeError, AttributeError) as exc:
        bad = path.with_name(path.name + ".bad")
        try:
            os.replace(path, bad)
        except OSError as exc2:
            log.error("could not move %s aside: %s", path, exc2)
        return [], [], f"{path.name} unusable ({exc}); moved to {bad.name}, no fence or rally points"
    return fence, rally, None


def save_plan(path: Path, fence_items, rally_items) -> str | None:
    """Write both lists atomically; the error text (logged by the caller) or None."""
    path = Path(path)
    text = json.dumps({"version": PLAN_FILE_VERSION, "fence": [asdict(i) for i in fence_items],
                       "rally": [asdict(i) for i in rally_items]}, indent=1)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".geofence.", dir=path.parent)
        try:
            with os.fdopen(fd, "w") as fh:
                fh.write(text)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
    except OSError as exc:
        return f"could not write {path}: {exc}"
    return None

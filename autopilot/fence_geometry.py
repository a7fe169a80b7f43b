"""Geofence geometry (pure): polygons and circles on the local NED plane about home.

Fence vertices and circle centres arrive geodetic (degE7) or local (MAV_FRAME_LOCAL_NED, m * 1e4);
:func:`ne_of_item` puts both on the north/east plane (m) about ``home`` through
``uam_sitl.contracts.geo``, so the tests are planar. The rule for a set of regions is PX4's: a
position is inside the fence when it lies in at least one inclusion region (if there is any) and in
no exclusion region. Altitude plays no part (PX4's polygon fences are 2-D).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from uam_sitl.contracts import geo
from uam_sitl.contracts.mav import mavlink

LOCAL_SCALE = 1e4  # MISSION_ITEM_INT local frames: x, y in metres * 1e4


@dataclass(frozen=True)
class Polygon:
    """A fence polygon: ``vertices`` (north, east) m about home, in order; ``inclusion``: keep inside."""

    inclusion: bool
    vertices: tuple


@dataclass(frozen=True)
class Circle:
    """A fence circle: ``centre`` (north, east) m about home, ``radius_m``; ``inclusion``: keep inside."""

    inclusion: bool
    centre: tuple
    radius_m: float


def ne_of_item(frame: int, x, y, home) -> tuple[float, float]:
    """North/east (m) about ``home`` of a MISSION_ITEM_INT position (global: degE7; local NED: m * 1e4)."""
    if frame == mavlink.MAV_FRAME_LOCAL_NED:
        return x / LOCAL_SCALE, y / LOCAL_SCALE
    n, e, _d = geo.ned_from_geodetic(home, geo.from_e7(x), geo.from_e7(y), home.alt_m)
    return float(n), float(e)


def inside_polygon(vertices, point) -> bool:
    """Whether ``point`` (n, e) lies inside the polygon ``vertices`` [(n, e), ...] (even-odd rule; a
    point exactly on an edge may fall either way)."""
    n, e = float(point[0]), float(point[1])
    inside = False
    count = len(vertices)
    for i in range(count):
        n1, e1 = vertices[i]
        n2, e2 = vertices[(i + 1) % count]
        if (e1 > e) != (e2 > e):
            n_cross = n1 + (e - e1) * (n2 - n1) / (e2 - e1)
            if n < n_cross:
                inside = not inside
    return inside


def inside_circle(centre, radius_m: float, point) -> bool:
    """Whether ``point`` (n, e) lies within ``radius_m`` of ``centre`` (n, e)."""
    return math.hypot(point[0] - centre[0], point[1] - centre[1]) <= radius_m


def inside_region(region, point) -> bool:
    if isinstance(region, Circle):
        return inside_circle(region.centre, region.radius_m, point)
    return inside_polygon(region.vertices, point)


def inside_fence(regions, point) -> bool:
    """PX4's rule: in some inclusion region (when there is one) and in no exclusion region. No regions:
    everywhere is inside."""
    inclusions = [r for r in regions if r.inclusion]
    if inclusions and not any(inside_region(r, point) for r in inclusions):
        return False
    return not any(inside_region(r, point) for r in regions if not r.inclusion)

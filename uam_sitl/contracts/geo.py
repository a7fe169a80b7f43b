"""The home point and flat-earth conversion between local NED and latitude/longitude/altitude.

The one place for geodesy in the project: the plant uses it for HIL_GPS / HIL_STATE_QUATERNION, the
autopilot for GLOBAL_POSITION_INT, HOME_POSITION and global-frame mission items.

Flat earth (equirectangular about the home point, sphere of radius ``EARTH_RADIUS_M`` as PX4's
``CONSTANTS_RADIUS_OF_EARTH``): exact enough for the few hundred metres a SITL flight covers (the
error of ``ned_from_geodetic(geodetic_from_ned(p))`` is at floating-point level; against the true
ellipsoid it is below a millimetre per 100 m). Altitudes are above mean sea level (AMSL), metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

EARTH_RADIUS_M = 6371000.0  # PX4 CONSTANTS_RADIUS_OF_EARTH


@dataclass(frozen=True)
class Home:
    """Geodetic origin of the local NED frame: latitude/longitude in degrees, altitude AMSL in m.

    Default: PX4 SITL's home (Zurich, ``PX4_HOME_LAT/LON/ALT``)."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and -89.0 <= self.lat_deg <= 89.0):
            raise ValueError(f"home latitude must be within -89..89 deg, got {self.lat_deg}")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"home longitude must be within -180..180 deg, got {self.lon_deg}")
        if not math.isfinite(self.alt_m):
            raise ValueError(f"home altitude must be finite, got {self.alt_m}")


DEFAULT_HOME = Home()


def geodetic_from_ned(home: Home, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
    """Local NED position (m, from ``home``) -> (latitude deg, longitude deg, altitude AMSL m)."""
    lat0 = math.radians(home.lat_deg)
    lat = home.lat_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = home.lon_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(lat0)))
    return lat, lon, home.alt_m - down_m


def ned_from_geodetic(home: Home, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    """(latitude deg, longitude deg, altitude AMSL m) -> local NED position (m) from ``home``."""
    lat0 = math.radians(home.lat_deg)
    north = math.radians(lat_deg - home.lat_deg) * EARTH_RADIUS_M
    east = math.radians(lon_deg - home.lon_deg) * EARTH_RADIUS_M * math.cos(lat0)
    return north, east, home.alt_m - alt_m


def to_e7(deg: float) -> int:
    """Degrees -> MAVLink degE7 integer (rounded)."""
    return int(round(deg * 1e7))


def from_e7(value: int) -> float:
    """MAVLink degE7 integer -> degrees."""
    return value * 1e-7

"""The autopilot's own configuration (TOML section ``[autopilot]``): typed, frozen, PX4-like defaults.

Everything an operator may change in flight is a parameter (``autopilot.params``); this file holds what
is fixed for a run: the geodetic home point, timing thresholds of the flight logic, and the landing and
takeoff kinematics. Sim-time durations are integer microseconds (``*_us``); wall-clock ones are named
``*_wall_s``. Heights are metres, positive up, relative to the ground the vehicle starts on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from uam_sitl.contracts.config import load_config
from uam_sitl.contracts.geo import DEFAULT_HOME, Home


@dataclass(frozen=True)
class AutopilotConfig:
    """Fixed settings of the flight logic.

    home: geodetic origin of local NED (``uam_sitl.contracts.geo``; PX4 SITL's Zurich home by default).
    offboard_min_rate_hz: an OFFBOARD switch (or arming in it) needs a setpoint no older than
        1 / this rate (sim time), as PX4's 2 Hz proof of life.
    state_timeout_us: an estimate older than this (sim time) is stale (prearm check fails).
    ground_z_m: model-frame height (z up) of the ground; ``landed_tolerance_m`` above it counts as down.
    landed_speed_mps / landed_time_us: vertical speed below which, for this long, the vehicle is landed.
    land_speed_mps: descent speed of AUTO.LAND / AUTO.RTL's last phase / mission NAV_LAND (PX4 MPC_LAND_SPEED).
    land_target_below_m: the landing target is this far below the ground, so the vehicle settles firmly.
    takeoff_tolerance_m: AUTO.TAKEOFF is done within this distance of its altitude (then AUTO.LOITER).
    max_altitude_m: highest altitude above home accepted from a command, mission or setpoint.
    max_distance_m: largest horizontal distance from home accepted from a command, mission or setpoint.
    max_speed_mps: largest velocity accepted in an offboard setpoint.
    require_arm_controller: the arm controller must be alive to arm (prearm check).
    arm_alive_at_start: whether the arm controller is assumed alive before any liveliness news
        (in-process runs without a separate arm controller set this True).
    rtl_land_radius_m: AUTO.RTL starts landing within this horizontal distance of home (and below
        ``settled_speed_mps`` horizontally); also the approach radius of a mission NAV_LAND.
    cruise_speed_mps: speed at which AUTO.RTL flies home (the reference moves at this speed until a
        shaped transition that starts at this speed comes to rest on home).
    cruise_capture_m: with raw steps (``shaping_s`` 0) the distance from a cruise's end at which the
        reference steps onto it; with shaping the transition starts at its stopping distance.
    signing_key_file: MAVLink 2 signing key file (``uam-sitl keygen``; "" = unsigned links): the GCS
        and API links sign what they send and accept only frames signed with it (INTERFACES.md,
        "MAVLink signing and rate limits"); ``uam-autopilot --mavlink-key`` overrides it.
    api_link_unsigned: with a key, leave the API link unsigned (for MAVSDK, which cannot sign).
    """

    home: Home = field(default_factory=lambda: DEFAULT_HOME)
    offboard_min_rate_hz: float = 2.0
    state_timeout_us: int = 200_000
    ground_z_m: float = 0.0
    landed_tolerance_m: float = 0.08
    landed_speed_mps: float = 0.15
    landed_time_us: int = 500_000
    land_speed_mps: float = 0.7
    land_target_below_m: float = 0.3
    takeoff_tolerance_m: float = 0.1
    max_altitude_m: float = 120.0
    max_distance_m: float = 1000.0
    max_speed_mps: float = 20.0
    require_arm_controller: bool = True
    arm_alive_at_start: bool = False
    rtl_land_radius_m: float = 0.3
    settled_speed_mps: float = 0.2
    cruise_speed_mps: float = 1.0
    cruise_capture_m: float = 0.5
    signing_key_file: str = ""
    api_link_unsigned: bool = False

    def __post_init__(self) -> None:
        if not self.offboard_min_rate_hz > 0:
            raise ValueError(f"offboard_min_rate_hz must be > 0, got {self.offboard_min_rate_hz}")
        for name in ("state_timeout_us", "landed_time_us"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("landed_tolerance_m", "landed_speed_mps", "land_speed_mps", "takeoff_tolerance_m",
                     "max_altitude_m", "max_distance_m", "max_speed_mps", "rtl_land_radius_m",
                     "settled_speed_mps", "cruise_speed_mps", "cruise_capture_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")

    @property
    def offboard_max_gap_us(self) -> int:
        """Largest gap (sim us) between offboard setpoints that still counts as a stream."""
        return round(1e6 / self.offboard_min_rate_hz)


def load_autopilot_config(path=None) -> AutopilotConfig:
    """Defaults overridden by the ``[autopilot]`` table of TOML file ``path`` (None: defaults)."""
    return load_config(path, AutopilotConfig, "autopilot")

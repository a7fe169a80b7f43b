"""The vehicle's MAVLink status: the snapshot telemetry sends (HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE,
HOME_POSITION, ...) and the pure rules for its bits."""

from __future__ import annotations

from dataclasses import dataclass, field

from uam_sitl.contracts.mav import mavlink

from .commander.rules import LANDED_IN_AIR, LANDED_LANDING, LANDED_ON_GROUND, LANDED_TAKEOFF
from .setpoints import PositionTarget

# MAV_SYS_STATUS sensor bits this vehicle reports (the plant's HIL sensors and the control loops)
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_AHRS
           | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
GEOFENCE = mavlink.MAV_SYS_STATUS_GEOFENCE
# Healthy means "no error" in PX4's SYS_STATUS, also for what is not present: a geofence that does not
# exist is not breached (MAVProxy says "fence breach" when this health bit is clear).
NO_ERROR = GEOFENCE


@dataclass(frozen=True)
class VehicleStatus:
    """A snapshot for telemetry (HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE, HOME_POSITION, ...).

    home_ned: home in local NED (m); home_lat_deg/home_lon_deg/home_alt_m: the same point geodetic (AMSL).
    sensors_present/enabled/healthy: MAV_SYS_STATUS_SENSOR bits (PREARM_CHECK healthy = armable).
    """

    time_us: int
    armed: bool
    mode: str
    base_mode: int
    custom_mode: int
    system_status: int
    landed_state: int
    home_ned: tuple
    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float
    sensors_present: int
    sensors_enabled: int
    sensors_healthy: int
    mission_seq: int
    mission_total: int
    mission_state: int
    position_target: PositionTarget
    joint_targets: tuple
    plant_connected: bool
    arm_controller_alive: bool
    gcs_seen: bool
    counters: dict = field(default_factory=dict)


def landed_state(*, armed: bool, landed: bool, climbing: bool, landing: bool, taking_off: bool) -> int:
    """MAV_LANDED_STATE. ``climbing``: the target is above the landed tolerance (a takeoff from the
    ground); ``landing``: the navigator is bringing the vehicle down; ``taking_off``: AUTO.TAKEOFF."""
    if not armed:
        return LANDED_ON_GROUND if landed else LANDED_IN_AIR
    if landed:
        return LANDED_TAKEOFF if climbing else LANDED_ON_GROUND
    if landing:
        return LANDED_LANDING
    if taking_off:
        return LANDED_TAKEOFF
    return LANDED_IN_AIR


def sensors_healthy(*, sensors_ok: bool, armable: bool) -> int:
    """SYS_STATUS healthy bits of the sensors: every sensor when the state is fresh, PREARM_CHECK when
    armable (the geofence's bits: :func:`geofence_bits`)."""
    bits = SENSORS if sensors_ok else 0
    if armable:
        bits |= PREARM
    return bits


def geofence_bits(*, present: bool, enabled: bool, breached: bool) -> tuple[int, int, int]:
    """SYS_STATUS (present, enabled, healthy) geofence bits: present only with an uploaded fence,
    enabled when GF_ACTION acts on it too, healthy while the vehicle is inside. No fence: neither
    present nor enabled, and healthy (:data:`NO_ERROR`), so a ground station sees no fence and no breach."""
    if not present:
        return 0, 0, NO_ERROR
    return GEOFENCE, GEOFENCE if enabled else 0, 0 if breached else GEOFENCE


def base_mode(armed: bool) -> int:
    """HEARTBEAT base_mode: PX4 custom modes, and SAFETY_ARMED when armed."""
    return mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)


def system_status(*, plant_connected: bool, armed: bool) -> int:
    """HEARTBEAT system_status: CRITICAL without the plant, else ACTIVE armed / STANDBY disarmed."""
    if not plant_connected:
        return mavlink.MAV_STATE_CRITICAL
    return mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY

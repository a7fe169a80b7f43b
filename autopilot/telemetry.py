"""What the autopilot tells ground stations: HEARTBEAT, the telemetry streams, and on-request messages.

* HEARTBEAT: 1 Hz in *wall* time (clients drop a vehicle after 3 s wall without one), component 1,
  MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base_mode with CUSTOM_MODE_ENABLED and SAFETY_ARMED as they
  are, PX4 custom_mode, system_status.
* Streams: :data:`DEFAULT_RATES_HZ` (rates in *sim* time, so a recorded flight has the same samples at
  any speed; capped at one message per plant step). Rates are per link: SET_MESSAGE_INTERVAL
  (interval us; 0 = default, -1 = stop) and the old REQUEST_DATA_STREAM (MAVProxy,
  :data:`DATA_STREAMS`) change the link they came in on.
* On request (MAV_CMD_REQUEST_MESSAGE 512, REQUEST_AUTOPILOT_CAPABILITIES 520, GET_HOME_POSITION 410,
  GET_MESSAGE_INTERVAL 510): AUTOPILOT_VERSION, HOME_POSITION, MESSAGE_INTERVAL and any streamed message.
* TIMESYNC answered (tc1 = our sim time in ns, ts1 echoed); STATUSTEXT split into 50-character chunks.

Every stream message is built from a :class:`Snapshot` by a pure builder function, as a
``mavframe.Packed`` (message type and fields: packed to bytes without a pymavlink message, once for
every link it goes out on). Frames: MAVLink's world NED and body FRD, straight from the plant's
ODOMETRY (``uam_sitl.plant.sensors.Odometry``). Time fields: ``time_boot_ms``/``time_usec`` are sim
time; SYSTEM_TIME.time_unix_usec is wall time.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass
from typing import Callable

from uam_sitl.contracts import frames, geo
from uam_sitl.contracts.mav import PWM_MAX_US, PWM_MIN_US, mavlink
from uam_sitl.contracts.mavframe import Packed

M = mavlink
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # the PX4 release (1.15.0) whose MAVLink face this mimics
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
HEARTBEAT_PERIOD_WALL_S = 1.0
STATUSTEXT_LEN = 50

# Default stream rates (Hz, sim time) per link. 0 = not streamed unless requested.
DEFAULT_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 20.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 20.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 2.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: 10.0,  # q1, q2, q1_sp, q2_sp (rad), arm_ctrl: a message each per sample
    M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 5.0,  # the four motor commands as PWM (us), PX4 order
    M.MAVLINK_MSG_ID_ODOMETRY: 0.0,  # full-precision pose, on request (e.g. 100 Hz for recording)
}

# REQUEST_DATA_STREAM stream ids -> the messages they switch (MAV_DATA_STREAM_ALL = all of them)
DATA_STREAMS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_RAW_SENSORS: (M.MAVLINK_MSG_ID_GPS_RAW_INT,),
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
                                        M.MAVLINK_MSG_ID_MISSION_CURRENT),
    M.MAV_DATA_STREAM_RAW_CONTROLLER: (M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION),
    M.MAV_DATA_STREAM_RC_CHANNELS: (M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,),
    M.MAV_DATA_STREAM_EXTRA2: (M.MAVLINK_MSG_ID_VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (M.MAVLINK_MSG_ID_SYSTEM_TIME, M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT,
                               M.MAVLINK_MSG_ID_HOME_POSITION),
}


@dataclass
class Snapshot:
    """Everything the builders read, at sim time ``time_us`` (read, never written: not frozen because
    one is built at every step with telemetry due, and a frozen dataclass's constructor costs three
    times as much).

    status_source: a function giving the ``autopilot.vehicle.VehicleStatus``, read as :attr:`status`
    the first time a builder needs it (most steps' streams do not: it is not built per step for them).
    position_target: the raw target in force (``autopilot.setpoints.PositionTarget``, NED) or None.
    odometry: newest ``uam_sitl.plant.sensors.Odometry`` (NED/FRD) or None. hil_gps: newest HIL_GPS message or
    None. arm_state: ``codec.ArmState`` or None. arm_setpoint: the last ``codec.ArmSetpoint`` sent or None.
    motors: last motor commands (0..1). home: ``uam_sitl.contracts.geo.Home`` of local NED. link_errors: bad frames
    counted on every link. arm_law: the UAM_CTRL index of the joint law the arm controller acknowledged
    (None: not known). home_down_m: home's down coordinate (m, local NED), which GLOBAL_POSITION_INT
    reads at 10 Hz without building the status (None: taken from :attr:`status`).
    """

    time_us: int
    status_source: Callable[[], object]
    position_target: object | None
    odometry: object | None
    hil_gps: object | None
    arm_state: object | None
    arm_setpoint: object | None
    motors: tuple
    home: geo.Home
    link_errors: int = 0
    arm_law: int | None = None
    home_down_m: float | None = None

    @functools.cached_property
    def status(self):
        """The vehicle's status at this snapshot (built once, on first use)."""
        return self.status_source()

    @functools.cached_property
    def pose(self) -> tuple[list, list, list, list]:
        """The odometry (not None) as Python floats: position NED, q_ned_frd, velocity NED, rates FRD."""
        o = self.odometry
        return o.position_ned.tolist(), o.q_ned_frd.tolist(), o.velocity_ned.tolist(), o.rates_frd.tolist()

    @functools.cached_property
    def euler_ned(self) -> tuple[float, float, float]:
        """Roll, pitch, yaw (rad, NED, ZYX) of the odometry's attitude (not None)."""
        w, x, y, z = self.pose[1]
        return frames.euler_from_quaternion_floats(w, x, y, z)


def _ms(time_us: int) -> int:
    return (int(time_us) // 1000) & 0xFFFFFFFF


def _f(v, default: float = 0.0) -> float:
    v = float(v)
    return v if math.isfinite(v) else default


# --- builders: Snapshot -> list of messages --------------------------------------------------------------
# The stream builders give each message as ``mavframe.Packed`` (type and constructor arguments): its
# payload is packed from the arguments, the pymavlink message is built only when one is needed.
def heartbeat(status) -> "M.MAVLink_heartbeat_message":
    base = int(status.base_mode) | M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    base = (base | M.MAV_MODE_FLAG_SAFETY_ARMED) if status.armed else (base & ~M.MAV_MODE_FLAG_SAFETY_ARMED)
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base & 0xFF,
                                       int(status.custom_mode) & 0xFFFFFFFF, int(status.system_status), 3)


def messages(items: list) -> list:
    """The pymavlink messages of a builder's ``mavframe.Packed`` items."""
    return [item.msg for item in items]


def sys_status(s: Snapshot) -> list:
    st = s.status
    return [Packed(M.MAVLink_sys_status_message, (
        int(st.sensors_present), int(st.sensors_enabled), int(st.sensors_healthy), 0,
        0xFFFF, -1, -1, 0, min(int(s.link_errors), 0xFFFF), 0, 0, 0, 0))]


def extended_sys_state(s: Snapshot) -> list:
    return [Packed(M.MAVLink_extended_sys_state_message, (M.MAV_VTOL_STATE_UNDEFINED, int(s.status.landed_state)))]


def attitude(s: Snapshot) -> list:
    if s.odometry is None:
        return []
    roll, pitch, yaw = s.euler_ned
    r = s.pose[3]
    return [Packed(M.MAVLink_attitude_message, (_ms(s.time_us), roll, pitch, yaw, r[0], r[1], r[2]))]


_NO_REPR_OFFSET = (0.0, 0.0, 0.0, 0.0)


def attitude_quaternion(s: Snapshot) -> list:
    if s.odometry is None:
        return []
    _, q, _, r = s.pose
    return [Packed(M.MAVLink_attitude_quaternion_message,
                   (_ms(s.time_us), q[0], q[1], q[2], q[3], r[0], r[1], r[2], _NO_REPR_OFFSET))]


def local_position_ned(s: Snapshot) -> list:
    if s.odometry is None:
        return []
    p, _, v, _ = s.pose
    return [Packed(M.MAVLink_local_position_ned_message, (_ms(s.time_us), p[0], p[1], p[2], v[0], v[1], v[2]))]


def _heading_cdeg(s: Snapshot) -> int:
    return int(round(math.degrees(s.euler_ned[2]) * 100.0)) % 36000


def global_position_int(s: Snapshot) -> list:
    if s.odometry is None:
        return []
    p, _, v, _ = s.pose
    lat, lon, alt = geo.geodetic_from_ned(s.home, p[0], p[1], p[2])
    if s.home_down_m is not None:
        home_down = s.home_down_m
    else:
        home_down = float(s.status.home_ned[2]) if s.status.home_ned is not None else 0.0
    rel_mm = int(round((home_down - p[2]) * 1000.0))
    return [Packed(M.MAVLink_global_position_int_message, (
        _ms(s.time_us), geo.to_e7(lat), geo.to_e7(lon), int(round(alt * 1000.0)), rel_mm,
        int(round(v[0] * 100)), int(round(v[1] * 100)), int(round(v[2] * 100)), _heading_cdeg(s)))]


def gps_raw_int(s: Snapshot) -> list:
    g = s.hil_gps
    if g is None:
        return [Packed(M.MAVLink_gps_raw_int_message, (int(s.time_us), M.GPS_FIX_TYPE_NO_GPS, 0, 0, 0, 0xFFFF, 0xFFFF,
                                                       0xFFFF, 0xFFFF, 0))]
    return [Packed(M.MAVLink_gps_raw_int_message, (int(s.time_us), int(g.fix_type), int(g.lat), int(g.lon),
                                                   int(g.alt), int(g.eph), int(g.epv), int(g.vel), int(g.cog),
                                                   int(g.satellites_visible)))]


def home_position(s: Snapshot) -> list:
    st = s.status
    h = st.home_ned if st.home_ned is not None else (0.0, 0.0, 0.0)
    return [Packed(M.MAVLink_home_position_message, (
        geo.to_e7(st.home_lat_deg), geo.to_e7(st.home_lon_deg), int(round(st.home_alt_m * 1000.0)),
        float(h[0]), float(h[1]), float(h[2]), (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, int(s.time_us)))]


# POSITION_TARGET_TYPEMASK bits for the NaN (not commanded) parts of a PositionTarget
_IGNORE_POS = M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE | M.POSITION_TARGET_TYPEMASK_Z_IGNORE
_IGNORE_VEL = M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE
_IGNORE_ACC = M.POSITION_TARGET_TYPEMASK_AX_IGNORE | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE


def _vector_field(group, bits: int) -> tuple:
    """(its ignore bits if not all finite else 0, x, y, z with non-finite parts as 0)."""
    x, y, z = float(group[0]), float(group[1]), float(group[2])
    if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
        return 0, x, y, z
    return bits, _f(x), _f(y), _f(z)


def position_target_args(time_us: int, target) -> tuple:
    """POSITION_TARGET_LOCAL_NED's fields (constructor order) of an ``autopilot.setpoints.PositionTarget``
    (NaN parts -> ignore bits)."""
    mask = 0
    vals = []
    for group, bits in ((target.pos, _IGNORE_POS), (target.vel, _IGNORE_VEL), (target.acc, _IGNORE_ACC)):
        ignore, *xyz = _vector_field(group, bits)
        mask |= ignore
        vals.extend(xyz)
    if not math.isfinite(float(target.yaw)):
        mask |= M.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    if not math.isfinite(float(target.yaw_rate)):
        mask |= M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    return (_ms(time_us), M.MAV_FRAME_LOCAL_NED, mask, *vals, _f(target.yaw), _f(target.yaw_rate))


def position_target_message(time_us: int, target) -> "M.MAVLink_position_target_local_ned_message":
    """POSITION_TARGET_LOCAL_NED of an ``autopilot.setpoints.PositionTarget`` (NaN parts -> ignore bits)."""
    return M.MAVLink_position_target_local_ned_message(*position_target_args(time_us, target))


def position_target_local_ned(s: Snapshot) -> list:
    t = s.position_target
    return [] if t is None else [Packed(M.MAVLink_position_target_local_ned_message,
                                        position_target_args(s.time_us, t))]


def system_time(s: Snapshot) -> list:
    return [Packed(M.MAVLink_system_time_message, (int(time.time() * 1e6), _ms(s.time_us)))]


def _mission_current_args(status) -> tuple:
    in_mission = 1 if status.mode == "AUTO.MISSION" else 0
    return max(0, int(status.mission_seq)), int(status.mission_total), int(status.mission_state), in_mission


def mission_current_message(status) -> "M.MAVLink_mission_current_message":
    return M.MAVLink_mission_current_message(*_mission_current_args(status))


def mission_current(s: Snapshot) -> list:
    return [Packed(M.MAVLink_mission_current_message, _mission_current_args(s.status))]


_NVF = M.MAVLink_named_value_float_message


def named_value_floats(s: Snapshot) -> list:
    """The arm as NAMED_VALUE_FLOAT: q1, q2 (measured, rad), q1_sp, q2_sp (setpoint, rad) and arm_ctrl
    (UAM_CTRL index of the joint law in force on the arm controller, once it acknowledged one)."""
    out = []
    ms = _ms(s.time_us)
    if s.arm_state is not None:
        out.append(Packed(_NVF, (ms, b"q1", float(s.arm_state.q1))))
        out.append(Packed(_NVF, (ms, b"q2", float(s.arm_state.q2))))
    sp = s.arm_setpoint
    if sp is not None:
        for name, v in ((b"q1_sp", sp.q1), (b"q2_sp", sp.q2)):
            if math.isfinite(float(v)):
                out.append(Packed(_NVF, (ms, name, float(v))))
    if s.arm_law is not None:
        out.append(Packed(_NVF, (ms, b"arm_ctrl", float(s.arm_law))))
    return out


def vfr_hud(s: Snapshot) -> list:
    if s.odometry is None:
        return []
    p, _, v, _ = s.pose
    ground = math.hypot(v[0], v[1])
    throttle = int(round(100.0 * sum(float(m) for m in s.motors) / max(1, len(s.motors))))
    return [Packed(M.MAVLink_vfr_hud_message, (ground, ground, _heading_cdeg(s) // 100, max(0, min(100, throttle)),
                                               s.home.alt_m - p[2], -v[2]))]


def servo_output_raw(s: Snapshot) -> list:
    """The motor commands (0..1, PX4 motor order) as SERVO_OUTPUT_RAW on port 0: PWM_MIN_US + u *
    (PWM_MAX_US - PWM_MIN_US) microseconds, as PX4 maps its outputs; time_usec is sim time (mod 2^32)."""
    pwm = [int(round(PWM_MIN_US + min(1.0, max(0.0, _f(u))) * (PWM_MAX_US - PWM_MIN_US))) for u in s.motors]
    pwm = (pwm + [0] * 8)[:8]
    return [Packed(M.MAVLink_servo_output_raw_message, (int(s.time_us) & 0xFFFFFFFF, 0, *pwm))]


_NAN_COV = (math.nan,) + (0.0,) * 20  # ODOMETRY covariance "unknown" (first element NaN)


def odometry(s: Snapshot) -> list:
    o = s.odometry
    if o is None:
        return []
    p, q, v, r = s.pose
    return [Packed(M.MAVLink_odometry_message, (
        int(s.time_us), M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, p[0], p[1], p[2], q, *v, *r, _NAN_COV,
        _NAN_COV, 0, M.MAV_ESTIMATOR_TYPE_NAIVE, 100))]


BUILDERS = {
    M.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    M.MAVLINK_MSG_ID_ATTITUDE: attitude,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: attitude_quaternion,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    M.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: position_target_local_ned,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: system_time,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: mission_current,
    M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: named_value_floats,
    M.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: servo_output_raw,
    M.MAVLINK_MSG_ID_ODOMETRY: odometry,
}
assert set(BUILDERS) == set(DEFAULT_RATES_HZ)


def autopilot_version(sysid: int) -> "M.MAVLink_autopilot_version_message":
    uid = 0x5541_4D00_0000_0000 | sysid  # "UAM" + system id: stable per instance
    return M.MAVLink_autopilot_version_message(CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, b"uamsitl\0",
                                               b"\0" * 8, b"\0" * 8, 0, 0, uid, [0] * 18)


def statustext_messages(severity: int, text: str, chunk_id: int) -> list:
    """STATUSTEXT(s) for ``text``: one message up to 50 characters, else 50-character chunks sharing
    ``chunk_id`` (1..65535), the last one shorter than 50 (an empty one if needed) as the spec says."""
    data = text.encode("utf-8", errors="replace")
    if len(data) <= STATUSTEXT_LEN:
        return [M.MAVLink_statustext_message(severity, data, 0, 0)]
    chunks = [data[i:i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
    if len(chunks[-1]) == STATUSTEXT_LEN:
        chunks.append(b"")
    return [M.MAVLink_statustext_message(severity, c, chunk_id, i) for i, c in enumerate(chunks)]


def timesync_reply(msg, time_us: int):
    """Answer to a TIMESYNC request (tc1 == 0): tc1 = our clock (sim time, ns), ts1 echoed; None for a
    reply to someone else's request."""
    if msg.tc1 != 0:
        return None
    return M.MAVLink_timesync_message(max(1, int(time_us) * 1000), msg.ts1)


class LinkStreams:
    """The stream schedule of one link: interval (us, sim time; None = off) and next due time per message."""

    def __init__(self, step_us: int = 10_000) -> None:
        self.step_us = step_us
        self.interval_us: dict[int, int | None] = {}
        self.next_due_us: dict[int, int] = {}
        self._earliest_us = 0  # no message is due before this sim time (0: look at every one)
        for mid in DEFAULT_RATES_HZ:
            self.reset(mid)

    @staticmethod
    def default_interval_us(msgid: int) -> int | None:
        hz = DEFAULT_RATES_HZ.get(msgid, 0.0)
        return round(1e6 / hz) if hz > 0 else None

    def reset(self, msgid: int) -> None:
        self.set_interval(msgid, self.default_interval_us(msgid))

    def set_interval(self, msgid: int, interval_us: int | None) -> None:
        self.interval_us[msgid] = interval_us
        self.next_due_us[msgid] = 0
        self._earliest_us = 0

    def due(self, time_us: int) -> list[int]:
        """Messages due at ``time_us``; advances their schedule."""
        out = []
        if time_us < self._earliest_us:  # most plant steps: nothing due, no look at each message
            return out
        earliest = None
        for mid, interval in self.interval_us.items():
            if interval is None:
                continue
            due = self.next_due_us[mid]
            if time_us >= due:
                out.append(mid)
                due += interval
                due = self.next_due_us[mid] = due if due > time_us else time_us + interval
            if earliest is None or due < earliest:
                earliest = due
        self._earliest_us = earliest if earliest is not None else 1 << 62
        return out


class Telemetry:
    """Heartbeat timing, per-link stream schedules and the telemetry-side commands.

    ``links`` are objects with a ``name``; schedules are kept by name."""

    def __init__(self, sysid: int, link_names=("gcs", "api")) -> None:
        self.sysid = sysid
        self.streams = {name: LinkStreams() for name in link_names}
        self._next_heartbeat_wall = 0.0
        self._chunk_id = 0
        self.counters = {"heartbeats": 0, "heartbeats_on_change": 0, "stream_messages": 0, "interval_changes": 0,
                         "requests": 0}

    # --- heartbeat (wall time) ------------------------------------------------------------------------
    def heartbeat_due(self, wall_s: float) -> bool:
        if wall_s < self._next_heartbeat_wall:
            return False
        self._next_heartbeat_wall = max(self._next_heartbeat_wall + HEARTBEAT_PERIOD_WALL_S, wall_s + 0.5)
        self.counters["heartbeats"] += 1
        return True

    def seconds_to_heartbeat(self, wall_s: float) -> float:
        return max(0.0, self._next_heartbeat_wall - wall_s)

    # --- streams (sim time) ----------------------------------------------------------------------------
    def due(self, link_name: str, time_us: int) -> list[int]:
        return self.streams[link_name].due(time_us)

    @staticmethod
    def build(msgid: int, snap: Snapshot) -> list:
        """The messages (``mavframe.Packed``) of stream ``msgid`` at ``snap``."""
        return BUILDERS[msgid](snap)

    def stream_messages(self, time_us: int, snapshot: Callable[[], Snapshot]) -> dict[str, list]:
        """The stream messages due at ``time_us`` on each link (name -> ``mavframe.Packed`` messages,
        in schedule order; links with none left out). Each message due is built once, from one
        ``snapshot()`` taken when the first one is due, and its payload is packed once for every link."""
        out: dict[str, list] = {}
        built: dict[int, list] = {}
        snap = None
        for name, streams in self.streams.items():
            due = streams.due(time_us)
            if not due:
                continue
            if snap is None:
                snap = snapshot()
            msgs = []
            for mid in due:
                done = built.get(mid)
                if done is None:
                    done = built[mid] = BUILDERS[mid](snap)
                msgs += done
            if msgs:
                out[name] = msgs
            self.counters["stream_messages"] += len(msgs)
        return out

    def set_message_interval(self, link_name: str, msgid: int, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL on ``link_name``: -1 stop, 0 default, > 0 interval (us)."""
        if msgid not in BUILDERS or not math.isfinite(interval_us):
            return M.MAV_RESULT_UNSUPPORTED if msgid not in BUILDERS else M.MAV_RESULT_DENIED
        interval = int(interval_us)
        streams = self.streams[link_name]
        if interval == -1:
            streams.set_interval(msgid, None)
        elif interval == 0:
            streams.reset(msgid)
        elif interval > 0:
            streams.set_interval(msgid, interval)
        else:
            return M.MAV_RESULT_DENIED
        self.counters["interval_changes"] += 1
        return M.MAV_RESULT_ACCEPTED

    def message_interval(self, link_name: str, msgid: int) -> "M.MAVLink_message_interval_message":
        if msgid not in BUILDERS:
            return M.MAVLink_message_interval_message(msgid, 0)  # 0: not available
        iv = self.streams[link_name].interval_us.get(msgid)
        return M.MAVLink_message_interval_message(msgid, -1 if iv is None else iv)

    def request_data_stream(self, link_name: str, stream_id: int, rate_hz: int, start: int) -> None:
        """REQUEST_DATA_STREAM (MAVProxy): start/stop a group at ``rate_hz`` (0 with start = default)."""
        ids = sorted({m for g in DATA_STREAMS.values() for m in g}) if stream_id == M.MAV_DATA_STREAM_ALL \
            else DATA_STREAMS.get(stream_id, ())
        for mid in ids:
            if not start:
                self.set_message_interval(link_name, mid, -1)
            elif rate_hz > 0:
                self.set_message_interval(link_name, mid, 1e6 / rate_hz)
            else:
                self.set_message_interval(link_name, mid, 0)

    def requested_message(self, msgid: int, snap: Snapshot) -> list | None:
        """The messages MAV_CMD_REQUEST_MESSAGE(msgid) sends; None when we do not have it."""
        self.counters["requests"] += 1
        if msgid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return [autopilot_version(self.sysid)]
        if msgid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return [heartbeat(snap.status)]
        if msgid in BUILDERS:
            return messages(BUILDERS[msgid](snap))
        return None

    def statustext(self, severity: int, text: str) -> list:
        if len(text.encode("utf-8", errors="replace")) > STATUSTEXT_LEN:
            self._chunk_id = self._chunk_id % 65535 + 1
        return statustext_messages(severity, text, self._chunk_id)

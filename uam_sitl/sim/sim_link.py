"""The plant's side of the PX4 simulator MAVLink API (INTERFACES.md, "Plant <-> autopilot").

Two parts:

* pure message functions, shared with the autopilot's ``plant_link``: :func:`encode_step` packs the
  messages of one step (ODOMETRY, HIL_STATE_QUATERNION, optionally HIL_GPS, then HIL_SENSOR, in that
  order: HIL_SENSOR comes last because its arrival makes the autopilot run the step);
  :func:`odometry_from_message` turns a received ODOMETRY back into a ``sensors.Odometry``;
  :func:`actuator_command_from_message` validates a HIL_ACTUATOR_CONTROLS.
* :class:`SimLink`, the TCP server on ``Endpoints.sim_port`` (one autopilot at a time). Its
  constructor does no I/O; ``open()`` binds. Nothing here blocks without a bound: sends go through a
  bounded non-blocking buffer (a peer that stops reading loses frames, counted, instead of stalling
  the plant), receives wait in ``select`` with a timeout.

Frames on the wire (MAVLink): world NED, body FRD. ODOMETRY: frame_id MAV_FRAME_LOCAL_NED (pose),
child_frame_id MAV_FRAME_BODY_FRD (twist: linear velocity in body FRD, m/s; rates FRD, rad/s).
Times: time_usec = sim time of the step t_k (integer microseconds).
"""

from __future__ import annotations

import logging
import math
import select
import socket
import struct
from dataclasses import dataclass
from typing import NamedTuple

import fastcrc
import numpy as np

from uam_sitl.contracts import frames, geo
from uam_sitl.plant import sensors
from uam_sitl.contracts.mav import COMP_SIM, mavlink, new_mavlink
from uam_sitl.plant.sensors import Odometry
from uam_sitl.plant.state import PlantState
from uam_sitl.contracts.linalg import matvec
from uam_sitl.contracts.logutil import LimitedLog

log = logging.getLogger("uam_sitl.sim.sim_link")

LOCKSTEP_FLAG = 1  # HIL_ACTUATOR_CONTROLS.flags bit 0: the sender runs in lockstep
N_MOTORS = 4  # controls[0..3], PX4 quad-X order (1 FR, 2 RL, 3 FL, 4 RR)
HIL_SENSOR_FIELDS = (  # what each HIL_SENSOR carries (all of it, every step)
    mavlink.HIL_SENSOR_UPDATED_XACC | mavlink.HIL_SENSOR_UPDATED_YACC | mavlink.HIL_SENSOR_UPDATED_ZACC
    | mavlink.HIL_SENSOR_UPDATED_XGYRO | mavlink.HIL_SENSOR_UPDATED_YGYRO | mavlink.HIL_SENSOR_UPDATED_ZGYRO
    | mavlink.HIL_SENSOR_UPDATED_XMAG | mavlink.HIL_SENSOR_UPDATED_YMAG | mavlink.HIL_SENSOR_UPDATED_ZMAG
    | mavlink.HIL_SENSOR_UPDATED_ABS_PRESSURE | mavlink.HIL_SENSOR_UPDATED_DIFF_PRESSURE
    | mavlink.HIL_SENSOR_UPDATED_PRESSURE_ALT | mavlink.HIL_SENSOR_UPDATED_TEMPERATURE
)
_UNKNOWN_COV = [math.nan] + [0.0] * 20  # MAVLink: first element NaN = covariance unknown
_ESTIMATOR_MOCAP = 6  # MAV_ESTIMATOR_TYPE_MOCAP: full-precision ground truth, like motion capture
TX_BUFFER_LIMIT = 256 * 1024  # bytes queued for a peer that does not read before frames are dropped


def limited_log(logger: logging.Logger) -> LimitedLog:
    """The plant process's log of repeating problems: the 1st..5th occurrence of an event, then every
    100th, as WARNING; ``.so_far(count, msg, *args)`` appends the count."""
    return LimitedLog(logger, first=5, every=100)


_limited = limited_log(log)


# --- pure message functions ----------------------------------------------------------------------------

@dataclass(frozen=True)
class SensorSetup:
    """What the sensor messages need besides the state: home point, gravity (m/s^2), noise + its RNG,
    and ``odometry_rng``: with ``noise``, the generator of ODOMETRY's noise (None: ODOMETRY exact)."""

    home: geo.Home = geo.DEFAULT_HOME
    g: float = sensors.G0
    noise: sensors.SensorNoise | None = None
    rng: np.random.Generator | None = None
    odometry_rng: np.random.Generator | None = None


class _Frame(NamedTuple):
    """How one message type of the step goes on the wire: its payload ``struct`` (pymavlink's, fields
    in wire order), id (low 16 bits, high 8 bits) and CRC extra (one byte)."""

    packer: struct.Struct
    id_low: int
    id_high: int
    crc_extra: bytes


def _frame(cls, wire_order: tuple) -> _Frame:
    """The :class:`_Frame` of pymavlink message class ``cls``, whose fields in wire order must be
    ``wire_order`` (the order :func:`encode_step` passes its values in)."""
    if tuple(cls.ordered_fieldnames) != wire_order:
        raise RuntimeError(f"{cls.msgname}: pymavlink's wire order {cls.ordered_fieldnames} is not {wire_order}")
    return _Frame(cls.unpacker, cls.id & 0xFFFF, cls.id >> 16, bytes((cls.crc_extra,)))


_ODOMETRY = _frame(mavlink.MAVLink_odometry_message, (
    "time_usec", "x", "y", "z", "q", "vx", "vy", "vz", "rollspeed", "pitchspeed", "yawspeed", "pose_covariance",
    "velocity_covariance", "frame_id", "child_frame_id", "reset_counter", "estimator_type", "quality"))
_HIL_STATE_QUATERNION = _frame(mavlink.MAVLink_hil_state_quaternion_message, (
    "time_usec", "attitude_quaternion", "rollspeed", "pitchspeed", "yawspeed", "lat", "lon", "alt", "vx", "vy",
    "vz", "ind_airspeed", "true_airspeed", "xacc", "yacc", "zacc"))
_HIL_GPS = _frame(mavlink.MAVLink_hil_gps_message, (
    "time_usec", "lat", "lon", "alt", "eph", "epv", "vel", "vn", "ve", "vd", "cog", "fix_type",
    "satellites_visible", "id", "yaw"))
_HIL_SENSOR = _frame(mavlink.MAVLink_hil_sensor_message, (
    "time_usec", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag", "zmag", "abs_pressure",
    "diff_pressure", "pressure_alt", "temperature", "fields_updated", "id"))
# ODOMETRY's fields after the twist: both covariances unknown, the frames, reset counter, estimator, quality
_ODOMETRY_TAIL = tuple(_UNKNOWN_COV) * 2 + (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, 0,
                                            _ESTIMATOR_MOCAP, 100)
_V2_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid low 16 + high 8
_CRC = struct.Struct("<H")
_crc16 = fastcrc.crc16.mcrf4xx


def _append_frame(out: bytearray, mav, frame: _Frame, *values) -> None:
    """Append to ``out`` the unsigned MAVLink 2 frame of ``values`` (wire order) as pymavlink's
    ``msg.pack(mav)`` builds it (payload's trailing zero bytes stripped, at least one kept; CRC-16/
    MCRF4XX with the CRC extra), and count it sent as ``MAVLink.send`` does: the sequence number
    advances (``pack`` alone leaves it, and the receiver would see every frame with the same seq)."""
    payload = frame.packer.pack(*values).rstrip(b"\x00") or b"\x00"
    header = _V2_HEADER.pack(mavlink.PROTOCOL_MARKER_V2, len(payload), 0, 0, mav.seq, mav.srcSystem,
                             mav.srcComponent, frame.id_low, frame.id_high)
    body = header[1:] + payload
    n = len(out)
    out += header[:1]
    out += body
    out += _CRC.pack(_crc16(frame.crc_extra, _crc16(body, 0xFFFF)))
    mav.seq = (mav.seq + 1) % 256
    mav.total_packets_sent += 1
    mav.total_bytes_sent += len(out) - n


def step_values(state: PlantState, setup: SensorSetup, *, with_gps: bool, bounded: bool = False):
    """One step's sensor values: the ``sensors.HilFrame`` of ``state`` and ODOMETRY's pose and twist
    (position NED m, quaternion NED->FRD, velocity FRD m/s, rates FRD rad/s), with the in-process
    loop's odometry noise on the last four when ``setup`` has it. ``bounded``: ``state`` has been
    through ``sensors.bounded_state`` already."""
    frame_of = sensors.hil_frame_from_bounded if bounded else sensors.hil_frame_from_state
    f = frame_of(state, home=setup.home, g=setup.g, with_gps=with_gps, noise=setup.noise, rng=setup.rng)
    p, q, v, w = f.pos_ned, f.q_ned_frd, f.vel_frd, f.rates_frd
    if setup.noise is not None and setup.odometry_rng is not None:
        # white and isotropic, so the same on the body-frame velocity
        odo = sensors.noisy_odometry(sensors.Odometry(state.time_us, np.asarray(p, np.float32),
                                                      np.asarray(q, np.float32), np.asarray(v, np.float32),
                                                      np.asarray(w, np.float32)),
                                     setup.noise, setup.odometry_rng)
        p, q, v, w = (odo.position_ned.tolist(), odo.q_ned_frd.tolist(), odo.velocity_ned.tolist(),
                      odo.rates_frd.tolist())
    return f, (p, q, v, w)


def encode_step(mav, state: PlantState, setup: SensorSetup, *, with_gps: bool, bounded: bool = False) -> bytes:
    """The bytes of one step's messages, all stamped ``state.time_us``: ODOMETRY, HIL_STATE_QUATERNION,
    HIL_GPS (when ``with_gps``), HIL_SENSOR last. ``mav`` gives the ids and sequence numbers (and counts
    the frames sent); the frames are those pymavlink's encoders pack (unsigned MAVLink 2; the unit tests
    compare them byte for byte), packed here with pymavlink's payload structs straight from the values.
    ``bounded``: ``state`` has been through ``sensors.bounded_state`` already.

    ODOMETRY's float32 fields round the float64 values exactly as ``sensors.odometry_from_state`` does."""
    t = state.time_us
    f, (p, q, v, w) = step_values(state, setup, with_gps=with_gps, bounded=bounded)
    out = bytearray()
    _append_frame(out, mav, _ODOMETRY, t, *p, *q, *v, *w, *_ODOMETRY_TAIL)
    _append_frame(out, mav, _HIL_STATE_QUATERNION, t, *q, *w, f.lat_e7, f.lon_e7, f.alt_mm, *f.vel_ned_cms, 0, 0,
                  *f.accel_frd_mg)
    fix = f.gps
    if fix is not None:
        _append_frame(out, mav, _HIL_GPS, t, fix.lat_e7, fix.lon_e7, fix.alt_mm, fix.eph, fix.epv, fix.vel_cms,
                      fix.vn_cms, fix.ve_cms, fix.vd_cms, fix.cog_cdeg, fix.fix_type, fix.satellites, 0, 0)
    acc, gyro, mag, baro = f.accel_frd, f.gyro_frd, f.mag_frd, f.baro
    _append_frame(out, mav, _HIL_SENSOR, t, *acc, *gyro, *mag, baro.pressure_hpa, 0.0, baro.altitude_m,
                  baro.temperature_c, HIL_SENSOR_FIELDS, 0)
    return bytes(out)


def odometry_from_message(msg) -> Odometry:
    """A received MAVLink ODOMETRY -> ``sensors.Odometry`` (velocity back in world NED).

    Accepts the twist in MAV_FRAME_BODY_FRD (what this plant sends) or MAV_FRAME_LOCAL_NED; the pose
    must be MAV_FRAME_LOCAL_NED. Raises ValueError for other frames."""
    if msg.frame_id != mavlink.MAV_FRAME_LOCAL_NED:
        raise ValueError(f"ODOMETRY frame_id {msg.frame_id}: only MAV_FRAME_LOCAL_NED is supported")
    f32 = np.float32
    q = np.array(msg.q, dtype=f32)
    v = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
    if msg.child_frame_id == mavlink.MAV_FRAME_BODY_FRD:
        v = matvec(frames.rotation_zyx(*frames.euler_from_quaternion(q)), np.asarray(v, dtype=float))
    elif msg.child_frame_id != mavlink.MAV_FRAME_LOCAL_NED:
        raise ValueError(f"ODOMETRY child_frame_id {msg.child_frame_id}: expected BODY_FRD or LOCAL_NED")
    return Odometry(
        time_us=int(msg.time_usec),
        position_ned=np.array([msg.x, msg.y, msg.z], dtype=f32),
        q_ned_frd=q,
        velocity_ned=v.astype(f32),
        rates_frd=np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed], dtype=f32),
    )


class BadActuatorError(ValueError):
    """A HIL_ACTUATOR_CONTROLS whose motor commands cannot be used (non-finite)."""


@dataclass(frozen=True)
class ActuatorCommand:
    """Motor commands 0..1 (PX4 quad-X order) answering the step stamped ``time_us``.

    ``clamped``: some value was outside 0..1 and was clamped. ``lockstep``: flags bit 0."""

    time_us: int
    motors: tuple
    lockstep: bool
    clamped: bool = False


def actuator_command_from_message(msg) -> ActuatorCommand:
    """Validate a HIL_ACTUATOR_CONTROLS: non-finite motor values raise :class:`BadActuatorError`
    (the whole message is rejected), values outside 0..1 are clamped (``clamped`` is set)."""
    return actuator_command(msg.time_usec, msg.controls[:N_MOTORS], msg.flags)


def actuator_command(time_usec: int, controls, flags: int) -> ActuatorCommand:
    """:func:`actuator_command_from_message` of the fields ``time_usec``, ``controls[:N_MOTORS]``, ``flags``."""
    raw = controls
    if not all(math.isfinite(v) for v in raw):
        raise BadActuatorError(f"non-finite motor command {list(raw)!r} at time_usec {time_usec}")
    motors = tuple(min(1.0, max(0.0, float(v))) for v in raw)
    clamped = any(m != v for m, v in zip(motors, raw))
    return ActuatorCommand(int(time_usec), motors, bool(flags & LOCKSTEP_FLAG), clamped)


_ACTUATOR = mavlink.MAVLink_hil_actuator_controls_message
_ACTUATOR_PAYLOAD = _ACTUATOR.unpacker  # time_usec, flags, controls[16], mode (wire order)
_ACTUATOR_CRC_EXTRA = bytes((_ACTUATOR.crc_extra,))
_V2_FRAME_OVERHEAD = 12  # MAVLink 2 header (10 bytes) and CRC (2), unsigned


def leading_actuator_frames(data: bytes) -> tuple[list, int]:
    """The unsigned MAVLink 2 HIL_ACTUATOR_CONTROLS frames with a valid CRC at the start of ``data``, as
    (time_usec, controls[:N_MOTORS], flags) tuples (the values pymavlink decodes), and the number of
    bytes they take. It stops at the first byte that does not start such a frame (another message, a
    signed or partial frame, garbage): those bytes are the MAVLink parser's. The autopilot's reply of
    a step is one such frame, decoded here in a few struct calls instead of pymavlink's parser."""
    out, i, n = [], 0, len(data)
    size = _ACTUATOR_PAYLOAD.size
    while n - i >= _V2_FRAME_OVERHEAD and data[i] == mavlink.PROTOCOL_MARKER_V2 and data[i + 2] == 0:
        length = data[i + 1]
        end = i + _V2_FRAME_OVERHEAD + length
        if (end > n or length > size or data[i + 7] != _ACTUATOR.id & 0xFF or data[i + 8] != (_ACTUATOR.id >> 8) & 0xFF
                or data[i + 9] != _ACTUATOR.id >> 16):
            break
        body = data[i + 1:end - 2]
        if _crc16(_ACTUATOR_CRC_EXTRA, _crc16(body, 0xFFFF)) != _CRC.unpack_from(data, end - 2)[0]:
            break
        fields = _ACTUATOR_PAYLOAD.unpack(body[9:] + bytes(size - length))  # MAVLink 2: trailing zeros cut
        out.append((fields[0], fields[2:2 + N_MOTORS], fields[1]))
        i = end
    return out, i


@dataclass(frozen=True)
class RejectedCommand:
    """A HIL_ACTUATOR_CONTROLS that was rejected; it still answers the step ``time_us``."""

    time_us: int
    reason: str


# --- the TCP server --------------------------------------------------------------------------------------

class SimLink:
    """TCP server of the PX4 simulator API; one autopilot connection at a time.

    ``counters`` (ints): connections, disconnects, rejected_connections (a second autopilot),
    bad_frames (garbled bytes / bad CRC / unknown id), ignored_messages (valid MAVLink, not for us),
    bad_actuator (non-finite, rejected), clamped_actuator, tx_dropped (frames not sent to a peer
    that does not read).
    """

    def __init__(self, host: str, port: int, sysid: int) -> None:
        self.host = host
        self.port = port
        self.sysid = sysid
        self.mav = new_mavlink(sysid, COMP_SIM)  # the one packer: sequence numbers, ids
        self._listen: socket.socket | None = None
        self._sock: socket.socket | None = None
        self._parser = None
        self._tx = bytearray()
        self.peer: str | None = None
        self.counters = {k: 0 for k in ("connections", "disconnects", "rejected_connections", "bad_frames",
                                        "ignored_messages", "bad_actuator", "clamped_actuator", "tx_dropped")}

    # lifecycle
    def open(self) -> "SimLink":
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((self.host, self.port))
        except OSError as exc:
            s.close()
            raise OSError(exc.errno, f"cannot listen on TCP {self.host}:{self.port}: {exc.strerror}") from None
        s.listen(4)
        s.setblocking(False)
        self._listen = s
        self.port = s.getsockname()[1]  # the real port when 0 was asked
        log.info("PX4 simulator API listening on tcp %s:%d", self.host, self.port)
        return self

    def close(self) -> None:
        self._drop_client("plant stopping")
        if self._listen is not None:
            self._listen.close()
            self._listen = None

    def __enter__(self) -> "SimLink":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def connected(self) -> bool:
        return self._sock is not None

    # connections
    def poll_accept(self) -> bool:
        """Accept a pending connection (non-blocking). Returns True when a new autopilot connected.
        While one is connected, further connections are accepted and closed at once (counted)."""
        if self._listen is None:
            return False
        accepted = False
        while True:
            try:
                conn, addr = self._listen.accept()
            except (BlockingIOError, InterruptedError):
                return accepted
            if self._sock is not None:
                self.counters["rejected_connections"] += 1
                log.warning("rejected a second autopilot connection from %s:%d (one at a time; %s is connected)",
                            addr[0], addr[1], self.peer)
                conn.close()
                continue
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._sock = conn
            self._parser = new_mavlink(self.sysid, COMP_SIM)
            self._tx.clear()
            self.peer = f"{addr[0]}:{addr[1]}"
            self.counters["connections"] += 1
            log.info("autopilot connected from %s", self.peer)
            accepted = True

    def drop_client(self, why: str) -> None:
        """Close the autopilot's connection (if any); the server goes on listening."""
        self._drop_client(why)

    def _drop_client(self, why: str) -> None:
        if self._sock is None:
            return
        try:
            self._sock.close()
        finally:
            log.info("autopilot %s disconnected (%s)", self.peer, why)
            self._sock = None
            self._parser = None
            self._tx.clear()
            self.peer = None
            self.counters["disconnects"] += 1

    # sending
    def send(self, data: bytes) -> None:
        """Queue ``data`` (whole frames) and send what the socket takes now; never blocks. If the peer
        has not read the last ``TX_BUFFER_LIMIT`` bytes, ``data`` is dropped and counted."""
        if self._sock is None:
            return
        if len(self._tx) > TX_BUFFER_LIMIT:
            self.counters["tx_dropped"] += 1
            _limited.so_far(self.counters["tx_dropped"], "autopilot is not reading: step messages dropped")
            return
        self._tx += data
        self._flush()

    def _flush(self) -> None:
        while self._tx and self._sock is not None:
            try:
                n = self._sock.send(self._tx)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self._drop_client(f"send failed: {exc}")
                return
            del self._tx[:n]

    # receiving
    def poll(self, timeout_s: float) -> list:
        """Wait up to ``timeout_s`` (wall clock; 0 = just look) for data from the autopilot and return
        the HIL_ACTUATOR_CONTROLS in it, as :class:`ActuatorCommand` or :class:`RejectedCommand`,
        in arrival order. Returns early as soon as something arrived; [] on timeout or disconnect."""
        sock = self._sock
        if sock is None:
            return []
        wlist = [sock] if self._tx else []
        try:
            readable, writable, _ = select.select([sock], wlist, [], max(0.0, timeout_s))
        except (OSError, ValueError) as exc:
            self._drop_client(f"select failed: {exc}")
            return []
        if writable:
            self._flush()
        if not readable:
            return []
        try:
            data = sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError as exc:
            self._drop_client(f"receive failed: {exc}")
            return []
        if not data:
            self._drop_client("connection closed by peer")
            return []
        return self._decode(data)

    def _decode(self, data: bytes) -> list:
        """The commands in ``data``: the whole actuator frames at its start directly (when the parser
        holds no partial frame), the rest through pymavlink's parser (ids, garbage, partial frames)."""
        out = []
        if self._parser.buf_len() == 0:
            frames_, used = leading_actuator_frames(data)
            for time_usec, controls, flags in frames_:
                self._take_actuator(out, time_usec, controls, flags)
            if used == len(data):
                return out
            data = data[used:]
        try:
            msgs = self._parser.parse_buffer(data) or []
        except Exception as exc:  # noqa: BLE001 - a parser error must never stop the plant
            self.counters["bad_frames"] += 1
            _limited.so_far(self.counters["bad_frames"], "MAVLink parser error, bytes dropped: %s", exc)
            self._parser = new_mavlink(self.sysid, COMP_SIM)
            return out
        for m in msgs:
            mid = m.get_msgId()
            if mid == mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                self._take_actuator(out, m.time_usec, m.controls[:N_MOTORS], m.flags)
            elif mid < 0 or m.get_type() == "BAD_DATA":
                self.counters["bad_frames"] += 1
                _limited.so_far(self.counters["bad_frames"], "garbled MAVLink dropped: %s",
                                getattr(m, "reason", "bad data"))
            else:
                self.counters["ignored_messages"] += 1  # e.g. HEARTBEAT: valid, nothing to do
        return out

    def _take_actuator(self, out: list, time_usec: int, controls, flags: int) -> None:
        """Validate one HIL_ACTUATOR_CONTROLS and append its command (or its rejection) to ``out``."""
        try:
            cmd = actuator_command(time_usec, controls, flags)
        except BadActuatorError as exc:
            self.counters["bad_actuator"] += 1
            _limited.so_far(self.counters["bad_actuator"], "HIL_ACTUATOR_CONTROLS rejected: %s", exc)
            out.append(RejectedCommand(int(time_usec), str(exc)))
            return
        if cmd.clamped:
            self.counters["clamped_actuator"] += 1
            _limited.so_far(self.counters["clamped_actuator"], "HIL_ACTUATOR_CONTROLS out of 0..1 clamped: %s",
                            list(controls))
        out.append(cmd)

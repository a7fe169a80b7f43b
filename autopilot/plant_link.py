"""The autopilot's side of the PX4 simulator MAVLink API: a TCP client to the plant (``4560 + i``).

The plant (``uam-sim``) is the TCP server. This module only moves and decodes bytes:

* it connects, and after a loss reconnects, retrying every ``retry_wall_s`` (wall time) until the
  plant is up; :meth:`PlantLink.poll_connect` is non-blocking between attempts;
* it decodes ODOMETRY (331, full-precision pose: the default state source), HIL_SENSOR (its
  ``time_usec`` is the autopilot's only clock), HIL_GPS and HIL_STATE_QUATERNION;
* per HIL_SENSOR it yields one :class:`SensorStep`; the caller runs the vehicle and answers with
  exactly one :meth:`PlantLink.send_actuators` (HIL_ACTUATOR_CONTROLS, ``time_usec = t_k``, flags bit 0 =
  lockstep). The plant sends ODOMETRY *before* the HIL_SENSOR of the same step (ARCHITECTURE.md).

Frames: ODOMETRY arrives in NED/FRD; :func:`odometry_from_payload` returns ``uam_sitl.plant.sensors.Odometry``
(NED position, FRD->NED quaternion [w, x, y, z], NED velocity, FRD body rates), which
``uam_sitl.control.estimator.estimate_from_odometry`` turns into the model-frame estimate.
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import time
from dataclasses import dataclass

import numpy as np

from uam_sitl.contracts import geo, mavframe
from uam_sitl.contracts.logutil import LimitedLog
from uam_sitl.contracts.mav import COMP_AUTOPILOT, mavlink, new_mavlink
from uam_sitl.plant.sensors import Odometry

log = logging.getLogger("autopilot.plant_link")
_limited = LimitedLog(log, first=10, every=1000)
_first_only = LimitedLog(log, first=10, every=None)
_retries = LimitedLog(log, first=1, every=100, level=logging.INFO)  # a plant not up yet is normal at start

# a refused connect on loopback costs microseconds: retry often, so a plant that starts listening just
# after the autopilot's first try (every stack start) is connected within 50 ms, not half a second
RETRY_WALL_S = 0.05
CONNECT_TIMEOUT_WALL_S = 0.2
LOCKSTEP_FLAG = 1  # HIL_ACTUATOR_CONTROLS.flags bit 0
TX_QUEUE_MAX = 1 << 20  # bytes of actuator messages kept while the plant does not read
N_MOTORS = 4


@dataclass(frozen=True)
class SensorStep:
    """One plant step as the autopilot sees it at HIL_SENSOR(t_k).

    time_us: t_k (sim time, us). odometry: the newest ODOMETRY (None if none yet), with its own time.
    hil_sensor, hil_gps, hil_state: the newest message of each kind as a :class:`LazyMessage`
    (``.get()`` decodes it with pymavlink on first use) or None.
    """

    time_us: int
    odometry: Odometry | None
    hil_sensor: object
    hil_gps: object | None
    hil_state: object | None
    advances: bool = True  # False when t_k did not increase within this connection (answer, do not step)


class LazyMessage:
    """A received frame whose CRC was checked; decoded into a pymavlink message on first ``get()``."""

    __slots__ = ("frame", "_mav", "_msg")

    def __init__(self, frame: bytes, mav) -> None:
        self.frame = frame
        self._mav = mav
        self._msg = None

    def get(self):
        if self._msg is None:
            self._msg = self._mav.decode(bytearray(self.frame))
        return self._msg


_ODO = mavlink.MAVLink_odometry_message
_HIL_SENSOR = mavlink.MAVLink_hil_sensor_message
# ODOMETRY in wire order: time, x y z, q[4], vx vy vz, rates[3], 2 x 21 covariances, frame ids, ... (checked)
assert _ODO.unpacker.format == "<Qfff4fffffff21f21fBBBBb", "pymavlink's ODOMETRY layout changed"
_ODO_SIZE = _ODO.unpacker.size
_TIME_US = struct.Struct("<Q")
_mcrf4xx = mavlink.mcrf4xx  # the CRC pymavlink uses (C, from fastcrc when installed)
# msgid -> (CRC extra byte, full payload size) of the messages the plant sends every step
_KNOWN = {cls.id: (bytes((cls.crc_extra,)), cls.unpacker.size) for cls in (
    _ODO, _HIL_SENSOR, mavlink.MAVLink_hil_gps_message, mavlink.MAVLink_hil_state_quaternion_message)}
_FRAME_LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED
_FRAME_BODY_FRD = mavlink.MAV_FRAME_BODY_FRD
_ACT = mavlink.MAVLink_hil_actuator_controls_message
# HIL_ACTUATOR_CONTROLS in wire order: time_usec, flags, controls[16], mode (checked)
assert _ACT.unpacker.format == "<QQ16fB", "pymavlink's HIL_ACTUATOR_CONTROLS layout changed"
_ACT_PLAN = mavframe.PLANS[_ACT]
_UNUSED_CONTROLS = (0.0,) * (16 - N_MOTORS)


def actuator_controls(motors, armed: bool, custom_mode_enabled: bool = True) -> tuple[list, int]:
    """HIL_ACTUATOR_CONTROLS' controls[0..3] (``motors`` clamped to 0..1, non-finite ones 0) and mode
    (SAFETY_ARMED when ``armed``, CUSTOM_MODE_ENABLED)."""
    controls = []
    values = motors.tolist() if isinstance(motors, np.ndarray) else motors  # Python floats: no numpy scalars
    for i in range(N_MOTORS):
        v = float(values[i])
        controls.append(min(1.0, max(0.0, v)) if math.isfinite(v) else 0.0)
    mode = (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0) | (
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED if custom_mode_enabled else 0)
    return controls, mode


def actuator_payload(time_us: int, motors, armed: bool) -> bytes:
    """The MAVLink 2 payload of :meth:`PlantLink.actuator_message` (same fields, trailing zeros
    stripped), packed without building the message: the reply of every step."""
    controls, mode = actuator_controls(motors, armed)
    return _ACT.unpacker.pack(int(time_us), LOCKSTEP_FLAG, *controls, *_UNUSED_CONTROLS, mode).rstrip(b"\x00") \
        or b"\x00"


def odometry_from_payload(payload: bytes) -> Odometry:
    """ODOMETRY payload (MAVLink 2, zero-padded to full length) -> ``Odometry``: the hot path of every
    step, the same result as ``uam_sitl.sim.sim_link.odometry_from_message`` (pose LOCAL_NED; twist
    BODY_FRD, rotated into NED, or LOCAL_NED). ValueError for other frames, non-finite fields or a
    non-unit quaternion."""
    f = _ODO.unpacker.unpack(payload)
    frame_id, child = f[56], f[57]
    if frame_id != _FRAME_LOCAL_NED:
        raise ValueError(f"ODOMETRY frame_id {frame_id}: only MAV_FRAME_LOCAL_NED is supported")
    # 13 float32 values sum to a finite float64 exactly when each is finite (one check, not 13)
    if not math.isfinite(sum(f[1:14])):
        raise ValueError("ODOMETRY with non-finite fields")
    w, x, y, z = f[4:8]
    n2 = w * w + x * x + y * y + z * z
    if not 0.81 < n2 < 1.21:
        raise ValueError(f"ODOMETRY quaternion not unit: {f[4:8]}")
    vx, vy, vz = f[8:11]
    if child == _FRAME_BODY_FRD:  # v_ned = R(q) v_frd, q normalised
        s = 2.0 / n2
        vx, vy, vz = (
            (1 - s * (y * y + z * z)) * vx + s * (x * y - w * z) * vy + s * (x * z + w * y) * vz,
            s * (x * y + w * z) * vx + (1 - s * (x * x + z * z)) * vy + s * (y * z - w * x) * vz,
            s * (x * z - w * y) * vx + s * (y * z + w * x) * vy + (1 - s * (x * x + y * y)) * vz,
        )
    elif child != _FRAME_LOCAL_NED:
        raise ValueError(f"ODOMETRY child_frame_id {child}: expected BODY_FRD or LOCAL_NED")
    v = np.array((*f[1:8], vx, vy, vz, *f[11:14]), dtype=np.float32)  # one array; the fields are views of it
    return Odometry(time_us=f[0], position_ned=v[0:3], q_ned_frd=v[3:7], velocity_ned=v[7:10], rates_frd=v[10:13])


def odometry_from_hil_state(msg, home: geo.Home) -> Odometry:
    """HIL_STATE_QUATERNION (ground truth quantised to degE7 / mm / cm/s) -> ``Odometry``: the fallback
    state source. Position from latitude/longitude/altitude through ``uam_sitl.contracts.geo`` (NED about ``home``)."""
    north, east, down = geo.ned_from_geodetic(home, geo.from_e7(msg.lat), geo.from_e7(msg.lon), msg.alt / 1000.0)
    f32 = np.float32
    q = np.array(msg.attitude_quaternion, dtype=f32)
    if not (np.all(np.isfinite(q)) and 0.9 < float(np.linalg.norm(q.astype(float))) < 1.1):  # no float32 overflow
        raise ValueError(f"HIL_STATE_QUATERNION quaternion not unit: {q}")
    rates = np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed], dtype=f32)
    if not np.all(np.isfinite(rates)):
        raise ValueError("HIL_STATE_QUATERNION with non-finite rates")
    return Odometry(time_us=int(msg.time_usec), position_ned=np.array([north, east, down], dtype=f32),
                    q_ned_frd=q, velocity_ned=np.array([msg.vx, msg.vy, msg.vz], dtype=f32) / f32(100.0),
                    rates_frd=rates)


class PlantLink:
    """TCP client to the plant. ``poll_connect(wall_s)`` (re)connects; ``read()`` returns the
    :class:`SensorStep` s completed by the bytes that arrived; ``send_actuators`` answers one step.
    ``connected``/``disconnected`` transitions are reported by :meth:`take_link_news`."""

    def __init__(self, host: str, port: int, sysid: int, *, retry_wall_s: float = RETRY_WALL_S) -> None:
        self.host = host
        self.port = int(port)
        self.sysid = sysid
        self.retry_wall_s = retry_wall_s
        self._sock: socket.socket | None = None
        self._mav = new_mavlink(sysid, COMP_AUTOPILOT)
        self._next_attempt_wall = 0.0
        self._news: list[bool] = []
        self._buf = bytearray()
        self._tx = bytearray()
        self.odometry: Odometry | None = None
        self._hil_gps: LazyMessage | None = None
        self._hil_state: LazyMessage | None = None
        self._hil_sensor: LazyMessage | None = None
        self.last_sensor_time_us: int | None = None
        self.last_tx_perf_ns = 0  # time.perf_counter_ns() of the last actuator message sent (benchmarks)
        self.counters = {
            "connects": 0, "disconnects": 0, "connect_failures": 0, "rx_messages": 0, "rx_bad": 0,
            "rx_ignored": 0, "bad_odometry": 0, "sensor_steps": 0, "sensor_time_not_increasing": 0,
            "tx_actuators": 0, "tx_errors": 0, "tx_queued": 0, "tx_dropped": 0,
        }

    # --- connection -------------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._sock is not None

    def fileno(self) -> int:
        if self._sock is None:
            raise ValueError("plant link is not connected")
        return self._sock.fileno()

    def poll_connect(self, wall_s: float) -> bool:
        """Try to connect if not connected and the retry interval passed; True when connected."""
        if self._sock is not None:
            return True
        if wall_s < self._next_attempt_wall:
            return False
        self._next_attempt_wall = wall_s + self.retry_wall_s
        try:
            sock = socket.create_connection((self.host, self.port), timeout=CONNECT_TIMEOUT_WALL_S)
        except OSError as exc:
            self.counters["connect_failures"] += 1
            _retries(self.counters["connect_failures"], "plant %s:%d not reachable yet (%s), retrying every %.2f s",
                     self.host, self.port, exc, self.retry_wall_s)
            return False
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        self._sock = sock
        self._mav = new_mavlink(self.sysid, COMP_AUTOPILOT)  # fresh parser for a fresh stream
        self._buf = bytearray()
        self._tx = bytearray()
        self.last_sensor_time_us = None
        self.odometry = None
        self.counters["connects"] += 1
        self._news.append(True)
        log.info("plant link connected to %s:%d", self.host, self.port)
        return True

    def _lost(self, why: str) -> None:
        if self._sock is None:
            return
        try:
            self._sock.close()
        finally:
            self._sock = None
        self.counters["disconnects"] += 1
        self._news.append(False)
        log.warning("plant link lost (%s); reconnecting", why)

    def take_link_news(self) -> list[bool]:
        """Connection changes since the last call, in order (True = connected, False = lost)."""
        news, self._news = self._news, []
        return news

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    # --- receive -------------------------------------------------------------------------------------
    def read(self) -> list[SensorStep]:
        """Read what is available (non-blocking) and return one SensorStep per HIL_SENSOR in it."""
        steps: list[SensorStep] = []
        if self._sock is None:
            return steps
        try:
            data = self._sock.recv(1 << 16)
        except (BlockingIOError, InterruptedError):
            return steps
        except OSError as exc:
            self._lost(str(exc))
            return steps
        if not data:
            self._lost("closed by the plant")
            return steps
        return self.feed(data)

    def feed(self, data: bytes) -> list[SensorStep]:
        """Take bytes of the plant's stream (any split); one SensorStep per completed HIL_SENSOR."""
        self._buf += data
        steps = []
        for msgid, frame, payload in self._frames():
            step = self._take(msgid, frame, payload)
            if step is not None:
                steps.append(step)
        return steps

    def _frames(self):
        """Complete MAVLink 2 frames in the buffer with a good CRC: (msgid, frame, zero-padded payload).
        Garbage, bad CRCs and unknown ids are counted (``rx_bad``) and skipped, resyncing byte-wise."""
        data = bytes(self._buf)
        n = len(data)
        i = 0
        out = []
        while True:
            j = data.find(b"\xfd", i)
            if j < 0:
                if i < n:
                    self.counters["rx_bad"] += 1
                i = n
                break
            if j > i:
                self.counters["rx_bad"] += 1  # bytes that are not a frame
            if n - j < 12:
                i = j
                break
            plen = data[j + 1]
            flen = 12 + plen + (13 if data[j + 2] & 1 else 0)
            if n - j < flen:
                i = j
                break
            msgid = data[j + 7] | (data[j + 8] << 8) | (data[j + 9] << 16)
            known = _KNOWN.get(msgid)
            if known is None:
                cls = mavlink.mavlink_map.get(msgid)
                known = (bytes((cls.crc_extra,)), cls.unpacker.size) if cls is not None else None
            end = j + 10 + plen
            if known is None or _mcrf4xx(known[0], _mcrf4xx(data[j + 1:end], 0xFFFF)) != \
                    data[end] | (data[end + 1] << 8):
                self.counters["rx_bad"] += 1
                i = j + 1  # not a frame after all: look for the next start byte
                continue
            payload = data[j + 10:end]
            if plen < known[1]:
                payload += bytes(known[1] - plen)  # MAVLink 2 drops trailing zero bytes
            out.append((msgid, data[j:j + flen], payload))
            i = j + flen
        del self._buf[:i]
        return out

    def _take(self, msgid: int, frame: bytes, payload: bytes) -> SensorStep | None:
        """Take one frame; a HIL_SENSOR completes a step. Only ODOMETRY and HIL_SENSOR's time are
        decoded here (every step); the other messages are decoded when someone uses them."""
        self.counters["rx_messages"] += 1
        if msgid == mavlink.MAVLINK_MSG_ID_ODOMETRY:
            try:
                self.odometry = odometry_from_payload(payload[:_ODO_SIZE])
            except ValueError as exc:
                self.counters["bad_odometry"] += 1
                _first_only(self.counters["bad_odometry"], "plant link: dropped ODOMETRY: %s", exc)
            return None
        if msgid == mavlink.MAVLINK_MSG_ID_HIL_SENSOR:
            t = _TIME_US.unpack_from(payload)[0]
            advances = self.last_sensor_time_us is None or t > self.last_sensor_time_us
            if not advances:
                self.counters["sensor_time_not_increasing"] += 1
                n = self.counters["sensor_time_not_increasing"]
                _limited(n, "plant link: HIL_SENSOR time %d after %d (%d so far)", t, self.last_sensor_time_us, n)
            else:
                self.last_sensor_time_us = t
            self._hil_sensor = LazyMessage(frame, self._mav)
            self.counters["sensor_steps"] += 1
            return SensorStep(t, self.odometry, self._hil_sensor, self._hil_gps, self._hil_state, advances)
        if msgid == mavlink.MAVLINK_MSG_ID_HIL_GPS:
            self._hil_gps = LazyMessage(frame, self._mav)
        elif msgid == mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
            self._hil_state = LazyMessage(frame, self._mav)
        else:
            self.counters["rx_ignored"] += 1
        return None

    @property
    def hil_gps(self):
        """The newest HIL_GPS (decoded pymavlink message) or None."""
        return self._hil_gps.get() if self._hil_gps is not None else None

    @property
    def hil_state(self):
        """The newest HIL_STATE_QUATERNION (decoded pymavlink message) or None."""
        return self._hil_state.get() if self._hil_state is not None else None

    # --- send -------------------------------------------------------------------------------------------
    def actuator_message(self, time_us: int, motors, armed: bool, custom_mode_enabled: bool = True):
        """HIL_ACTUATOR_CONTROLS for step ``time_us``: controls[0..3] = motors (0..1), lockstep flag."""
        controls, mode = actuator_controls(motors, armed, custom_mode_enabled)
        return _ACT(int(time_us), controls + list(_UNUSED_CONTROLS), mode, LOCKSTEP_FLAG)

    def send_actuators(self, time_us: int, motors, armed: bool) -> bool:
        """Answer step ``time_us``; motors are forced off when not ``armed``. False if not sent.

        Never blocks: what the socket does not take now stays queued (whole frames, in order) and goes
        out first next time; a plant that stops reading for ``TX_QUEUE_MAX`` bytes loses the queue
        (counted) rather than stalling the loop."""
        if self._sock is None:
            return False
        if not armed:
            motors = (0.0,) * N_MOTORS
        mav = self._mav
        body = actuator_payload(time_us, motors, armed)
        buf = mavframe.frame(_ACT_PLAN, body, mav.seq, mav.srcSystem, mav.srcComponent)
        mav.seq = (mav.seq + 1) % 256
        if len(self._tx) > TX_QUEUE_MAX:
            self.counters["tx_dropped"] += 1
            self._tx.clear()
        self._tx += buf
        try:
            sent = self._sock.send(self._tx)
        except BlockingIOError:
            sent = 0
        except OSError as exc:
            self.counters["tx_errors"] += 1
            self._lost(str(exc))
            return False
        del self._tx[:sent]
        if self._tx:
            self.counters["tx_queued"] += 1
        self.counters["tx_actuators"] += 1
        self.last_tx_perf_ns = time.perf_counter_ns()
        return True

"""The autopilot's side of the PX4 simulator MAVLink API: a TCP client to the plant (``4560 + i``).

The plant (``uam-sim``) is the TCP server. This module only moves and decodes bytes:

* it connects, and after a loss reconnects, retrying every ``retry_wall_s`` (wall time) until the
  plant is up; :meth:`PlantLink.poll_connect` is non-blocking between attempts;
* it decodes ODOMETRY (331, full-precision pose: the default state source), HIL_SENSOR (its
  ``time_usec`` is the autopilot's only clock), HIL_GPS and HIL_STATE_QUATERNION;
* per HIL_SENSOR it yields one :class:`SensorStep`; the caller runs the vehicle and answers with
  exactly one :meth:`PlantLink.send_actuators` (HIL_ACTUATOR_CONTROLS, ``time_usec = t_k``, flags bit 0 =
  lockstep). The plant sends ODOMETRY *before* the HIL_SENSOR of the same step (ARCHITECTURE.md).

Frames: ODOMETRY arrives in NED/FRD; :func:`odometry_from_msg` returns ``uam_sitl.sensors.Odometry``
(NED position, FRD->NED quaternion [w, x, y, z], NED velocity, FRD body rates), which
``autopilot.estimator.estimate_from_odometry`` turns into the model-frame estimate.
"""

from __future__ import annotations

import logging
import math
import socket
from dataclasses import dataclass

import numpy as np

from uam_sitl import geo
from uam_sitl.mav import COMP_AUTOPILOT, mavlink, new_mavlink
from uam_sitl.sensors import Odometry
from uam_sitl.sim_link import odometry_from_message

log = logging.getLogger("autopilot.plant_link")

RETRY_WALL_S = 0.5
CONNECT_TIMEOUT_WALL_S = 0.2
LOCKSTEP_FLAG = 1  # HIL_ACTUATOR_CONTROLS.flags bit 0
N_MOTORS = 4


@dataclass(frozen=True)
class SensorStep:
    """One plant step as the autopilot sees it at HIL_SENSOR(t_k).

    time_us: t_k (sim time, us). odometry: the newest ODOMETRY (None if none yet), with its own time.
    hil_sensor, hil_gps, hil_state: the newest decoded messages of each kind (pymavlink objects, or None).
    """

    time_us: int
    odometry: Odometry | None
    hil_sensor: object
    hil_gps: object | None
    hil_state: object | None


def odometry_from_msg(msg) -> Odometry:
    """ODOMETRY -> ``Odometry`` (``uam_sitl.sim_link.odometry_from_message``: pose LOCAL_NED, twist
    BODY_FRD or LOCAL_NED), refusing non-finite fields and non-unit quaternions (ValueError)."""
    odo = odometry_from_message(msg)
    if not all(np.all(np.isfinite(a)) for a in (odo.position_ned, odo.q_ned_frd, odo.velocity_ned, odo.rates_frd)):
        raise ValueError("ODOMETRY with non-finite fields")
    if not 0.9 < float(np.linalg.norm(odo.q_ned_frd)) < 1.1:
        raise ValueError(f"ODOMETRY quaternion not unit: {odo.q_ned_frd}")
    return odo


def odometry_from_hil_state(msg, home: geo.Home) -> Odometry:
    """HIL_STATE_QUATERNION (ground truth quantised to degE7 / mm / cm/s) -> ``Odometry``: the fallback
    state source. Position from latitude/longitude/altitude through ``uam_sitl.geo`` (NED about ``home``)."""
    north, east, down = geo.ned_from_geodetic(home, geo.from_e7(msg.lat), geo.from_e7(msg.lon), msg.alt / 1000.0)
    f32 = np.float32
    q = np.array(msg.attitude_quaternion, dtype=f32)
    if not (np.all(np.isfinite(q)) and 0.9 < float(np.linalg.norm(q)) < 1.1):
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
        self.odometry: Odometry | None = None
        self.hil_gps = None
        self.hil_state = None
        self.hil_sensor = None
        self.last_sensor_time_us: int | None = None
        self.counters = {
            "connects": 0, "disconnects": 0, "connect_failures": 0, "rx_messages": 0, "rx_bad": 0,
            "rx_ignored": 0, "bad_odometry": 0, "sensor_steps": 0, "sensor_time_not_increasing": 0,
            "tx_actuators": 0, "tx_errors": 0,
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
            if self.counters["connect_failures"] in (1, 10) or self.counters["connect_failures"] % 100 == 0:
                log.info("plant %s:%d not reachable yet (%s), retrying every %.1f s", self.host, self.port,
                         exc, self.retry_wall_s)
            return False
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        self._sock = sock
        self._mav = new_mavlink(self.sysid, COMP_AUTOPILOT)  # fresh parser for a fresh stream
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
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception as exc:  # noqa: BLE001 - the stream continues after garbage
            self.counters["rx_bad"] += 1
            log.debug("plant link: parse error %s", exc)
            msgs = []
        for m in msgs:
            step = self.handle(m)
            if step is not None:
                steps.append(step)
        return steps

    def handle(self, m) -> SensorStep | None:
        """Take one decoded message; a HIL_SENSOR returns the completed step."""
        mid = m.get_msgId()
        if mid < 0:  # MAVLink_bad_data / unknown
            self.counters["rx_bad"] += 1
            return None
        self.counters["rx_messages"] += 1
        if mid == mavlink.MAVLINK_MSG_ID_ODOMETRY:
            try:
                self.odometry = odometry_from_msg(m)
            except ValueError as exc:
                self.counters["bad_odometry"] += 1
                log.warning("plant link: dropped ODOMETRY: %s", exc)
            return None
        if mid == mavlink.MAVLINK_MSG_ID_HIL_SENSOR:
            t = int(m.time_usec)
            if self.last_sensor_time_us is not None and t <= self.last_sensor_time_us:
                self.counters["sensor_time_not_increasing"] += 1
                log.warning("plant link: HIL_SENSOR time %d after %d", t, self.last_sensor_time_us)
            self.last_sensor_time_us = t
            self.hil_sensor = m
            self.counters["sensor_steps"] += 1
            return SensorStep(t, self.odometry, m, self.hil_gps, self.hil_state)
        if mid == mavlink.MAVLINK_MSG_ID_HIL_GPS:
            self.hil_gps = m
        elif mid == mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
            self.hil_state = m
        else:
            self.counters["rx_ignored"] += 1
        return None

    # --- send -------------------------------------------------------------------------------------------
    def actuator_message(self, time_us: int, motors, armed: bool, custom_mode_enabled: bool = True):
        """HIL_ACTUATOR_CONTROLS for step ``time_us``: controls[0..3] = motors (0..1), lockstep flag."""
        controls = [0.0] * 16
        for i in range(N_MOTORS):
            v = float(motors[i])
            controls[i] = min(1.0, max(0.0, v)) if math.isfinite(v) else 0.0
        mode = (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0) | (
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED if custom_mode_enabled else 0)
        return mavlink.MAVLink_hil_actuator_controls_message(int(time_us), controls, mode, LOCKSTEP_FLAG)

    def send_actuators(self, time_us: int, motors, armed: bool) -> bool:
        """Answer step ``time_us``; motors are forced off when not ``armed``. False if not sent."""
        if self._sock is None:
            return False
        if not armed:
            motors = (0.0,) * N_MOTORS
        buf = self.actuator_message(time_us, motors, armed).pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        try:
            self._sock.sendall(buf)
        except BlockingIOError:
            # loopback send buffer full: the plant is not reading; drop it rather than block the loop
            self.counters["tx_errors"] += 1
            return False
        except OSError as exc:
            self.counters["tx_errors"] += 1
            self._lost(str(exc))
            return False
        self.counters["tx_actuators"] += 1
        return True

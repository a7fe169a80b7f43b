"""A small MAVLink 2 client of one vehicle over UDP (pymavlink encoder, ``frames`` decoder, plain socket).

The ground station listens (``udpin``) on the GCS port; the autopilot sends there and answers on the
socket a packet came in on, so the client replies to the address the vehicle's HEARTBEAT came from.

Every wait here is *on the message stream*: :meth:`VehicleLink.wait_for` reads messages until one
matches, bounded by a wall-clock deadline, and raises :class:`LinkTimeout` naming what it waited for.
There is no sleep and no silent fallback. Every received message is written to the ``.tlog`` and
handed to the listeners (the recorder) before anyone looks at it; within
:meth:`VehicleLink.decoding_only` (the recorded sequence) only the messages someone takes are
decoded and handed on, the others are still checked, counted and written to the ``.tlog``.

Bad input (undecodable bytes, messages of other systems) is dropped, counted in :attr:`counters`
and logged; the link keeps going. With a signing key (``uam-gcs paper --mavlink-key FILE``) every
frame sent is signed and only frames signed with the key are accepted (``uam_sitl.contracts.signing``);
the others count as ``bad_data``.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import math
import select
import socket
import struct
import time
from typing import Callable, Iterable

from uam_sitl.contracts.logutil import LimitedLog
from uam_sitl.contracts.mav import (
    COMP_AUTOPILOT,
    GCS_COMPID,
    GCS_SYSID,
    INT_PARAM_TYPES,
    decode_param_value,
    encode_param_value,
    mavlink,
    px4_custom_mode,
)
from uam_sitl.contracts.signing import SigningKey, new_signing_mavlink

from .frames import SkippedFrame, decode_datagram

log = logging.getLogger("gcs.link")
_limited = LimitedLog(log, first=10, every=1000)

# SYS_STATUS bits a flight needs: gyro, accel, mag, GPS present and healthy, prearm check healthy.
REQUIRED_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_GPS)
PREARM_BIT = mavlink.MAV_SYS_STATUS_PREARM_CHECK


class LinkError(RuntimeError):
    """The vehicle refused something or the protocol went wrong; the message says what."""


class LinkTimeout(LinkError):
    """A bounded wait ended without the expected message."""


def sensors_healthy(msg) -> bool:
    """True when a SYS_STATUS shows every required sensor present+healthy and the prearm check ok."""
    present = msg.onboard_control_sensors_present
    health = msg.onboard_control_sensors_health
    return (present & REQUIRED_SENSORS) == REQUIRED_SENSORS and (health & REQUIRED_SENSORS) == REQUIRED_SENSORS \
        and bool(health & PREARM_BIT)


def missing_health(msg) -> list[str]:
    """Names of the required SYS_STATUS bits that ``msg`` does not show present+healthy."""
    names = {mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO: "gyro", mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL: "accel",
             mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG: "mag", mavlink.MAV_SYS_STATUS_SENSOR_GPS: "GPS"}
    out = [f"{n} {'unhealthy' if msg.onboard_control_sensors_present & bit else 'absent'}"
           for bit, n in names.items()
           if not (msg.onboard_control_sensors_present & msg.onboard_control_sensors_health & bit)]
    if not msg.onboard_control_sensors_health & PREARM_BIT:
        out.append("prearm check")
    return out


_TLOG_STAMP = struct.Struct(">Q")  # a .tlog record's wall time (us), before its frame


def tlog_record(wall_time_us: int, msgbuf: bytes) -> bytes:
    """One .tlog record as MAVProxy writes it: big-endian uint64 wall time (us) + the raw frame."""
    return _TLOG_STAMP.pack(wall_time_us) + bytes(msgbuf)


class VehicleLink:
    """MAVLink client of vehicle ``sysid``, listening on UDP ``host:port``.

    The constructor does no I/O; :meth:`open` binds the socket (or use it as a context manager).
    ``listeners`` are called with every accepted message of the vehicle, in arrival order.
    ``signing_key``: sign what is sent and accept only frames signed with it (None: unsigned).
    """

    def __init__(self, host: str, port: int, sysid: int, config, *, tlog_path=None,
                 signing_key: SigningKey | None = None) -> None:
        self.host = host
        self.signing_key = signing_key
        self.port = port
        self.sysid = sysid
        self.config = config
        self.tlog_path = tlog_path
        self.listeners: list[Callable] = []
        self.counters = {"rx": 0, "tx": 0, "bad_data": 0, "other_system": 0, "retries": 0}
        self.last_heartbeat = None
        self.last_rx_wall = None
        self.statustexts: collections.deque = collections.deque(maxlen=20)  # latest operator messages
        self._sock: socket.socket | None = None
        self._poller = None  # select.poll of the socket: one syscall per wait, no fd set built
        self._peer = None
        self._tlog = None
        self._mav = None
        self._backlog: list = []  # received but not yet looked at by a wait (see wait_for)
        self._wanted: frozenset | None = None  # message ids decoded (None: all; see decoding_only)

    # --- life cycle --------------------------------------------------------------------------
    def open(self) -> "VehicleLink":
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.config.socket_rcvbuf_bytes)
        try:
            sock.bind((self.host, self.port))
        except OSError as exc:
            sock.close()
            raise LinkError(f"cannot listen on udp {self.host}:{self.port}: {exc}") from exc
        sock.setblocking(False)
        self._sock = sock
        self._poller = select.poll()
        self._poller.register(sock, select.POLLIN)
        self._mav = new_signing_mavlink(GCS_SYSID, GCS_COMPID, self.signing_key)
        if self.tlog_path is not None:
            self._tlog = open(self.tlog_path, "wb")
        log.info("listening on udp %s:%d for system %d", self.host, self.port, self.sysid)
        return self

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = self._poller = None
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None

    def __enter__(self) -> "VehicleLink":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # --- receive -----------------------------------------------------------------------------
    @contextlib.contextmanager
    def decoding_only(self, msg_ids: Iterable[int]):
        """Within the ``with``, decode only the messages of ``msg_ids``, those the link itself reads
        (HEARTBEAT, STATUSTEXT) and those every listener declares it takes (a ``message_ids``
        attribute; a listener without one takes every message, and then all are decoded). Every
        other frame is still checked (CRC, sender), counted and written to the .tlog, but neither
        decoded nor handed to the listeners or returned: the recorded flight's telemetry carries
        about as many frames the ground station does not look at as it records."""
        wanted = set(msg_ids) | {mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_STATUSTEXT}
        for listener in self.listeners:
            ids = getattr(listener, "message_ids", None)
            if ids is None:
                wanted = None
                break
            wanted |= set(ids)
        self._wanted = None if wanted is None else frozenset(wanted)
        try:
            yield self
        finally:
            self._wanted = None

    def _accept(self, data: bytes, addr) -> list:
        out = []
        tlog = self._tlog
        # one datagram: its messages arrived together, one wall stamp for all their .tlog records
        stamp = _TLOG_STAMP.pack(time.time_ns() // 1000) if tlog is not None else b""
        sysid = self.sysid
        counters = self.counters
        for msg in decode_datagram(self._mav, data, self._wanted):
            if type(msg) is SkippedFrame:
                if msg.get_srcSystem() == sysid:
                    counters["rx"] += 1
                    if tlog is not None:
                        tlog.write(stamp)
                        tlog.write(msg.get_msgbuf())
                    if msg.get_srcComponent() == COMP_AUTOPILOT:
                        self._peer = addr
                else:
                    self._other_system(msg)
                continue
            kind = msg.get_type()
            if kind == "BAD_DATA":
                counters["bad_data"] += 1
                _limited(counters["bad_data"], "dropped undecodable bytes from %s (%d so far)", addr,
                         counters["bad_data"])
                continue
            if msg.get_srcSystem() != sysid:
                self._other_system(msg)
                continue
            counters["rx"] += 1
            if tlog is not None:
                tlog.write(stamp)
                tlog.write(msg.get_msgbuf())
            if msg.get_srcComponent() == COMP_AUTOPILOT:
                if self._peer is None:
                    log.info("vehicle %d talks from %s:%d", sysid, *addr)
                self._peer = addr
                if kind == "HEARTBEAT":
                    self.last_heartbeat = msg
                elif kind == "STATUSTEXT":
                    self.statustexts.append(msg.text)
                    log.info("vehicle %d says: %s", sysid, msg.text)
            for listener in self.listeners:
                listener(msg)
            out.append(msg)
        return out

    def _other_system(self, msg) -> None:
        self.counters["other_system"] += 1
        if self.counters["other_system"] == 1:
            log.warning("ignoring messages of system %d (expecting %d)", msg.get_srcSystem(), self.sysid)

    def poll(self, timeout_s: float) -> list:
        """Messages received within ``timeout_s`` (wall): waits for the first datagram, then drains."""
        if self._sock is None:
            raise LinkError("link not open")
        poller = self._poller
        if not poller.poll(max(0.0, timeout_s) * 1000.0):
            return []
        out = []
        for _ in range(10_000):
            try:
                data, addr = self._sock.recvfrom(65535)
            except BlockingIOError:
                break
            self.last_rx_wall = time.monotonic()
            out.extend(self._accept(data, addr))
            if not poller.poll(0):  # nothing more queued (asked without the exception of an empty read)
                break
        return out

    def next_messages(self, timeout_s: float) -> list:
        """Messages not yet looked at: the backlog left by :meth:`wait_for`, else a :meth:`poll`."""
        if self._backlog:
            out, self._backlog = self._backlog, []
            return out
        return self.poll(timeout_s)

    def wait_for(self, predicate: Callable, timeout_s: float, what: str):
        """The first message for which ``predicate(msg)`` is true, within ``timeout_s`` wall seconds.

        Messages after the match in the same batch stay in the backlog for the next wait."""
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise LinkTimeout(f"no {what} from system {self.sysid} within {timeout_s:g} s")
            batch = self.next_messages(min(remaining, 0.1))
            for i, msg in enumerate(batch):
                if predicate(msg):
                    self._backlog = batch[i + 1:] + self._backlog
                    return msg

    # --- send --------------------------------------------------------------------------------
    def send(self, msg) -> None:
        if self._peer is None:
            raise LinkError("no vehicle heard yet: wait for its HEARTBEAT before sending")
        self._mav.follow_clock()
        buf = msg.pack(self._mav)
        self._sock.sendto(buf, self._peer)
        self.counters["tx"] += 1
        if self._tlog is not None:
            self._tlog.write(tlog_record(time.time_ns() // 1000, buf))

    # --- vehicle state -----------------------------------------------------------------------
    def wait_heartbeat(self):
        """The vehicle's first HEARTBEAT from component 1.

        HEARTBEATs come at 1 Hz of wall time, the telemetry streams at their rates in sim time: when
        another message of the autopilot comes first, ask for a HEARTBEAT at once
        (MAV_CMD_REQUEST_MESSAGE; its ACK is not waited for) instead of waiting up to a second."""
        def from_autopilot(m):
            return m.get_srcComponent() == COMP_AUTOPILOT
        first = self.wait_for(from_autopilot, self.config.heartbeat_timeout_s, "HEARTBEAT (component 1)")
        msg = first if first.get_type() == "HEARTBEAT" else None
        if msg is None:
            self.send(mavlink.MAVLink_command_long_message(self.sysid, COMP_AUTOPILOT,
                                                           mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                           float(mavlink.MAVLINK_MSG_ID_HEARTBEAT), 0, 0, 0, 0, 0, 0))
            msg = self.wait_for(lambda m: m.get_type() == "HEARTBEAT" and from_autopilot(m),
                                self.config.heartbeat_timeout_s, "HEARTBEAT (component 1)")
        log.info("vehicle %d: heartbeat, type %d autopilot %d", self.sysid, msg.type, msg.autopilot)
        return msg

    def wait_healthy(self):
        """A SYS_STATUS with every required sensor healthy and the prearm check passed; the timeout
        error names what the last SYS_STATUS still lacked."""
        last = []

        def ok(m):
            if m.get_type() != "SYS_STATUS":
                return False
            last[:] = [m]
            return sensors_healthy(m)
        try:
            return self.wait_for(ok, self.config.health_timeout_s, "healthy SYS_STATUS (sensors + prearm)")
        except LinkTimeout as exc:
            detail = f"; last SYS_STATUS lacks: {', '.join(missing_health(last[0]))}" if last else "; no SYS_STATUS at all"
            raise LinkTimeout(f"{exc}{detail}") from None

    def armed(self) -> bool:
        hb = self.last_heartbeat
        return bool(hb and hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def wait_heartbeat_state(self, *, armed: bool | None = None, custom_mode: int | None = None,
                             timeout_s: float | None = None, what: str = "state"):
        def ok(m):
            if m.get_type() != "HEARTBEAT" or m.get_srcComponent() != COMP_AUTOPILOT:
                return False
            if armed is not None and bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) != armed:
                return False
            return custom_mode is None or m.custom_mode == custom_mode
        return self.wait_for(ok, timeout_s or self.config.mode_timeout_s, f"HEARTBEAT showing {what}")

    # --- commands ----------------------------------------------------------------------------
    def command(self, command: int, *params: float, name: str | None = None):
        """COMMAND_LONG with up to 7 params; retried until a COMMAND_ACK; raises unless ACCEPTED."""
        name = name or f"command {command}"
        p = list(params) + [0.0] * (7 - len(params))
        timeout = self.config.command_ack_timeout_s
        for attempt in range(self.config.retries):
            if attempt:
                self.counters["retries"] += 1
                log.warning("%s: no COMMAND_ACK, retry %d", name, attempt)
            self.send(mavlink.MAVLink_command_long_message(self.sysid, COMP_AUTOPILOT, command, attempt, *p))
            try:
                ack = self.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command,
                                    timeout, f"COMMAND_ACK of {name}")
            except LinkTimeout:
                continue
            while ack.result == mavlink.MAV_RESULT_IN_PROGRESS:
                ack = self.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command,
                                    self.config.command_in_progress_timeout_s, f"final COMMAND_ACK of {name}")
            if ack.result != mavlink.MAV_RESULT_ACCEPTED:
                result = mavlink.enums["MAV_RESULT"].get(ack.result)
                raise LinkError(f"{name} refused: {result.name if result else ack.result}")
            return ack
        raise LinkTimeout(f"no COMMAND_ACK of {name} after {self.config.retries} tries")

    def set_mode(self, mode_name_: str, main_mode: int, sub_mode: int = 0, *, confirm: bool = True) -> None:
        """DO_SET_MODE (PX4 custom mode); with ``confirm`` also waits for a HEARTBEAT showing it (1 Hz
        wall: up to a second). Without, the ACCEPTED ACK is the vehicle's word and the caller checks
        the HEARTBEATs that follow."""
        self.command(mavlink.MAV_CMD_DO_SET_MODE, float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                     float(main_mode), float(sub_mode), name=f"DO_SET_MODE {mode_name_}")
        if confirm:
            self.wait_heartbeat_state(custom_mode=px4_custom_mode(main_mode, sub_mode), what=mode_name_)

    def arm(self, arm: bool = True):
        """COMPONENT_ARM_DISARM; returns the COMMAND_ACK (the HEARTBEAT is checked by the caller)."""
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0,
                            name="ARM" if arm else "DISARM")

    def set_message_interval(self, msg_id: int, interval_us: int) -> None:
        self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), float(interval_us),
                     name=f"SET_MESSAGE_INTERVAL {msg_id}")

    # --- parameters --------------------------------------------------------------------------
    def _param_exchange(self, name: str, make_msg: Callable, check: Callable | None = None):
        pid = name.encode("ascii")
        for attempt in range(self.config.retries):
            if attempt:
                self.counters["retries"] += 1
            self.send(make_msg(pid))
            try:
                msg = self.wait_for(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name,
                                    self.config.command_ack_timeout_s, f"PARAM_VALUE {name}")
            except LinkTimeout:
                continue
            value = decode_param_value(msg.param_value, msg.param_type)
            if check is not None and not check(value):
                raise LinkError(f"parameter {name}: vehicle kept {value!r} (refused the set)")
            return value
        raise LinkTimeout(f"no PARAM_VALUE {name} after {self.config.retries} tries")

    def read_param(self, name: str) -> float | int:
        """PARAM_REQUEST_READ by name."""
        return self._param_exchange(name, lambda pid: mavlink.MAVLink_param_request_read_message(
            self.sysid, COMP_AUTOPILOT, pid, -1))

    def set_param(self, name: str, value: float | int, param_type: int) -> float | int:
        """PARAM_SET, checked against the PARAM_VALUE the vehicle answers with."""
        encoded = encode_param_value(value, param_type)

        def same(v):
            return v == value if param_type in INT_PARAM_TYPES else math.isclose(v, value, rel_tol=1e-6, abs_tol=1e-9)
        return self._param_exchange(name, lambda pid: mavlink.MAVLink_param_set_message(
            self.sysid, COMP_AUTOPILOT, pid, encoded, param_type), same)

    # --- mission -----------------------------------------------------------------------------
    def upload_mission(self, items: Iterable) -> None:
        """Upload MISSION_ITEM_INT ``items`` (seq 0..n-1) with the INT protocol; raises unless ACCEPTED."""
        items = list(items)
        count_msg = mavlink.MAVLink_mission_count_message(self.sysid, COMP_AUTOPILOT, len(items),
                                                          mavlink.MAV_MISSION_TYPE_MISSION)
        last_sent = count_msg
        self.send(count_msg)
        tries = 0
        while True:
            try:
                msg = self.wait_for(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"),
                                    self.config.command_ack_timeout_s, "MISSION_REQUEST_INT / MISSION_ACK")
            except LinkTimeout:
                tries += 1
                if tries >= self.config.retries:
                    raise LinkTimeout(f"mission upload: vehicle stopped answering after {tries} tries") from None
                self.counters["retries"] += 1
                self.send(last_sent)
                continue
            if msg.get_type() == "MISSION_ACK":
                if msg.type != mavlink.MAV_MISSION_ACCEPTED:
                    result = mavlink.enums["MAV_MISSION_RESULT"].get(msg.type)
                    raise LinkError(f"mission upload refused: {result.name if result else msg.type}")
                log.info("mission of %d items accepted", len(items))
                return
            if not 0 <= msg.seq < len(items):
                raise LinkError(f"mission upload: vehicle asked for item {msg.seq} of {len(items)}")
            tries = 0
            last_sent = items[msg.seq]
            self.send(last_sent)

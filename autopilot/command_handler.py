"""Commands from ground stations: COMMAND_LONG / COMMAND_INT, the SET_MODE message, offboard setpoints.

Every COMMAND_LONG / COMMAND_INT addressed to us (target system 0 or ours, target component 0 or
ours) gets exactly one COMMAND_ACK, sent to the sender with ``target_system/target_component`` = the
sender's ids. Results come from the telemetry (:data:`TELEMETRY_COMMANDS`: SET_MESSAGE_INTERVAL,
GET_MESSAGE_INTERVAL, REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION), from the
``extra`` handlers (DO_SET_MISSION_CURRENT) or from the vehicle: everything else is decoded here
(:func:`decode_command`) into a typed request of ``autopilot.requests`` and answered by
``Vehicle.request`` (UNSUPPORTED for what this vehicle does not know). The flight logic never sees
MAV_CMD numbers or param tuples.

Retries (MAVSDK resends the same command 3 times, 0.5 s apart): the last vehicle command
of each sender is remembered; a repeat of it (COMMAND_LONG with ``confirmation > 0``, or an identical
COMMAND_INT) within :data:`RETRY_WINDOW_WALL_S` is answered with the remembered ACK and not run again.
Telemetry commands are simply run again (they only send messages).

SET_MODE -> :func:`decode_set_mode` -> ``Vehicle.request`` and a COMMAND_ACK for MAV_CMD_DO_SET_MODE
(as PX4 answers it). SET_POSITION_TARGET_LOCAL_NED -> ``Vehicle.offboard_setpoint`` (decoded there:
its relative frames need the vehicle's position and yaw); rejected ones are counted and reported
by STATUSTEXT at most every :data:`REJECT_TEXT_WALL_S`.
"""

from __future__ import annotations

import logging
import math
import struct

from uam_sitl.contracts.mav import COMP_AUTOPILOT, mavlink, px4_mode_parts

from .commander import mode_from_parts
from .requests import (ArmRequest, JointRequest, LandRequest, LandStartRequest, MissionStartRequest, ModeRequest,
                       OrbitRequest, RefusedRequest, RepositionRequest, Request, RtlRequest, SetHomeRequest,
                       SpeedRequest, TakeoffRequest, UnsupportedRequest, as_float)

log = logging.getLogger("autopilot.command_handler")

M = mavlink
RETRY_WINDOW_WALL_S = 2.0
REJECT_TEXT_WALL_S = 5.0
TELEMETRY_COMMANDS = (M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE,
                      M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_GET_HOME_POSITION)


def addressed_to_us(msg, sysid: int, compid: int = COMP_AUTOPILOT, *, need_component: bool = True) -> bool:
    ts = getattr(msg, "target_system", 0)
    if ts not in (0, sysid):
        return False
    if need_component:
        tc = getattr(msg, "target_component", 0)
        if tc not in (0, compid):
            return False
    return True


def _param_key(params) -> bytes:
    """Exact bytes of the params (NaN compares equal to NaN here, unlike floats)."""
    return b"".join(struct.pack("<d", float(p)) if isinstance(p, float) else struct.pack("<q", int(p))
                    for p in params)


def _int_or_none(v) -> int | None:
    v = float(v)
    if not math.isfinite(v) or v != int(v) or v < 0:
        return None
    return int(v)


# --- decoding: MAVLink commands -> typed requests -----------------------------------------------------

FORCE_ARM_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: arm/disarm without checks (MAVLink spec)
RELATIVE_ALT_FRAMES = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


def decode_command(command: int, params, frame: int | None = None) -> Request:
    """COMMAND_LONG / COMMAND_INT with its 7 params (``frame``: a COMMAND_INT's, None for COMMAND_LONG)
    -> one request (pure).

    Decoded: 400 arm/disarm (p1 1/0, p2 21196 = force), 22 takeoff (p4 yaw deg, p7 altitude AMSL as
    PX4 reads it, or relative to home in a COMMAND_INT with a relative-altitude frame; NaN ->
    MIS_TAKEOFF_ALT), 21 land, 20 RTL, 176 DO_SET_MODE (p1 flags, p2 PX4 main mode, p3 sub mode; p1 without CUSTOM_MODE_ENABLED:
    :func:`mode_of_base_mode`),
    300 MISSION_START (p1 first item), 189 DO_LAND_START (the mission's landing sequence; p5/p6 unused),
    187 DO_SET_ACTUATOR (p1/p2 joints normalised -1..1, NaN = leave; p7 actuator set 0),
    192 DO_REPOSITION (p1 speed, p2 flags: bit 0 CHANGE_MODE is required as PX4 requires it, p4 yaw,
    p5/p6/p7 position), 34 DO_ORBIT (p1 radius, p2 velocity, p3 yaw behaviour, p5/p6/p7 centre),
    178 DO_CHANGE_SPEED (p2 speed), 179 DO_SET_HOME (p1 1 = here, else p5/p6/p7). Positions: a
    COMMAND_LONG carries degrees (NaN = keep), a COMMAND_INT degE7 integers (INT32_MAX = keep); their
    altitude is AMSL whatever the frame, as PX4's navigator reads it. CONDITION_YAW as a command is unsupported,
    as in PX4 (it is a mission item there). Anything else: :class:`UnsupportedRequest` (511/512/520 are answered by the telemetry, not here).
    Params that cannot be flown whatever the vehicle's state: :class:`RefusedRequest`.
    """
    try:
        p = [as_float(v) for v in params]
    except TypeError:
        p = []
    if len(p) != 7:
        return RefusedRequest(M.MAV_RESULT_FAILED, f"command {command}: expected 7 params")
    decode = _DECODERS.get(int(command))
    if decode is None:
        return UnsupportedRequest(f"command {command}")
    return decode(p, frame)


def mode_of_base_mode(base_mode: int) -> tuple[bool, str | None]:
    """PX4's reading of a base mode without CUSTOM_MODE_ENABLED (Commander, "use base mode"):
    (whether the flags name a mode, its name). AUTO_ENABLED -> AUTO.MISSION; MANUAL_INPUT_ENABLED
    with GUIDED_ENABLED -> POSCTL, else STABILIZED or MANUAL (None: not flown here); neither flag ->
    (False, None). MAVProxy's ``mode 4`` sends base mode 4 (AUTO_ENABLED) this way."""
    base_mode = int(base_mode)
    if base_mode & M.MAV_MODE_FLAG_AUTO_ENABLED:
        return True, "AUTO.MISSION"
    if base_mode & M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED:
        return True, "POSCTL" if base_mode & M.MAV_MODE_FLAG_GUIDED_ENABLED else None
    return False, None


def decode_set_mode(base_mode: int, custom_mode: int) -> Request:
    """The SET_MODE message (PX4 custom_mode with CUSTOM_MODE_ENABLED, else the base mode's flags as
    :func:`mode_of_base_mode` reads them) -> a request."""
    if not int(base_mode) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        named, mode = mode_of_base_mode(base_mode)
        if named:
            return ModeRequest(mode, "SET_MODE")
        return RefusedRequest(M.MAV_RESULT_UNSUPPORTED, "SET_MODE without custom mode unsupported")
    main, sub = px4_mode_parts(int(custom_mode))
    return ModeRequest(mode_from_parts(main, sub), "SET_MODE")


def _arm(p, _frame) -> Request:
    force = p[1] == FORCE_ARM_MAGIC
    if p[0] == 1.0:
        return ArmRequest(True, force)
    if p[0] == 0.0:
        return ArmRequest(False, force)
    return RefusedRequest(M.MAV_RESULT_DENIED, f"arm: param1 must be 0 or 1, got {p[0]:g}")


def _takeoff(p, frame) -> Request:
    return TakeoffRequest(alt_m=p[6], amsl=frame not in RELATIVE_ALT_FRAMES, yaw_deg=p[3])


def _set_mode(p, _frame) -> Request:
    if not all(math.isfinite(v) for v in p[0:3]):
        return RefusedRequest(M.MAV_RESULT_DENIED, "set mode denied: params not finite")
    if not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        named, mode = mode_of_base_mode(int(p[0]))
        if named:
            return ModeRequest(mode, "command")
        return RefusedRequest(M.MAV_RESULT_UNSUPPORTED, "set mode: only custom (PX4) modes")
    return ModeRequest(mode_from_parts(int(p[1]), int(p[2])), "command")


def _actuator(p, _frame) -> Request:
    for i, v in enumerate(p[0:2]):
        if not (math.isnan(v) or -1.0 <= v <= 1.0):
            return RefusedRequest(M.MAV_RESULT_DENIED, f"actuator denied: param{i + 1} {v:g} outside -1..1")
    if not (math.isnan(p[6]) or p[6] == 0.0):
        return RefusedRequest(M.MAV_RESULT_DENIED, f"actuator denied: set index {p[6]:g}")
    return JointRequest(p[0], p[1])


INT32_MAX = 2**31 - 1  # COMMAND_INT x/y: "use the current position"


def _latlon(p, frame) -> tuple[float, float]:
    """The position of params 5/6 in degrees; NaN where the command says "keep"."""
    if frame is None:
        lat, lon = p[4], p[5]
    else:
        lat = math.nan if p[4] == INT32_MAX else p[4] / 1e7
        lon = math.nan if p[5] == INT32_MAX else p[5] / 1e7
    if math.isnan(lat) or math.isnan(lon):
        return math.nan, math.nan
    return lat, lon


def _position_ok(lat: float, lon: float, alt: float) -> bool:
    return (math.isnan(lat) or (abs(lat) <= 90.0 and abs(lon) <= 180.0)) and not math.isinf(alt)


def _reposition(p, frame) -> Request:
    flags = p[1]
    if not (math.isfinite(flags) and flags == int(flags) and int(flags) == M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE):
        # PX4 serves a reposition only with the CHANGE_MODE flag (and no other bit)
        return RefusedRequest(M.MAV_RESULT_UNSUPPORTED, f"reposition: flags {flags:g} unsupported")
    lat, lon = _latlon(p, frame)
    if not _position_ok(lat, lon, p[6]) or math.isinf(p[3]):
        return RefusedRequest(M.MAV_RESULT_DENIED, "reposition denied: position out of range")
    return RepositionRequest(lat, lon, p[6], p[3], p[0])


def _orbit(p, frame) -> Request:
    lat, lon = _latlon(p, frame)
    if not _position_ok(lat, lon, p[6]) or any(math.isinf(v) for v in p[0:3]):
        return RefusedRequest(M.MAV_RESULT_DENIED, "orbit denied: parameters out of range")
    return OrbitRequest(p[0], p[1], p[2], lat, lon, p[6])


def _set_home(p, _frame) -> Request:
    if p[0] > 0.5:
        return SetHomeRequest(True)
    if not all(math.isfinite(v) for v in (p[4], p[5], p[6])) or abs(p[4]) > 90.0 or abs(p[5]) > 180.0:
        return RefusedRequest(M.MAV_RESULT_DENIED, "set home denied: position not valid")
    return SetHomeRequest(False, p[4], p[5], p[6])


_DECODERS = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: _arm,
    M.MAV_CMD_NAV_TAKEOFF: _takeoff,
    M.MAV_CMD_NAV_LAND: lambda _p, _f: LandRequest(),
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda _p, _f: RtlRequest(),
    M.MAV_CMD_DO_SET_MODE: _set_mode,
    M.MAV_CMD_MISSION_START: lambda p, _f: MissionStartRequest(p[0]),
    M.MAV_CMD_DO_LAND_START: lambda _p, _f: LandStartRequest(),
    M.MAV_CMD_DO_SET_ACTUATOR: _actuator,
    M.MAV_CMD_DO_REPOSITION: _reposition,
    M.MAV_CMD_DO_ORBIT: _orbit,
    M.MAV_CMD_DO_CHANGE_SPEED: lambda p, _f: SpeedRequest(p[1]),
    M.MAV_CMD_DO_SET_HOME: _set_home,
}


class CommandHandler:
    """Answers commands for one vehicle.

    vehicle: ``autopilot.vehicle.Vehicle`` (``request(request, time_us) -> CommandResult``,
    ``offboard_setpoint(...)``); telemetry: ``autopilot.telemetry.Telemetry``;
    snapshot(): the current ``telemetry.Snapshot``; time_us(): the current sim time;
    send(reply, msg): answer on the link/address a message came from; statustext(severity, text);
    extra: ``{command: fn(params) -> MAV_RESULT}`` answered here instead of by the vehicle (e.g. 224 by
    the mission protocol).
    """

    def __init__(self, vehicle, telemetry, snapshot, time_us, send, statustext, sysid: int,
                 extra: dict | None = None) -> None:
        self.extra = dict(extra or {})
        self.vehicle = vehicle
        self.telemetry = telemetry
        self._snapshot = snapshot
        self._time_us = time_us
        self._send = send
        self._statustext = statustext
        self.sysid = sysid
        self._last: dict[tuple, tuple] = {}  # sender -> (key, wall_s, result)
        self._last_reject_text_wall = -math.inf
        self.counters = {"commands": 0, "acks": 0, "duplicates": 0, "unsupported": 0, "denied": 0,
                         "command_errors": 0, "not_for_us": 0, "set_modes": 0, "setpoints": 0,
                         "setpoints_rejected": 0}

    # --- dispatch ------------------------------------------------------------------------------------
    def handle(self, reply, wall_s: float) -> bool:
        msg = reply.msg
        t = msg.get_type()
        if t == "COMMAND_LONG":
            if not addressed_to_us(msg, self.sysid):
                self.counters["not_for_us"] += 1
                return True
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            self._command(reply, int(msg.command), params, None, int(msg.confirmation) > 0, wall_s)
            return True
        if t == "COMMAND_INT":
            if not addressed_to_us(msg, self.sysid):
                self.counters["not_for_us"] += 1
                return True
            params = (msg.param1, msg.param2, msg.param3, msg.param4, int(msg.x), int(msg.y), msg.z)
            self._command(reply, int(msg.command), params, int(msg.frame), True, wall_s)
            return True
        if t == "SET_MODE":
            if not addressed_to_us(msg, self.sysid, need_component=False):
                self.counters["not_for_us"] += 1
                return True
            self.counters["set_modes"] += 1
            result = self._vehicle_call(lambda: self.vehicle.request(
                decode_set_mode(int(msg.base_mode), int(msg.custom_mode)), self._time_us()).result)
            self._ack(reply, M.MAV_CMD_DO_SET_MODE, result)
            return True
        if t == "SET_POSITION_TARGET_LOCAL_NED":
            if not addressed_to_us(msg, self.sysid):
                self.counters["not_for_us"] += 1
                return True
            self._setpoint(msg, wall_s)
            return True
        return False

    def _ack(self, reply, command: int, result: int) -> None:
        msg = reply.msg
        self._send(reply, M.MAVLink_command_ack_message(command, int(result), 0, 0, msg.get_srcSystem(),
                                                        msg.get_srcComponent()))
        self.counters["acks"] += 1
        if result == M.MAV_RESULT_UNSUPPORTED:
            self.counters["unsupported"] += 1
        elif result == M.MAV_RESULT_DENIED:
            self.counters["denied"] += 1

    def _vehicle_call(self, fn) -> int:
        try:
            return int(fn())
        except Exception:  # noqa: BLE001 - a bad command must never stop the vehicle
            self.counters["command_errors"] += 1
            log.exception("command raised; answered FAILED")
            return M.MAV_RESULT_FAILED

    # --- commands ------------------------------------------------------------------------------------
    def _command(self, reply, command: int, params: tuple, frame: int | None, may_be_retry: bool,
                 wall_s: float) -> None:
        self.counters["commands"] += 1
        if command in TELEMETRY_COMMANDS:
            self._telemetry_command(reply, command, params)
            return
        if command in self.extra:
            self._ack(reply, command, self._vehicle_call(lambda: self.extra[command](params)))
            return
        sender = (reply.link.name, reply.addr, reply.msg.get_srcSystem(), reply.msg.get_srcComponent())
        key = (command, frame, _param_key(params))
        last = self._last.get(sender)
        if may_be_retry and last is not None and last[0] == key and wall_s - last[1] <= RETRY_WINDOW_WALL_S:
            self.counters["duplicates"] += 1
            self._ack(reply, command, last[2])
            return
        text = None

        def run() -> int:
            nonlocal text
            res = self.vehicle.request(decode_command(command, params, frame), self._time_us())
            text = res.text
            return res.result

        result = self._vehicle_call(run)
        if text and result not in (M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_IN_PROGRESS):
            log.info("command %d -> result %d: %s", command, result, text)
        self._last[sender] = (key, wall_s, result)
        self._ack(reply, command, result)

    def _telemetry_command(self, reply, command: int, params: tuple) -> None:
        link = reply.link.name
        tel = self.telemetry
        if command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            msgid = _int_or_none(params[0])
            interval = float(params[1])
            result = M.MAV_RESULT_DENIED if msgid is None else tel.set_message_interval(link, msgid, interval)
            self._ack(reply, command, result)
            return
        if command == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            msgid = _int_or_none(params[0])
            if msgid is None:
                self._ack(reply, command, M.MAV_RESULT_DENIED)
                return
            self._ack(reply, command, M.MAV_RESULT_ACCEPTED)
            self._send(reply, tel.message_interval(link, msgid))
            return
        if command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            msgid = M.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        elif command == M.MAV_CMD_GET_HOME_POSITION:
            msgid = M.MAVLINK_MSG_ID_HOME_POSITION
        else:  # REQUEST_MESSAGE
            msgid = _int_or_none(params[0])
            if msgid is None:
                self._ack(reply, command, M.MAV_RESULT_DENIED)
                return
        msgs = tel.requested_message(msgid, self._snapshot())
        if msgs is None:
            self._ack(reply, command, M.MAV_RESULT_UNSUPPORTED)
            return
        if not msgs:  # a message we stream but have no data for yet (e.g. no state before the plant)
            self._ack(reply, command, M.MAV_RESULT_TEMPORARILY_REJECTED)
            return
        for m in msgs:  # the message first, then the ACK (PX4's order)
            self._send(reply, m)
        self._ack(reply, command, M.MAV_RESULT_ACCEPTED)

    # --- offboard --------------------------------------------------------------------------------------
    def _setpoint(self, msg, wall_s: float) -> None:
        self.counters["setpoints"] += 1
        ok = False
        try:
            ok = bool(self.vehicle.offboard_setpoint(
                self._time_us(), int(msg.coordinate_frame), int(msg.type_mask), (msg.x, msg.y, msg.z),
                (msg.vx, msg.vy, msg.vz), (msg.afx, msg.afy, msg.afz), msg.yaw, msg.yaw_rate))
        except Exception:  # noqa: BLE001
            self.counters["command_errors"] += 1
            log.exception("offboard setpoint raised")
        if not ok:
            self.counters["setpoints_rejected"] += 1
            if wall_s - self._last_reject_text_wall >= REJECT_TEXT_WALL_S:
                self._last_reject_text_wall = wall_s
                self._statustext(M.MAV_SEVERITY_WARNING,
                                 f"Offboard setpoint rejected ({self.counters['setpoints_rejected']} so far)")

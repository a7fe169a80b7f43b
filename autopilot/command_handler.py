"""Commands from ground stations: COMMAND_LONG / COMMAND_INT, the SET_MODE message, offboard setpoints.

Every COMMAND_LONG / COMMAND_INT addressed to us (target system 0 or ours, target component 0 or
ours) gets exactly one COMMAND_ACK, sent to the sender with ``target_system/target_component`` = the
sender's ids. Results come from the telemetry (:data:`TELEMETRY_COMMANDS`: SET_MESSAGE_INTERVAL,
GET_MESSAGE_INTERVAL, REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES, GET_HOME_POSITION), from the
``extra`` handlers (DO_SET_MISSION_CURRENT) or from ``Vehicle.command`` (everything else; the vehicle
answers UNSUPPORTED for what it does not know).

Retries (PITFALLS.md: MAVSDK resends the same command 3 times, 0.5 s apart): the last vehicle command
of each sender is remembered; a repeat of it (COMMAND_LONG with ``confirmation > 0``, or an identical
COMMAND_INT) within :data:`RETRY_WINDOW_WALL_S` is answered with the remembered ACK and not run again.
Telemetry commands are simply run again (they only send messages).

SET_MODE -> ``Vehicle.set_mode`` and a COMMAND_ACK for MAV_CMD_DO_SET_MODE (as PX4 answers it).
SET_POSITION_TARGET_LOCAL_NED -> ``Vehicle.offboard_setpoint``; rejected ones are counted and reported
by STATUSTEXT at most every :data:`REJECT_TEXT_WALL_S`.
"""

from __future__ import annotations

import logging
import math
import struct

from uam_sitl.contracts.mav import COMP_AUTOPILOT, mavlink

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


class CommandHandler:
    """Answers commands for one vehicle.

    vehicle: ``autopilot.vehicle.Vehicle``; telemetry: ``autopilot.telemetry.Telemetry``;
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
            result = self._vehicle_call(lambda: self.vehicle.set_mode(int(msg.base_mode), int(msg.custom_mode),
                                                                      self._time_us()))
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
            res = self.vehicle.command(command, params, self._time_us(), frame=frame)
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

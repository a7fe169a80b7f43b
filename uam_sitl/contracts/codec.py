"""Every Zenoh payload of the project, in one place (INTERFACES.md, "Onboard bus").

Wire format: little-endian ``struct``; a 4-byte header ``b"UA" + kind + schema version`` then the
fields. A payload that does not decode raises :class:`CodecError` (the receiver drops it, counts it
and logs it). Times are sim time in integer microseconds. Angles in radians, SI units.

Frames: ``VehicleState`` is in the model frame (world NWU z-up, ZYX Euler angles, see
``uam_sitl.contracts.frames``), i.e. the first six generalised coordinates and their time derivatives.

The payloads of every step (``ArmState``, ``ArmTorque``, ``ArmSetpoint``, ``VehicleState``) are
NamedTuples, immutable and built at about a third of a frozen dataclass's cost; being tuples, they
compare by their values (compare payloads of one kind).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import NamedTuple

SCHEMA_VERSION = 1
_MAGIC = b"UA"


class CodecError(ValueError):
    """A payload that is not a valid message of the expected kind and schema version."""


def _header(kind: int) -> bytes:
    return _MAGIC + bytes((kind, SCHEMA_VERSION))


_HEADERS = {kind: _header(kind) for kind in range(1, 7)}  # the header of each payload kind (KIND 1..6)


def _framed(body: str) -> struct.Struct:
    """The struct of a whole payload, header (4 bytes) and ``body`` (little-endian ``struct`` codes):
    a step's payload is packed in one call."""
    return struct.Struct("<4s" + body.lstrip("<"))


def _check(payload: bytes, kind: int, body: struct.Struct, name: str) -> tuple:
    """The fields of a ``kind`` payload; :class:`CodecError` saying what is wrong with any other."""
    # the usual case first: the bytes of a well-formed payload (header and size checked in one go)
    if type(payload) is bytes and len(payload) == 4 + body.size and payload[:4] == _HEADERS[kind]:
        return body.unpack_from(payload, 4)
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise CodecError(f"{name}: payload is {type(payload).__name__}, not bytes")
    payload = bytes(payload)
    if len(payload) != 4 + body.size:
        raise CodecError(f"{name}: {len(payload)} bytes, expected {4 + body.size}")
    if payload[:2] != _MAGIC or payload[2] != kind:
        raise CodecError(f"{name}: wrong magic/kind {payload[:3]!r}")
    if payload[3] != SCHEMA_VERSION:
        raise CodecError(f"{name}: schema version {payload[3]}, this build speaks {SCHEMA_VERSION}")
    return body.unpack_from(payload, 4)


def _finite(name: str, values) -> None:
    if math.isfinite(sum(values)):
        return  # a finite sum has finite terms (one sum instead of a test per field: every payload, every step)
    for v in values:  # a NaN or infinity, or finite values whose sum overflows
        if not math.isfinite(v):
            raise CodecError(f"{name}: non-finite field {v!r}")


# --- uam/S/arm/state: plant -> arm controller, autopilot -------------------------------------------
_ARM_STATE = struct.Struct("<Q6dQ")
_ARM_STATE_FRAME = _framed("<Q6dQ")


class ArmState(NamedTuple):
    """Joint state at sim time ``time_us``: angles (rad), rates (rad/s), torques applied (N m).

    ``torque_time_us``: the stamp of the arm torque the plant applied over the step that ended at
    ``time_us`` (sim time, us): in lockstep with an arm controller that answers, the previous step's;
    0 while none has been applied since the plant started. It is how the others know the arm
    controller answers in lockstep (``uam_sitl.contracts.lockstep.arm_answers``)."""

    time_us: int
    q1: float
    q2: float
    dq1: float
    dq2: float
    tau1: float
    tau2: float
    torque_time_us: int = 0

    KIND = 1

    def encode(self) -> bytes:
        return _ARM_STATE_FRAME.pack(_HEADERS[self.KIND], self.time_us, self.q1, self.q2, self.dq1, self.dq2,
                                     self.tau1, self.tau2, self.torque_time_us)

    @classmethod
    def decode(cls, payload: bytes) -> "ArmState":
        t, *vals, torque_t = _check(payload, cls.KIND, _ARM_STATE, "ArmState")
        _finite("ArmState", vals)
        return cls(t, *vals, torque_t)


# --- uam/S/arm/torque: arm controller -> plant -------------------------------------------------------
_ARM_TORQUE = struct.Struct("<Q2d")
_ARM_TORQUE_FRAME = _framed("<Q2d")


class ArmTorque(NamedTuple):
    """Joint motor torques (N m) answering the arm state of sim time ``time_us``."""

    time_us: int
    tau1: float
    tau2: float

    KIND = 2

    def encode(self) -> bytes:
        return _ARM_TORQUE_FRAME.pack(_HEADERS[self.KIND], self.time_us, self.tau1, self.tau2)

    @classmethod
    def decode(cls, payload: bytes) -> "ArmTorque":
        t, *vals = _check(payload, cls.KIND, _ARM_TORQUE, "ArmTorque")
        _finite("ArmTorque", vals)
        return cls(t, *vals)


# --- uam/S/arm/setpoint: autopilot -> arm controller ---------------------------------------------------
_ARM_SETPOINT = struct.Struct("<Q6d")
_ARM_SETPOINT_FRAME = _framed("<Q6d")


class ArmSetpoint(NamedTuple):
    """Joint references at sim time ``time_us``: angle (rad), rate (rad/s), acceleration (rad/s^2).

    NaN in ``q1``/``q2`` means "leave that joint's target as it is"; rates and accelerations are the
    feed-forward of the shaped reference (0 for a raw step).
    """

    time_us: int
    q1: float
    q2: float
    dq1: float = 0.0
    dq2: float = 0.0
    ddq1: float = 0.0
    ddq2: float = 0.0

    KIND = 3

    def encode(self) -> bytes:
        return _ARM_SETPOINT_FRAME.pack(_HEADERS[self.KIND], self.time_us, self.q1, self.q2, self.dq1, self.dq2,
                                        self.ddq1, self.ddq2)

    @classmethod
    def decode(cls, payload: bytes) -> "ArmSetpoint":
        t, q1, q2, *ff = _check(payload, cls.KIND, _ARM_SETPOINT, "ArmSetpoint")
        for v in (q1, q2):  # NaN allowed (leave as is), inf never
            if math.isinf(v):
                raise CodecError(f"ArmSetpoint: infinite target {v!r}")
        _finite("ArmSetpoint", ff)
        return cls(t, q1, q2, *ff)


# --- uam/S/vehicle/state: autopilot -> arm controller ----------------------------------------------------
_VEHICLE_STATE = struct.Struct("<Q18d")
_VEHICLE_STATE_FRAME = _framed("<Q18d")


class VehicleState(NamedTuple):
    """The UAV's pose, velocities and commanded accelerations at sim time ``time_us``, model frame.

    ``pose`` = [x, y, z, phi, theta, psi] (m, rad; world NWU z-up, ZYX Euler), ``rates`` its time
    derivative (m/s, rad/s: Euler-angle rates, not body rates), ``accel`` the acceleration the flight
    controller expects (m/s^2, rad/s^2), used by the arm controller's coupling feed-forward.
    """

    time_us: int
    pose: tuple
    rates: tuple
    accel: tuple = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    KIND = 4

    def encode(self) -> bytes:
        return _VEHICLE_STATE_FRAME.pack(_HEADERS[self.KIND], self.time_us, *self.pose, *self.rates, *self.accel)

    @classmethod
    def decode(cls, payload: bytes) -> "VehicleState":
        t, *vals = _check(payload, cls.KIND, _VEHICLE_STATE, "VehicleState")
        _finite("VehicleState", vals)
        return cls(t, tuple(vals[0:6]), tuple(vals[6:12]), tuple(vals[12:18]))


# --- uam/S/arm/control: autopilot -> arm controller -------------------------------------------------------
NAME_LEN = 16  # bytes of a controller or parameter name on the wire (ASCII, NUL-padded), as MAVLink's param_id
MAX_LAW_PARAMS = 16  # plug-in parameters an ArmControl carries (name, value) at most
_ARM_CONTROL = struct.Struct(f"<IQB{NAME_LEN}s8dB" + f"{NAME_LEN}sd" * MAX_LAW_PARAMS)
REASON_LEN = 48  # bytes of an acknowledgement's reason (UTF-8, NUL-padded, cut to fit)


def _pack_text(text: str, size: int, name: str) -> bytes:
    data = text.encode("utf-8")
    if len(data) > size:
        raise CodecError(f"{name}: {text!r} longer than {size} bytes")
    return data


def _unpack_text(raw: bytes, name: str, *, ascii_only: bool) -> str:
    data = raw.rstrip(b"\0")
    if b"\0" in data:
        raise CodecError(f"{name}: NUL inside a text field")
    try:
        text = data.decode("ascii" if ascii_only else "utf-8")
    except UnicodeDecodeError as exc:
        raise CodecError(f"{name}: text field does not decode: {exc}") from None
    if ascii_only and not text.isprintable():
        raise CodecError(f"{name}: unprintable name {text!r}")
    return text


@dataclass(frozen=True)
class ArmControl:
    """The joint law the autopilot has in force, for the arm controller to use too.

    ``seq``: sequence number of this configuration (the acknowledgement names it). ``time_us``: the
    autopilot's sim time when it took effect there: the flight law uses it from the step after
    ``time_us`` on, the arm controller for the arm states answered with a vehicle state newer than
    ``time_us``. ``controller``: the law's name (``ismc``, ``smc``, ``pid``) and ``index`` its value of
    parameter UAM_CTRL. ``ismc`` = (k1, k2, W, Q, lam), ``pid`` = (kp, ki, kd): the gains of the joint
    loop (units as ``uam_sitl.control.config.IsmcGains`` / ``PidGains``). ``law_params``: a plug-in
    law's parameters as ((MAVLink name, value), ...), at most ``MAX_LAW_PARAMS``, empty for the
    built-in laws. Every value is finite.
    """

    seq: int
    time_us: int
    controller: str
    index: int
    ismc: tuple
    pid: tuple
    law_params: tuple = ()

    KIND = 5

    def encode(self) -> bytes:
        if len(self.ismc) != 5 or len(self.pid) != 3:
            raise CodecError("ArmControl: ismc needs 5 gains, pid 3")
        if len(self.law_params) > MAX_LAW_PARAMS:
            raise CodecError(f"ArmControl: {len(self.law_params)} law parameters, at most {MAX_LAW_PARAMS}")
        name = _pack_text(self.controller, NAME_LEN, "ArmControl")
        pairs = []
        for pname, value in self.law_params:
            pairs += [_pack_text(pname, NAME_LEN, "ArmControl"), float(value)]
        pairs += [b"", 0.0] * (MAX_LAW_PARAMS - len(self.law_params))
        return _header(self.KIND) + _ARM_CONTROL.pack(self.seq, self.time_us, self.index, name,
                                                      *self.ismc, *self.pid, len(self.law_params), *pairs)

    @classmethod
    def decode(cls, payload: bytes) -> "ArmControl":
        seq, t, index, name, *rest = _check(payload, cls.KIND, _ARM_CONTROL, "ArmControl")
        gains, count, pairs = rest[0:8], rest[8], rest[9:]
        if count > MAX_LAW_PARAMS:
            raise CodecError(f"ArmControl: {count} law parameters, at most {MAX_LAW_PARAMS}")
        law_params = tuple((_unpack_text(pairs[2 * i], "ArmControl", ascii_only=True), pairs[2 * i + 1])
                           for i in range(count))
        _finite("ArmControl", list(gains) + [v for _, v in law_params])
        if any(not pname for pname, _ in law_params):
            raise CodecError("ArmControl: empty law parameter name")
        controller = _unpack_text(name, "ArmControl", ascii_only=True)
        return cls(seq, t, controller, index, tuple(gains[0:5]), tuple(gains[5:8]), law_params)


# --- uam/S/arm/control_ack: arm controller -> autopilot ---------------------------------------------------
_ARM_CONTROL_ACK = struct.Struct(f"<IQ?B{NAME_LEN}s{REASON_LEN}s")


@dataclass(frozen=True)
class ArmControlAck:
    """The arm controller's answer to the ``ArmControl`` numbered ``seq``.

    ``accepted``: it is (or is going to be, at its step) the law in force; False: refused, ``reason``
    says why, and the law in force stays. ``time_us``: sim time of the arm state from which the law
    named here answers (accepted), or of the last one answered (refused). ``controller`` / ``index``:
    the law in force on the arm after this configuration.
    """

    seq: int
    time_us: int
    accepted: bool
    controller: str
    index: int
    reason: str = ""

    KIND = 6

    def encode(self) -> bytes:
        reason = self.reason.encode("utf-8")[:REASON_LEN].decode("utf-8", errors="ignore").encode("utf-8")
        name = _pack_text(self.controller, NAME_LEN, "ArmControlAck")
        return _header(self.KIND) + _ARM_CONTROL_ACK.pack(self.seq, self.time_us, bool(self.accepted), self.index,
                                                          name, reason)

    @classmethod
    def decode(cls, payload: bytes) -> "ArmControlAck":
        seq, t, accepted, index, name, reason = _check(payload, cls.KIND, _ARM_CONTROL_ACK, "ArmControlAck")
        return cls(seq, t, bool(accepted), _unpack_text(name, "ArmControlAck", ascii_only=True), index,
                   _unpack_text(reason, "ArmControlAck", ascii_only=False))


MESSAGES = (ArmState, ArmTorque, ArmSetpoint, VehicleState, ArmControl, ArmControlAck)


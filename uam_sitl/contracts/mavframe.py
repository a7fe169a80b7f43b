"""MAVLink 2 frames encoded in fewer Python steps than pymavlink's ``msg.pack(mav)``; same bytes.

pymavlink's ``pack`` builds a header object, a byte array grown three times and a CRC object, and
stores all of them on the message: ~5 us per message, and every step sends ~15 of them (the plant's
sensor frames, the autopilot's actuator reply and its telemetry streams). Here a frame is made in two
parts, so that one message sent on several links is packed once:

* :func:`payload`: the message's fields in wire order (one C ``attrgetter`` per message type; arrays
  flattened; strings as pymavlink keeps their bytes, ``_<name>_raw``) through the message's own
  ``struct``, trailing zero bytes stripped as MAVLink 2 does (at least one byte stays);
* :func:`frame`: the header (``seq``, system, component) and the CRC-16/MCRF4XX with the message's
  CRC extra (``fastcrc``, as pymavlink uses it) around a payload.

:class:`Packed` is a message to send given by its constructor's arguments: its payload is packed
from them (:func:`payload_of`) without building the pymavlink message, once for all the links it
goes out on.

:func:`encode` is both, for one ``mav`` (its ``seq``, ``srcSystem``, ``srcComponent``). Only unsigned
MAVLink 2 is done here: with signing on (``mav.signing.sign_outgoing``) it is ``msg.pack(mav)``.
Like ``pack``, it uses ``mav.seq`` and leaves it (the caller advances it per frame sent); unlike
``pack`` it does not store header, payload or CRC on ``msg``.
"""

from __future__ import annotations

import operator
import struct
from typing import Callable, NamedTuple

import fastcrc

from .mav import mavlink

_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid low 16 + high 8
_CRC = struct.Struct("<H")
_crc16 = fastcrc.crc16.mcrf4xx
_MAGIC = mavlink.PROTOCOL_MARKER_V2


class Plan(NamedTuple):
    """How to encode one message type: its id (low 16 bits, high 8 bits), CRC extra (one byte), the
    payload struct, ``values``: the message -> its fields in wire order (a tuple), ``wire``: the
    constructor's arguments (declaration order, a tuple) -> the same, ``defaults``: the
    constructor's default of each argument (None: none; the extension fields have one), and
    ``arrays``: (position in the wire-order fields, length) of each array field, last first (empty:
    no array field)."""

    id_low: int
    id_high: int
    crc_extra: bytes
    packer: struct.Struct
    values: Callable[[object], tuple]
    wire: Callable[[tuple], tuple]
    defaults: tuple
    arrays: tuple[tuple[int, int], ...]


def _plan(cls) -> Plan:
    by_name = dict(zip(cls.fieldnames, cls.fieldtypes))
    kinds = [by_name[n].split("[")[0] for n in cls.ordered_fieldnames]  # ``fieldtypes`` is in declaration order
    # pymavlink keeps a string field's bytes as ``_<name>_raw`` (its ``<name>`` is the decoded text)
    attrs = [f"_{n}_raw" if kind == "char" else n for n, kind in zip(cls.ordered_fieldnames, kinds)]
    arrays = tuple((i, n) for i, (kind, n) in enumerate(zip(kinds, cls.array_lengths)) if n and kind != "char")
    getter = operator.attrgetter(*attrs)
    values = getter if len(attrs) > 1 else (lambda msg: (getter(msg),))
    # the constructor takes the fields in declaration order (``fieldnames``)
    wire = operator.itemgetter(*[cls.fieldnames.index(n) for n in cls.ordered_fieldnames])
    wire = wire if len(attrs) > 1 else (lambda args: args)
    given = cls.__init__.__defaults__ or ()
    defaults = (None,) * (len(cls.fieldnames) - len(given)) + tuple(given)
    return Plan(cls.id & 0xFFFF, cls.id >> 16, bytes((cls.crc_extra,)), cls.unpacker, values, wire, defaults,
                arrays[::-1])


PLANS: dict[type, Plan] = {cls: _plan(cls) for cls in mavlink.mavlink_map.values()}


def payload(msg, plan: Plan | None = None) -> bytes:
    """The MAVLink 2 payload of ``msg`` (wire order, trailing zeros stripped); ``plan``: its type's
    (default ``PLANS[type(msg)]``)."""
    plan = plan or PLANS[type(msg)]
    return _pack(plan, plan.values(msg))


def payload_of(plan: Plan, args: tuple) -> bytes:
    """The payload of the message ``plan``'s type would be built from with ``args`` (its
    constructor's arguments; the omitted last ones take their defaults), without building it."""
    if len(args) < len(plan.defaults):
        args = args + plan.defaults[len(args):]
    return _pack(plan, plan.wire(args))


def _pack(plan: Plan, fields: tuple) -> bytes:
    if plan.arrays:
        fields = list(fields)
        for i, n in plan.arrays:  # last first: the positions before stay valid
            fields[i:i + 1] = fields[i][:n]
    return plan.packer.pack(*fields).rstrip(b"\x00") or b"\x00"


def frame(plan: Plan, body: bytes, seq: int, sysid: int, compid: int) -> bytes:
    """The unsigned MAVLink 2 frame of ``body`` (a :func:`payload` of ``plan``'s type) with sequence
    number ``seq`` from ``sysid``/``compid``."""
    header = _HEADER.pack(_MAGIC, len(body), 0, 0, seq, sysid, compid, plan.id_low, plan.id_high)
    crc = _crc16(plan.crc_extra, _crc16(header[1:] + body, 0xFFFF))
    return header + body + _CRC.pack(crc)


class Packed:
    """A message to send on one or more links, given by its type ``cls`` and its constructor's
    ``args``: its :attr:`body` (payload) is packed once, from the arguments, the first time a link
    frames it; :attr:`msg`, the pymavlink message, is built only when asked for (a link that signs
    packs it with pymavlink; a caller that reads fields)."""

    __slots__ = ("cls", "args", "plan", "_msg", "_body")

    def __init__(self, cls, args: tuple) -> None:
        self.cls = cls
        self.args = args
        self.plan = PLANS[cls]
        self._msg = None
        self._body: bytes | None = None

    @property
    def msg(self):
        """The pymavlink message."""
        if self._msg is None:
            self._msg = self.cls(*self.args)
        return self._msg

    @property
    def body(self) -> bytes:
        """The MAVLink 2 payload (as :func:`payload` of :attr:`msg`)."""
        if self._body is None:
            self._body = payload_of(self.plan, self.args)
        return self._body


def encode(msg, mav) -> bytes:
    """The frame ``msg.pack(mav)`` returns (MAVLink 2, ``mav``'s system, component and ``seq``)."""
    plan = PLANS.get(type(msg))
    if plan is None or mav.signing.sign_outgoing:
        return msg.pack(mav)
    return frame(plan, payload(msg, plan), mav.seq, mav.srcSystem, mav.srcComponent)

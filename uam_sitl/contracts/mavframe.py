"""One MAVLink 2 frame encoded in fewer Python steps than pymavlink's ``msg.pack(mav)``; same bytes.

pymavlink's ``pack`` builds a header object, a byte array grown three times and a CRC object, and
stores all of them on the message: ~5 us per message, and every step sends ~15 of them (the plant's
sensor frames, the autopilot's actuator reply and its telemetry streams). :func:`encode` packs the
payload with the message's own ``struct`` (fields in wire order, arrays flattened), strips its
trailing zero bytes as MAVLink 2 does (at least one byte stays), and adds the header and the
CRC-16/MCRF4XX with the message's CRC extra (``fastcrc``, as pymavlink uses it). Only unsigned
MAVLink 2 is done here: with signing on (``mav.signing.sign_outgoing``) it is ``msg.pack(mav)``.

Like ``pack``, it uses ``mav.seq`` and leaves it (the caller advances it per frame sent); unlike
``pack`` it does not store header, payload or CRC on ``msg``.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

import fastcrc

from .mav import mavlink

_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid low 16 + high 8
_CRC = struct.Struct("<H")
_crc16 = fastcrc.crc16.mcrf4xx


class _Plan(NamedTuple):
    """How to encode one message type: its id (low 16 bits, high 8 bits), CRC extra (one byte), the
    payload struct, the fields in wire order with their array length (0: a scalar or a string), and
    the names of the string fields (pymavlink keeps the bytes of some as ``_<name>_raw``)."""

    id_low: int
    id_high: int
    crc_extra: bytes
    packer: struct.Struct
    fields: tuple[tuple[str, int], ...]
    strings: frozenset


def _plan(cls) -> _Plan:
    names = cls.ordered_fieldnames
    kinds = [t.split("[")[0] for t in _wire_types(cls)]
    arrays = tuple(0 if kind == "char" else n for kind, n in zip(kinds, cls.array_lengths))
    strings = frozenset(n for n, kind in zip(names, kinds) if kind == "char")
    return _Plan(cls.id & 0xFFFF, cls.id >> 16, bytes((cls.crc_extra,)), cls.unpacker, tuple(zip(names, arrays)),
                 strings)


def _wire_types(cls) -> list[str]:
    """The C type of each field in wire order (``fieldtypes`` is in declaration order)."""
    by_name = dict(zip(cls.fieldnames, cls.fieldtypes))
    return [by_name[n] for n in cls.ordered_fieldnames]


_PLANS = {cls: _plan(cls) for cls in mavlink.mavlink_map.values()}


def encode(msg, mav) -> bytes:
    """The frame ``msg.pack(mav)`` returns (MAVLink 2, ``mav``'s system, component and ``seq``)."""
    plan = _PLANS.get(type(msg))
    if plan is None or mav.signing.sign_outgoing:
        return msg.pack(mav)
    values = []
    fields = msg.__dict__
    for name, n in plan.fields:
        if n:
            values.extend(fields[name][:n])
        elif name in plan.strings:
            values.append(fields.get(f"_{name}_raw", fields[name]))
        else:
            values.append(fields[name])
    payload = plan.packer.pack(*values).rstrip(b"\x00") or b"\x00"
    header = _HEADER.pack(mavlink.PROTOCOL_MARKER_V2, len(payload), 0, 0, mav.seq, mav.srcSystem,
                          mav.srcComponent, plan.id_low, plan.id_high)
    crc = _crc16(plan.crc_extra, _crc16(header[1:] + payload, 0xFFFF))
    return header + payload + _CRC.pack(crc)

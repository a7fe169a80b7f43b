"""The MAVLink frames of one UDP datagram, decoded in fewer Python steps than pymavlink's parser.

pymavlink's ``MAVLink.parse_buffer`` feeds a datagram through a byte-stream state machine (a dozen
method calls and buffer copies per frame, ~35 us); at the step rate the ground station receives
about nine frames per 10 ms step, so that parser was most of its CPU, taken from the two cores the
lockstep chain (plant, autopilot, arm controller) runs on.

:func:`decode_datagram` walks the frames of a datagram by their length fields and decodes every
well-formed, unsigned MAVLink 2 frame of a message without array fields itself: CRC-16/MCRF4XX with
the message's CRC extra (``fastcrc``, as pymavlink uses it), the zero-extended payload unpacked with
the message's own ``struct``, fields in declaration order, strings cut at their first NUL. The
result is the same pymavlink message object (fields, header, ``get_msgbuf()``, CRC) that
``parse_buffer`` builds. Given the ids that are ``wanted``, a well-formed frame of any other known
message (CRC checked) becomes a :class:`SkippedFrame`: its header and bytes, no fields (the ground
station records about half of the ids it receives, see ``VehicleLink.decoding_only``). Everything else (MAVLink 1, signed frames, array fields, unknown ids, a
bad CRC, bytes that are not a frame, a truncated frame) goes, from that frame to the end of the
datagram, through ``parse_buffer`` itself, so errors are reported and counted exactly as before.
"""

from __future__ import annotations

import operator
import struct
from typing import Callable, NamedTuple

import fastcrc

from uam_sitl.contracts.mav import mavlink

_MAGIC_V2 = mavlink.PROTOCOL_MARKER_V2
_HEADER_V2 = mavlink.HEADER_LEN_V2  # magic, len, incompat, compat, seq, sysid, compid, msgid (3 bytes)
_CRC = struct.Struct("<H")
_HEADER = struct.Struct("<BBBBBBBHB")  # the MAVLink 2 header, msgid as low 16 bits + high 8 bits
_crc16 = fastcrc.crc16.mcrf4xx
_Header = mavlink.MAVLink_header


class _Plan(NamedTuple):
    """How to decode one message type: its class, CRC extra (one byte), payload struct, the fields
    in declaration order from the wire's (an ``itemgetter``; None when the orders are the same) and
    the indices of its string fields."""

    cls: type
    crc_extra: bytes
    unpacker: struct.Struct
    orders: Callable[[tuple], tuple] | None
    strings: tuple[int, ...]


def _plans() -> dict[int, _Plan]:
    """Decoding plans (by id) of the message types without array fields, whose unpacked tuple maps
    1:1 onto the fields (a ``char[]`` is one ``bytes`` field)."""
    plans = {}
    for msg_id, cls in mavlink.mavlink_map.items():
        if sum(cls.lengths) != len(cls.lengths):
            continue
        orders = tuple(cls.orders)
        kinds = _wire_kinds(cls.unpacker.format)
        strings = tuple(i for i, o in enumerate(orders) if kinds[o] == "s")
        plans[msg_id] = _Plan(cls, bytes((cls.crc_extra,)), cls.unpacker,
                              None if orders == tuple(range(len(orders))) else operator.itemgetter(*orders), strings)
    return plans


def _wire_kinds(fmt: str) -> list[str]:
    """The struct code of each wire field of ``fmt`` ("<If10s" -> ["I", "f", "s"])."""
    kinds, digits = [], ""
    for ch in fmt.lstrip("<"):
        if ch.isdigit():
            digits += ch
        else:
            kinds.extend([ch] if ch == "s" else [ch] * int(digits or 1))
            digits = ""
    return kinds


_PLANS = _plans()
_CRC_EXTRAS = {msg_id: bytes((cls.crc_extra,)) for msg_id, cls in mavlink.mavlink_map.items()}


class SkippedFrame:
    """A well-formed, unsigned MAVLink 2 frame of a message that was not to be decoded: who sent
    it and its bytes (``get_msgbuf()``, for the .tlog), as a message object gives them."""

    __slots__ = ("msg_id", "_sysid", "_compid", "_frame")

    def __init__(self, msg_id: int, sysid: int, compid: int, frame: bytes) -> None:
        self.msg_id = msg_id
        self._sysid = sysid
        self._compid = compid
        self._frame = frame

    def get_srcSystem(self) -> int:  # noqa: N802 - pymavlink's name
        return self._sysid

    def get_srcComponent(self) -> int:  # noqa: N802
        return self._compid

    def get_msgbuf(self) -> bytes:
        return self._frame


def _decode_v2(frame: bytes, msg_id: int, plan: _Plan, mlen: int, compat: int, seq: int, sysid: int,
               compid: int):
    """The message of one unsigned MAVLink 2 frame of a planned type, or None if its CRC is wrong."""
    crc = _CRC.unpack_from(frame, _HEADER_V2 + mlen)[0]
    if _crc16(plan.crc_extra, _crc16(frame[1:_HEADER_V2 + mlen], 0xFFFF)) != crc:
        return None
    unpacker = plan.unpacker
    if mlen >= unpacker.size:
        fields = unpacker.unpack_from(frame, _HEADER_V2)
    else:  # MAVLink 2 truncates trailing zero bytes
        fields = unpacker.unpack(frame[_HEADER_V2:_HEADER_V2 + mlen] + bytes(unpacker.size - mlen))
    if plan.orders is not None:
        fields = plan.orders(fields)
    if plan.strings:
        fields = list(fields)
        for i in plan.strings:
            fields[i] = fields[i].rstrip(b"\x00")
    msg = plan.cls(*fields)
    msg._signed = False
    msg._msgbuf = bytearray(frame)
    msg._payload = msg._msgbuf[6:-2]  # as pymavlink slices it
    msg._crc = crc
    msg._header = _Header(msg_id, 0, compat, mlen, seq, sysid, compid)
    return msg


def _skipped(frame: bytes, msg_id: int, mlen: int, sysid: int, compid: int) -> SkippedFrame | None:
    """The :class:`SkippedFrame` of one unsigned MAVLink 2 frame of a known id, or None if its CRC
    is wrong (or the id unknown)."""
    crc_extra = _CRC_EXTRAS.get(msg_id)
    if crc_extra is None or _crc16(crc_extra, _crc16(frame[1:_HEADER_V2 + mlen], 0xFFFF)) \
            != _CRC.unpack_from(frame, _HEADER_V2 + mlen)[0]:
        return None
    return SkippedFrame(msg_id, sysid, compid, frame)


def decode_datagram(mav, data: bytes, wanted: frozenset | None = None) -> list:
    """Every message in ``data`` (one datagram), in order, as ``mav.parse_buffer(data)`` returns
    them (``BAD_DATA`` included); ``mav`` is the link's ``MAVLink`` decoder (its signing, if any,
    and any bytes it still holds from an earlier datagram, are honoured by handing over to it).
    ``wanted``: the message ids to decode (None: all); a frame of another id is a
    :class:`SkippedFrame` where it would have been a message."""
    if mav.signing.secret_key is not None or mav.buf_len() > 0:
        return mav.parse_buffer(data) or []
    out = []
    i, n = 0, len(data)
    while n - i >= _HEADER_V2 + 2:
        magic, mlen, incompat, compat, seq, sysid, compid, id_low, id_high = _HEADER.unpack_from(data, i)
        end = i + _HEADER_V2 + mlen + 2
        msg_id = id_low | id_high << 16
        if magic != _MAGIC_V2 or incompat != 0 or end > n:
            break
        if wanted is not None and msg_id not in wanted:
            msg = _skipped(data[i:end], msg_id, mlen, sysid, compid)
            if msg is None:
                break
            out.append(msg)
            i = end
            continue
        plan = _PLANS.get(msg_id)
        if plan is None:
            break
        msg = _decode_v2(data[i:end], msg_id, plan, mlen, compat, seq, sysid, compid)
        if msg is None:
            break
        out.append(msg)
        i = end
    if i < n:
        out.extend(mav.parse_buffer(data[i:]) or [])
    return out

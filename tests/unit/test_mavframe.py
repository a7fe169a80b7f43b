"""uam_sitl.contracts.mavframe.encode gives msg.pack(mav)'s bytes for every message of the dialect
(random payloads, zero payloads: MAVLink 2's trailing-zero truncation), and defers to pack when signing."""

import random

import pytest

from uam_sitl.contracts.mav import mavlink as M
from uam_sitl.contracts.mav import new_mavlink
from uam_sitl.contracts.mavframe import PLANS, Packed, encode, payload, payload_of


def _message(cls, rng: random.Random, zero: bool):
    """An instance of ``cls`` decoded (by pymavlink) from a random or all-zero payload."""
    size = cls.unpacker.size
    payload = bytes(size) if zero else bytes(rng.randrange(256) for _ in range(size))
    # a frame with that payload, through pymavlink's own parser: fields of the right types and shapes
    frame = bytearray(M.MAVLink_header(cls.id, 0, 0, size, 0, 7, 42).pack()) + payload
    crc = M.x25crc(frame[1:])
    crc.accumulate(bytes((cls.crc_extra,)))
    frame += crc.crc.to_bytes(2, "little")
    (msg,) = new_mavlink(1, 1).parse_buffer(bytes(frame))
    return msg


def _every_message(seed: int, zero: bool):
    """(class, random message) for every message type of the dialect, drawn from ``random.Random(seed)``."""
    rng = random.Random(seed)
    for cls in M.mavlink_map.values():
        msg = _message(cls, rng, zero)
        if msg.get_type() != "BAD_DATA" and not msg.get_type().startswith("UNKNOWN"):
            yield cls, msg


@pytest.mark.parametrize("zero", [False, True])
def test_every_message_encodes_as_pymavlink_packs_it(zero):
    checked = 0
    for _cls, msg in _every_message(15, zero):
        for seq in (0, 201):
            mav = new_mavlink(3, 1)
            mav.seq = seq
            got = encode(msg, mav)
            assert got == msg.pack(mav), msg.get_type()
            assert mav.seq == seq
        checked += 1
    assert checked > 200


def test_step_messages_encode_as_pymavlink_packs_them():
    mav = new_mavlink(1, 1)
    msgs = [M.MAVLink_named_value_float_message(1234, b"q1_sp", -0.25),
            M.MAVLink_local_position_ned_message(1234, 0.1, 0.0, -1.0, 0.0, 0.0, 0.0),
            M.MAVLink_hil_actuator_controls_message(10_000, [0.5] * 4 + [0.0] * 12, 129, 1),
            M.MAVLink_heartbeat_message(2, 12, 0, 0, 0, 3)]
    for m in msgs:
        assert encode(m, mav) == m.pack(mav)


def test_signed_links_are_packed_by_pymavlink():
    mav = new_mavlink(1, 1)
    mav.signing.secret_key = bytes(32)
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = 1000
    msg = M.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    frame = encode(msg, mav)
    assert frame[2] & M.MAVLINK_IFLAG_SIGNED and len(frame) == len(encode(msg, new_mavlink(1, 1))) + 13


@pytest.mark.parametrize("zero", [False, True])
def test_payloads_packed_from_constructor_arguments_are_the_messages(zero):
    """payload_of (a message's constructor arguments, no message built) == payload of the message,
    for every message type of the dialect; omitted extension fields take the constructor's defaults."""
    checked = 0
    for cls, msg in _every_message(16, zero):
        args = tuple(getattr(msg, f"_{name}_raw", getattr(msg, name)) for name in cls.fieldnames)
        assert payload_of(PLANS[cls], args) == payload(msg), msg.get_type()
        assert Packed(cls, args).body == payload(msg) and Packed(cls, args).msg.get_type() == msg.get_type()
        checked += 1
    assert checked > 200
    assert Packed(M.MAVLink_mission_current_message, (3,)).body == payload(M.MAVLink_mission_current_message(3))

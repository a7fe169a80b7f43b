"""ground_station.frames.decode_datagram gives what pymavlink's parse_buffer gives, frame for frame:
plain messages (decoded by the fast path), array messages, MAVLink 1, signed frames, bad CRCs,
garbage, truncated frames and a frame split over two datagrams (handed to pymavlink)."""

import math

from ground_station.frames import decode_datagram
from uam_sitl.contracts.mav import mavlink as M
from uam_sitl.contracts.mav import new_mavlink


def _telemetry() -> list:
    """A step's worth of the autopilot's telemetry, zero fields (MAVLink 2 truncates them) included."""
    return [
        M.MAVLink_local_position_ned_message(123_450, 0.1, -0.2, -1.0, 0.0, 0.0, 0.0),
        M.MAVLink_attitude_message(123_450, 0.01, -0.02, math.radians(30.0), 0.0, 0.0, 0.0),
        M.MAVLink_position_target_local_ned_message(123_450, M.MAV_FRAME_LOCAL_NED, 0x0DF8, 0.0, 1.0, -1.0,
                                                    0, 0, 0, 0, 0, 0, 0.5, 0),
        M.MAVLink_named_value_float_message(123_450, b"q1_sp", -0.25),
        M.MAVLink_named_value_float_message(123_450, b"q2", float("nan")),
        M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 129, 0x04040000, 4, 3),
        M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, b"Takeoff detected", 0, 0),
        M.MAVLink_attitude_quaternion_message(123_450, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 4),  # arrays
        M.MAVLink_mission_current_message(3, 7, M.MISSION_STATE_ACTIVE, 0),
    ]


def _packed(msgs, mav=None) -> bytes:
    mav = mav or new_mavlink(1, 1)
    return b"".join(m.pack(mav) for m in msgs)


def _same(a, b) -> None:
    assert a.get_type() == b.get_type()
    if a.get_type() == "BAD_DATA":
        assert bytes(a.data) == bytes(b.data) and a.reason == b.reason
        return
    assert a.to_dict() == b.to_dict() or _nan_equal(a.to_dict(), b.to_dict())
    assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
    assert a.get_payload() == b.get_payload()
    assert a.get_crc() == b.get_crc() and a.get_signed() == b.get_signed()
    assert vars(a.get_header()) == vars(b.get_header())


def _nan_equal(x: dict, y: dict) -> bool:
    return x.keys() == y.keys() and all(
        x[k] == y[k] or (isinstance(x[k], float) and math.isnan(x[k]) and math.isnan(y[k])) for k in x)


def _check(datagrams) -> list:
    fast, slow = new_mavlink(255, 190), new_mavlink(255, 190)
    got = [m for d in datagrams for m in decode_datagram(fast, d)]
    want = [m for d in datagrams for m in slow.parse_buffer(d) or []]
    assert len(got) == len(want)
    for a, b in zip(got, want):
        _same(a, b)
    return got


def test_a_step_of_telemetry_decodes_as_pymavlink_decodes_it():
    got = _check([_packed(_telemetry())])
    assert [m.get_type() for m in got][:4] == ["LOCAL_POSITION_NED", "ATTITUDE", "POSITION_TARGET_LOCAL_NED",
                                                 "NAMED_VALUE_FLOAT"]
    assert got[3].name == "q1_sp" and got[3].value == -0.25 and got[0].time_boot_ms == 123_450


def test_bad_crc_garbage_and_truncation_are_reported_like_pymavlink():
    good = _packed(_telemetry()[:3])
    corrupt = bytearray(good)
    corrupt[12] ^= 0xFF  # a payload byte of the first frame: its CRC no longer matches
    _check([bytes(corrupt), b"\x00\x01garbage" + good, good + b"\xfd\x1c\x00", good[:-5]])
    bad = [m for m in decode_datagram(new_mavlink(255, 190), bytes(corrupt)) if m.get_type() == "BAD_DATA"]
    assert bad


def test_mavlink1_and_signed_frames_go_through_pymavlink():
    v1 = new_mavlink(1, 1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    one = b"".join(m.pack(v1, force_mavlink1=True) for m in _telemetry()[:2])
    signer = new_mavlink(1, 1)
    signer.signing.secret_key = bytes(32)
    signer.signing.sign_outgoing = True
    signed = _packed(_telemetry()[:2], signer)
    got = _check([one, signed, one + _packed(_telemetry()[:2])])
    assert sum(m.get_type() == "LOCAL_POSITION_NED" for m in got) == 4


def test_a_frame_split_over_two_datagrams_is_completed_by_pymavlink():
    data = _packed(_telemetry())
    cut = len(data) - 7
    got = _check([data[:cut], data[cut:], data])
    assert len([m for m in got if m.get_type() == "MISSION_CURRENT"]) == 2


def test_plain_frames_are_decoded_without_pymavlinks_parser():
    mav = new_mavlink(255, 190)
    got = decode_datagram(mav, _packed(_telemetry()[:7]))
    assert len(got) == 7 and mav.total_packets_received == 0
    decode_datagram(mav, _packed(_telemetry()[7:]))
    assert mav.total_packets_received == 2  # ATTITUDE_QUATERNION (arrays) and what follows it


def test_frames_not_wanted_are_checked_and_kept_as_bytes_only():
    from ground_station.frames import SkippedFrame

    msgs = _telemetry()
    data = _packed(msgs)
    wanted = frozenset((M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_MISSION_CURRENT))
    mav = new_mavlink(255, 190)
    got = decode_datagram(mav, data, wanted)
    full = decode_datagram(new_mavlink(255, 190), data)
    assert len(got) == len(full) == len(msgs) and mav.total_packets_received == 0  # arrays skipped too
    for a, b in zip(got, full):
        if b.get_msgId() in wanted:
            _same(a, b)
        else:
            assert isinstance(a, SkippedFrame) and a.msg_id == b.get_msgId()
            assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
            assert (a.get_srcSystem(), a.get_srcComponent()) == (b.get_srcSystem(), b.get_srcComponent())
    corrupt = bytearray(data)
    corrupt[12] ^= 0xFF  # the first frame (not wanted) fails its CRC: pymavlink reports it, as without `wanted`
    kinds = [getattr(m, "get_type", lambda: "skipped")() for m in decode_datagram(new_mavlink(255, 190),
                                                                                 bytes(corrupt), wanted)]
    assert kinds[0] == "BAD_DATA"

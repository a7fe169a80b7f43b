"""Message rates (issue 6, item 3): HEARTBEAT on wall time, telemetry on sim time.

- ``--speed 1``: HEARTBEAT at 1 Hz +-10 % of wall time; each stream at its default rate
  (``autopilot.telemetry.DEFAULT_RATES_HZ``) in sim time; SET_MESSAGE_INTERVAL changes a rate, 0 restores
  the default, -1 stops the stream.
- ``--speed 4``: the sim-time rates hold (the vehicle's clock runs 4x faster, so do the streams).

Sim-time periods are read from the messages' own ``time_boot_ms`` stamps, which the autopilot takes
from the plant's clock.
"""

from __future__ import annotations

import statistics
import time

import pytest

from autopilot.telemetry import DEFAULT_RATES_HZ
from uam_sitl.mav import mavlink

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

STAMPED = {  # streams that carry time_boot_ms
    "ATTITUDE": mavlink.MAVLINK_MSG_ID_ATTITUDE,
    "ATTITUDE_QUATERNION": mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    "LOCAL_POSITION_NED": mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "GLOBAL_POSITION_INT": mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "POSITION_TARGET_LOCAL_NED": mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
}


def collect(conn, sysid: int, wall_s: float) -> list:
    """(wall arrival s, message) of every message from ``sysid`` for ``wall_s`` wall seconds."""
    out = []
    end = time.monotonic() + wall_s
    while (left := end - time.monotonic()) > 0:
        msg = conn.recv_match(blocking=True, timeout=min(left, 0.2))
        if msg is not None and msg.get_srcSystem() == sysid and msg.get_type() != "BAD_DATA":
            out.append((time.monotonic(), msg))
    return out


def stamps_ms(msgs: list, name: str) -> list[int]:
    return [m.time_boot_ms for _, m in msgs if m.get_type() == name]


def period_ms(stamps: list[int]) -> float:
    """The stream's period in sim ms: the median spacing of its time stamps."""
    assert len(stamps) >= 5, f"only {len(stamps)} messages"
    return statistics.median(b - a for a, b in zip(stamps, stamps[1:]))


def default_period_ms(name: str) -> float:
    return 1000.0 / DEFAULT_RATES_HZ[STAMPED[name]]


def set_interval(conn, sysid: int, msg_id: int, interval_us: float) -> int:
    """MAV_CMD_SET_MESSAGE_INTERVAL; returns the COMMAND_ACK result (one try, bounded wait)."""
    conn.mav.command_long_send(sysid, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, interval_us,
                               0, 0, 0, 0, 0)
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
        if ack is not None and ack.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return ack.result
    raise AssertionError("no COMMAND_ACK for SET_MESSAGE_INTERVAL within 3 s")


def drain(conn) -> None:
    while conn.recv_match(blocking=False) is not None:
        pass


def test_heartbeat_on_wall_time_and_streams_on_sim_time_at_speed_1(sitl_stack, mavlink_link):
    stack = sitl_stack(speed="1")
    sysid = stack.endpoints(0).sysid
    conn = mavlink_link(stack, 0)
    msgs = collect(conn, sysid, 5.5)
    beats = [w for w, m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1]
    assert len(beats) >= 5
    mean_period = (beats[-1] - beats[0]) / (len(beats) - 1)
    print(f"HEARTBEAT mean period {mean_period:.3f} s wall over {len(beats)} beats")
    assert 0.9 <= mean_period <= 1.1
    for name in STAMPED:
        stamps = stamps_ms(msgs, name)
        assert period_ms(stamps) == pytest.approx(default_period_ms(name), abs=0.5), name
        # the count over the sim span matches the rate (a dropped datagram or two allowed)
        span_s = (stamps[-1] - stamps[0]) / 1000.0
        expected = span_s * DEFAULT_RATES_HZ[STAMPED[name]] + 1
        assert expected - 2 <= len(stamps) <= expected + 1, (name, len(stamps), expected)


def test_set_message_interval_changes_restores_and_stops_a_stream(sitl_stack, mavlink_link):
    stack = sitl_stack(speed="1")
    sysid = stack.endpoints(0).sysid
    conn = mavlink_link(stack, 0)
    att = mavlink.MAVLINK_MSG_ID_ATTITUDE
    assert set_interval(conn, sysid, att, 200_000) == mavlink.MAV_RESULT_ACCEPTED
    drain(conn)
    msgs = collect(conn, sysid, 2.5)
    assert period_ms(stamps_ms(msgs, "ATTITUDE")[1:]) == pytest.approx(200.0, abs=0.5)
    # other streams are untouched
    assert period_ms(stamps_ms(msgs, "LOCAL_POSITION_NED")) == pytest.approx(default_period_ms("LOCAL_POSITION_NED"), abs=0.5)

    assert set_interval(conn, sysid, att, 0) == mavlink.MAV_RESULT_ACCEPTED
    drain(conn)
    msgs = collect(conn, sysid, 1.0)
    assert period_ms(stamps_ms(msgs, "ATTITUDE")[1:]) == pytest.approx(default_period_ms("ATTITUDE"), abs=0.5)

    assert set_interval(conn, sysid, att, -1) == mavlink.MAV_RESULT_ACCEPTED
    drain(conn)
    msgs = collect(conn, sysid, 1.5)
    lpos = stamps_ms(msgs, "LOCAL_POSITION_NED")
    assert lpos and lpos[-1] - lpos[0] >= 1000, "telemetry stopped altogether"
    assert stamps_ms(msgs, "ATTITUDE") == [], "ATTITUDE still streamed after interval -1"


def test_sim_time_rates_hold_at_speed_4(sitl_stack, mavlink_link):
    stack = sitl_stack(speed="4")
    sysid = stack.endpoints(0).sysid
    conn = mavlink_link(stack, 0)
    msgs = collect(conn, sysid, 3.0)
    for name in STAMPED:
        assert period_ms(stamps_ms(msgs, name)) == pytest.approx(default_period_ms(name), abs=0.5), name
    att = [(w, m.time_boot_ms) for w, m in msgs if m.get_type() == "ATTITUDE"]
    ratio = (att[-1][1] - att[0][1]) / 1000.0 / (att[-1][0] - att[0][0])
    print(f"sim/wall ratio at --speed 4: {ratio:.2f}")
    assert ratio > 1.5, "the vehicle's clock did not run faster than wall time at --speed 4"

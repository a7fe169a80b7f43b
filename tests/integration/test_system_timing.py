"""Timing of the messaging (issue 6, items 3 and 4): rates and latency.

Rates: HEARTBEAT on wall time, telemetry on sim time.
- ``--speed 1``: HEARTBEAT at 1 Hz +-10 % of wall time; each stream at its default rate
  (``autopilot.telemetry.DEFAULT_RATES_HZ``) in sim time; SET_MESSAGE_INTERVAL changes a rate, 0 restores
  the default, -1 stops the stream.
- ``--speed 4``: the sim-time rates hold (the vehicle's clock runs faster, so do the streams).
Sim-time periods are read from the messages' own ``time_boot_ms`` stamps (the plant's clock).

Latency, measured here and reported (``record_property`` and the test output); only a generous sanity
bound is asserted, the targets are the benchmarks' (``python -m benchmarks``):
- COMMAND_LONG -> COMMAND_ACK round trip over loopback at ``--speed 1``;
- Zenoh state -> torque: per step, the arrival of ``uam/S/arm/torque`` minus the arrival of
  ``uam/S/arm/state`` of the same sim time at an observer on the router (the arm controller's answer).

The ``--speed 1`` tests share one stack (module fixture), started as ``uam-sitl up`` starts it.
"""

from __future__ import annotations

import statistics
import time

import pytest

from autopilot.telemetry import DEFAULT_RATES_HZ
from uam_sitl.contracts.mav import mavlink
from uam_sitl.testing import mavlink_connection, running_stack

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

SANITY_BOUND_S = 0.5  # a healthy stack is ~1000x faster; this only catches a stuck one
ROUNDS = 40


@pytest.fixture(scope="module")
def stack1(tmp_path_factory):
    """One vehicle at --speed 1 for the whole module; stopped at the end, pass or fail."""
    with running_stack(speed="1", run_dir=str(tmp_path_factory.mktemp("speed1"))) as stack:
        yield stack


@pytest.fixture
def conn1(stack1):
    """A fresh MAVLink connection on the shared stack (HEARTBEAT seen); closed after the test."""
    with mavlink_connection(stack1, 0) as conn:
        yield conn


STAMPED = {  # streams that carry time_boot_ms
    "ATTITUDE": mavlink.MAVLINK_MSG_ID_ATTITUDE,
    "ATTITUDE_QUATERNION": mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    "LOCAL_POSITION_NED": mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "GLOBAL_POSITION_INT": mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "POSITION_TARGET_LOCAL_NED": mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
}
UNSTAMPED = {  # streams without a time field: counted between stamped messages (UDP keeps order here)
    "SYS_STATUS": mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    "EXTENDED_SYS_STATE": mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "VFR_HUD": mavlink.MAVLINK_MSG_ID_VFR_HUD,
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


def collect_sim(conn, sysid: int, sim_ms: int, timeout_s: float = 30.0) -> list:
    """Like :func:`collect`, until the vehicle's clock (LOCAL_POSITION_NED stamps) moved ``sim_ms``:
    judged on sim time, so a loaded machine that runs the stack slower changes nothing."""
    out, first = [], None
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = conn.recv_match(blocking=True, timeout=0.2)
        if msg is None or msg.get_srcSystem() != sysid or msg.get_type() == "BAD_DATA":
            continue
        out.append((time.monotonic(), msg))
        if msg.get_type() == "LOCAL_POSITION_NED":
            first = msg.time_boot_ms if first is None else first
            if msg.time_boot_ms - first >= sim_ms:
                return out
    raise AssertionError(f"the vehicle's clock did not advance {sim_ms} ms within {timeout_s} s wall")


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


def test_heartbeat_on_wall_time_and_streams_on_sim_time_at_speed_1(stack1, conn1):
    conn, sysid = conn1, stack1.endpoints(0).sysid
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
    # the streams without a time field: how many came between the first and the last position stamp
    order = [m for _, m in msgs]
    pos = [i for i, m in enumerate(order) if m.get_type() == "LOCAL_POSITION_NED"]
    span_s = (order[pos[-1]].time_boot_ms - order[pos[0]].time_boot_ms) / 1000.0
    between = order[pos[0]:pos[-1] + 1]
    for name, msg_id in UNSTAMPED.items():
        n = sum(1 for m in between if m.get_type() == name)
        expected = span_s * DEFAULT_RATES_HZ[msg_id]
        assert expected - 2 <= n <= expected + 2, (name, n, expected)
    # NAMED_VALUE_FLOAT: the arm's q1 sample stream, stamped
    q1 = [m.time_boot_ms for _, m in msgs if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "q1"]
    assert period_ms(q1) == pytest.approx(1000.0 / DEFAULT_RATES_HZ[mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT],
                                          abs=0.5)


def test_set_message_interval_changes_restores_and_stops_a_stream(stack1, conn1):
    conn, sysid = conn1, stack1.endpoints(0).sysid
    att = mavlink.MAVLINK_MSG_ID_ATTITUDE
    assert set_interval(conn, sysid, att, 200_000) == mavlink.MAV_RESULT_ACCEPTED
    drain(conn)
    msgs = collect_sim(conn, sysid, 2500)
    assert period_ms(stamps_ms(msgs, "ATTITUDE")[1:]) == pytest.approx(200.0, abs=0.5)
    # other streams are untouched
    assert period_ms(stamps_ms(msgs, "LOCAL_POSITION_NED")) == pytest.approx(default_period_ms("LOCAL_POSITION_NED"), abs=0.5)

    assert set_interval(conn, sysid, att, 0) == mavlink.MAV_RESULT_ACCEPTED
    drain(conn)
    msgs = collect_sim(conn, sysid, 1000)
    assert period_ms(stamps_ms(msgs, "ATTITUDE")[1:]) == pytest.approx(default_period_ms("ATTITUDE"), abs=0.5)

    assert set_interval(conn, sysid, att, -1) == mavlink.MAV_RESULT_ACCEPTED
    drain(conn)
    msgs = collect_sim(conn, sysid, 1500)  # raises if telemetry stopped altogether
    assert stamps_ms(msgs, "ATTITUDE") == [], "ATTITUDE still streamed after interval -1"


# --- latency ---------------------------------------------------------------------------------------------

def command_round_trip_s(conn, sysid: int) -> float:
    """One MAV_CMD_REQUEST_MESSAGE(AUTOPILOT_VERSION) -> its COMMAND_ACK, wall seconds."""
    t0 = time.perf_counter()
    conn.mav.command_long_send(sysid, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                               mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    while time.perf_counter() - t0 < 5.0:
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
        if ack is not None and ack.command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            return time.perf_counter() - t0
    raise AssertionError("no COMMAND_ACK within 5 s")


def test_command_ack_round_trip(stack1, conn1, record_property):
    conn, sysid = conn1, stack1.endpoints(0).sysid
    rtts = [command_round_trip_s(conn, sysid) for _ in range(ROUNDS)]
    median_ms = statistics.median(rtts) * 1e3
    worst_ms = max(rtts) * 1e3
    record_property("command_ack_rtt_median_ms", median_ms)
    print(f"COMMAND_ACK round trip over {ROUNDS}: median {median_ms:.3f} ms, max {worst_ms:.3f} ms")
    assert len(rtts) == ROUNDS
    assert median_ms / 1e3 < SANITY_BOUND_S


def test_zenoh_state_to_torque_round_trip(stack1, zenoh_tap, record_property):
    ep = stack1.endpoints(0)
    tap = zenoh_tap(stack1, [ep.key_arm_state, ep.key_arm_torque])
    tap.wait_for(lambda t: len(t.times(ep.key_arm_torque)) >= 300, 30, "300 torques")
    states = tap.arrivals(ep.key_arm_state)
    torques = tap.arrivals(ep.key_arm_torque)
    common = sorted(set(states) & set(torques))
    assert len(common) >= 250, "torques do not answer the observed states"
    delays = [torques[t] - states[t] for t in common]
    median_us = statistics.median(delays) * 1e6
    record_property("zenoh_state_torque_median_us", median_us)
    print(f"Zenoh state -> torque over {len(delays)} steps: median {median_us:.1f} us, "
          f"max {max(delays) * 1e6:.1f} us")
    assert median_us / 1e6 < SANITY_BOUND_S


def test_sim_time_rates_hold_at_speed_4(sitl_stack, mavlink_link):
    stack = sitl_stack(speed="4")
    sysid = stack.endpoints(0).sysid
    conn = mavlink_link(stack, 0)
    msgs = collect_sim(conn, sysid, 8000)
    for name in STAMPED:
        assert period_ms(stamps_ms(msgs, name)) == pytest.approx(default_period_ms(name), abs=0.5), name
    att = [(w, m.time_boot_ms) for w, m in msgs if m.get_type() == "ATTITUDE"]
    ratio = (att[-1][1] - att[0][1]) / 1000.0 / (att[-1][0] - att[0][0])
    print(f"sim/wall ratio at --speed 4: {ratio:.2f}")
    assert ratio > 1.5, "the vehicle's clock did not run faster than wall time at --speed 4"

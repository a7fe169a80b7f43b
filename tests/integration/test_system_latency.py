"""Latency (issue 6, item 4), measured here and reported; only a generous sanity bound is asserted
(the targets are the benchmarks', ``python -m benchmarks``).

- COMMAND_LONG -> COMMAND_ACK round trip over loopback at ``--speed 1``.
- Zenoh state -> torque: for each step, the arrival of ``uam/S/arm/torque`` minus the arrival of
  ``uam/S/arm/state`` of the same sim time at an observer on the router (the arm controller's answer).
"""

from __future__ import annotations

import statistics
import time

import pytest

from uam_sitl.mav import mavlink

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

SANITY_BOUND_S = 0.5  # a healthy stack is ~1000x faster; this only catches a stuck one
ROUNDS = 40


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


def test_command_ack_round_trip(sitl_stack, mavlink_link, record_property):
    stack = sitl_stack(speed="1")
    conn = mavlink_link(stack, 0)
    sysid = stack.endpoints(0).sysid
    rtts = [command_round_trip_s(conn, sysid) for _ in range(ROUNDS)]
    median_ms = statistics.median(rtts) * 1e3
    worst_ms = max(rtts) * 1e3
    record_property("command_ack_rtt_median_ms", median_ms)
    print(f"COMMAND_ACK round trip over {ROUNDS}: median {median_ms:.3f} ms, max {worst_ms:.3f} ms")
    assert len(rtts) == ROUNDS
    assert median_ms / 1e3 < SANITY_BOUND_S


def test_zenoh_state_to_torque_round_trip(sitl_stack, zenoh_tap, record_property):
    stack = sitl_stack(speed="1")
    ep = stack.endpoints(0)
    tap = zenoh_tap(stack, [ep.key_arm_state, ep.key_arm_torque])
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

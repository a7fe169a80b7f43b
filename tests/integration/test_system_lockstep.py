"""Lockstep over a full 50 s flight, observed on the wire (issue 6, item 1).

One stack at ``--speed max`` flies the paper's mission; a TCP tap between autopilot and plant records
every HIL_SENSOR / HIL_ACTUATOR_CONTROLS, a Zenoh subscriber every arm state / torque; the processes'
counters come from their logs after SIGTERM.
"""

from __future__ import annotations

from collections import Counter

import pytest

from .conftest import STEP_US, flight_start_index, late_counters, lockstep_segment

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

FLIGHT_STEPS = 50_000_000 // STEP_US  # 50 s of sim time in 10 ms steps


def test_exactly_one_actuator_message_per_sensor_message(paper_flight_max):
    sensors, actuators = lockstep_segment(paper_flight_max.conn)
    assert len(actuators) >= FLIGHT_STEPS
    dup = [t for t, n in Counter(actuators).items() if n != 1]
    assert not dup, f"{len(dup)} steps answered more than once, first {dup[:5]}"
    # every HIL_SENSOR of the lockstep segment got its reply, and no reply answers a step never sent
    # (the last sensor message may still be waiting for its reply when the stack stopped)
    assert set(actuators) <= set(sensors)
    unanswered = sorted(set(sensors) - set(actuators))
    assert unanswered in ([], [sensors[-1]]), f"unanswered steps {unanswered[:5]}"


def test_sim_time_strictly_increases_by_one_step(paper_flight_max):
    sensors, _ = lockstep_segment(paper_flight_max.conn)
    steps = {b - a for a, b in zip(sensors, sensors[1:])}
    assert steps == {STEP_US}, f"sim time steps seen: {sorted(steps)[:10]}"


def test_fifty_seconds_of_flight_are_fifty_seconds_of_steps(paper_flight_max):
    conn = paper_flight_max.conn
    i0 = flight_start_index(conn)
    t_arm = conn.actuator[i0][0]
    in_flight = [t for t in conn.sensor_us if t_arm <= t < t_arm + 50_000_000]
    assert len(in_flight) == FLIGHT_STEPS
    assert in_flight[-1] - in_flight[0] == (FLIGHT_STEPS - 1) * STEP_US
    # the vehicle really flew: motors on through the whole window
    assert all(any(c > 0 for c in a[1]) for a in conn.actuator[i0:i0 + FLIGHT_STEPS])


def test_every_arm_state_is_answered_by_one_torque_of_the_same_step(paper_flight_max):
    ep = paper_flight_max.endpoints
    z = paper_flight_max.zenoh
    states = z.times(ep.key_arm_state)
    torques = z.times(ep.key_arm_torque)
    conn = paper_flight_max.conn
    t_arm = conn.actuator[flight_start_index(conn)][0]
    window = range(t_arm, t_arm + 50_000_000)
    w_states = [t for t in states if t in window]
    w_torques = [t for t in torques if t in window]
    assert len(w_states) == FLIGHT_STEPS, "the observer missed arm states"
    dup = [t for t, n in Counter(w_torques).items() if n != 1]
    assert not dup, f"steps with more than one torque: {dup[:5]}"
    assert set(w_torques) == set(w_states)
    # the plant's own count agrees: one torque per step, none stale or late
    sim = paper_flight_max.counters["sim-1"]
    assert sim.get("steps", 0) >= FLIGHT_STEPS
    assert sim.get("stale_torque", 0) == 0


def test_no_late_reply_counter_above_zero(paper_flight_max):
    counters = paper_flight_max.counters
    assert counters.get("sim-1"), "the plant logged no counters at exit"
    assert counters.get("arm-1"), "the arm controller logged no counters at exit"
    late = {name: late_counters(c) for name, c in counters.items()}
    assert "late_replies" in late["sim-1"] and "late_torque" in late["sim-1"]
    assert all(v == 0 for c in late.values() for v in c.values()), late

"""The autopilot's arm-state intake (``autopilot.arm_link.ArmLink``) without a Zenoh session: payloads
go into its subscriber callback as Zenoh would deliver them, and ``arm_state_for`` hands out the state
of a given step (the flight controller takes t_{k-1}'s, telemetry t_k's; ARCHITECTURE.md)."""

import math
import threading

import pytest

from autopilot.arm_link import SETPOINT_REFRESH_US, ArmLink, setpoint_due
from uam_sitl.contracts import codec
from uam_sitl.contracts.instance import endpoints
from uam_sitl.testing import BusSample

STEP = 10_000


def _state(t_us: int, q1: float = 0.0) -> codec.ArmState:
    return codec.ArmState(t_us, q1, 0.0, 0.0, 0.0, 0.0, 0.0)


def _deliver(link: ArmLink, st: codec.ArmState) -> None:
    link._on_arm_state(BusSample(st.encode()))


def test_the_state_of_the_asked_step_not_the_newest():
    link = ArmLink(endpoints(0))
    for k in range(1, 4):
        _deliver(link, _state(k * STEP, q1=0.1 * k))
    # t_k = 30 ms is here already: the controller still gets t_{k-1} = 20 ms, telemetry t_k
    assert link.arm_state_for(2 * STEP, STEP, 0.5).time_us == 2 * STEP
    assert link.arm_state_for(3 * STEP, STEP, 0.5).q1 == pytest.approx(0.3)
    assert link.arm_state.time_us == 3 * STEP
    assert link.counters["late_arm_state"] == 0


def test_waits_for_the_step_while_the_bus_flows_then_takes_it():
    link = ArmLink(endpoints(0))
    _deliver(link, _state(STEP))
    feeder = threading.Timer(0.02, _deliver, (link, _state(2 * STEP, q1=0.5)))
    feeder.start()
    try:
        st = link.arm_state_for(2 * STEP, STEP, 5.0)  # the newest is of the step before: wait for it
    finally:
        feeder.join()
    assert st.time_us == 2 * STEP and st.q1 == 0.5
    assert link.counters["late_arm_state"] == 0


def test_a_late_state_is_counted_and_the_older_one_used():
    link = ArmLink(endpoints(0))
    _deliver(link, _state(STEP))
    st = link.arm_state_for(2 * STEP, STEP, 0.01)
    assert st.time_us == STEP
    assert link.counters["late_arm_state"] == 1


def test_no_waiting_without_a_flowing_bus():
    link = ArmLink(endpoints(0))
    assert link.arm_state_for(STEP, STEP, 5.0) is None  # nothing ever came: at once, nothing made up
    _deliver(link, _state(STEP))
    assert link.arm_state_for(9 * STEP, STEP, 5.0).time_us == STEP  # stale bus: the newest, at once
    assert link.arm_state_for(0, STEP, 5.0) is None  # before every state we have
    assert link.counters["late_arm_state"] == 0


def test_a_state_overtaken_by_a_newer_one_is_put_in_its_place():
    link = ArmLink(endpoints(0))
    _deliver(link, _state(STEP))
    _deliver(link, _state(3 * STEP, q1=0.3))  # t = 20 ms comes after 30 ms (router vs direct link)
    _deliver(link, _state(2 * STEP, q1=0.2))
    assert link.arm_state_for(2 * STEP, STEP, 0.01).q1 == pytest.approx(0.2)
    assert link.arm_state.time_us == 3 * STEP
    assert link.counters["reordered_arm_state"] == 1 and link.counters["late_arm_state"] == 0


def test_a_plant_restart_starts_the_history_over_and_garbage_is_counted():
    link = ArmLink(endpoints(0))
    for k in range(5, 8):
        _deliver(link, _state(k * STEP))
    _deliver(link, _state(STEP, q1=0.7))  # sim time went back past everything kept: a new run
    assert link.arm_state_for(6 * STEP, STEP, 0.01).q1 == 0.7  # only the new run's states count
    link._on_arm_state(BusSample(b"\x00garbage"))
    assert link.counters["bad_arm_state"] == 1
    assert link.arm_state.q1 == 0.7


def test_an_arm_setpoint_is_published_when_it_changes_or_a_second_passed():
    sp = codec.ArmSetpoint
    assert setpoint_due(None, sp(0, 0.0, 0.0))
    last = sp(0, 0.1, 0.2)
    assert not setpoint_due(last, sp(10_000, 0.1, 0.2))
    assert setpoint_due(last, sp(10_000, 0.1, 0.2000001))
    assert setpoint_due(last, sp(10_000, 0.1, 0.2, dq1=0.01))  # the feed-forward is part of it
    assert setpoint_due(last, sp(SETPOINT_REFRESH_US, 0.1, 0.2))  # refreshed for a restarted arm controller
    assert not setpoint_due(last, sp(SETPOINT_REFRESH_US - 10_000, 0.1, 0.2))
    assert setpoint_due(sp(50_000, 0.1, 0.2), sp(0, 0.1, 0.2))  # the plant restarted
    nan = sp(0, math.nan, 0.2)
    assert not setpoint_due(nan, sp(10_000, math.nan, 0.2))  # NaN ("leave as is") equals NaN here
    assert setpoint_due(nan, sp(10_000, 0.0, 0.2))


class _Publisher:
    def __init__(self, key: str, wire: list) -> None:
        self.key, self.wire = key, wire

    def put(self, payload: bytes) -> None:
        self.wire.append((self.key, payload))


def test_publish_sends_a_changed_setpoint_before_the_vehicle_state_and_an_unchanged_one_not_at_all():
    link = ArmLink(endpoints(0))
    wire: list = []
    link._session = object()  # publish() only checks that a session is open
    link._pub_setpoint, link._pub_vehicle = _Publisher("setpoint", wire), _Publisher("vehicle", wire)
    vs = lambda t: codec.VehicleState(t, (0.0,) * 6, (0.0,) * 6)  # noqa: E731
    for k, q1 in enumerate((0.0, 0.0, 0.3, 0.3)):
        link.publish(vs(k * STEP), codec.ArmSetpoint(k * STEP, q1, 0.0))
    assert [key for key, _ in wire] == ["setpoint", "vehicle", "vehicle", "setpoint", "vehicle", "vehicle"]
    assert codec.ArmSetpoint.decode(wire[3][1]) == codec.ArmSetpoint(2 * STEP, 0.3, 0.0)
    assert link.counters["setpoints_published"] == 2 and link.counters["published"] == 4

"""Stamps are checked, not trusted (docs/SECURITY.md): the lockstep rules that refuse samples from
beyond the next step, the plant's torque window, the arm controller's and the autopilot's input
buffers, the arm controller judged alive by the torques the plant applies, and the plant that stops
the motors of a silent lockstep peer. No Zenoh session: payloads go into the subscriber callbacks as
Zenoh would deliver them; the plant's server runs in a thread against a scripted TCP autopilot."""

import math
import threading
import time

import numpy as np
import pytest

from arm_controller.config import ArmConfig
from arm_controller.inputs import InputPolicy
from arm_controller.node import COUNTERS
from autopilot.arm_link import ArmLink
from uam_sitl.contracts import codec, instance, lockstep
from uam_sitl.contracts.stamped import StampedBuffer
from uam_sitl.sim import arm_bus as arm_bus_mod
from uam_sitl.sim.arm_bus import GIVE_UP_STEPS, TORQUE_WINDOW, ArmBus, torque_refusal
from uam_sitl.sim.main import SimConfig, SimServer
from tests.unit.test_sim_server import STEP_US, Autopilot, StandInPlant, running_server
from uam_sitl.testing import BusSample

pytestmark = pytest.mark.timeout(30)

STEP = 10_000
FAR_FUTURE = 2**64 - 1


class _Publisher:
    def __init__(self) -> None:
        self.puts = []

    def put(self, data) -> None:
        self.puts.append(data)


def _arm_state(t_us, torque_time_us=0, q1=0.0):
    return codec.ArmState(t_us, q1, 0.0, 0.0, 0.0, 0.0, 0.0, torque_time_us)


def _vehicle_state(t_us):
    return codec.VehicleState(t_us, (0.0,) * 6, (0.0,) * 6, (0.0,) * 6)


# --- the rules -----------------------------------------------------------------------------------------------

def test_beyond_next_step_refuses_only_what_no_honest_producer_has_yet():
    assert not lockstep.beyond_next_step(30_000, 20_000, STEP)  # the next step: may already be there
    assert not lockstep.beyond_next_step(10_000, 20_000, STEP)  # the past is the rules' business
    assert lockstep.beyond_next_step(30_001, 20_000, STEP)
    assert lockstep.beyond_next_step(FAR_FUTURE, 20_000, STEP)
    assert not lockstep.beyond_next_step(FAR_FUTURE, None, STEP)  # step not known yet: dropped later
    assert not lockstep.beyond_next_step(FAR_FUTURE, 20_000, None)


def test_arm_answers_reads_the_age_of_the_torque_the_plant_applied():
    assert lockstep.arm_answers(_arm_state(1_000_000, 990_000))  # lockstep: the step before
    assert lockstep.arm_answers(_arm_state(1_000_000, 1_000_000 - lockstep.ARM_ANSWER_MAX_AGE_US))
    assert not lockstep.arm_answers(_arm_state(1_000_000, 1_000_000 - lockstep.ARM_ANSWER_MAX_AGE_US - 1))
    assert not lockstep.arm_answers(_arm_state(1_000_000, 0))  # none applied since the plant started


def test_arm_state_carries_the_torque_stamp_and_non_finite_values_do_not_decode():
    st = _arm_state(40_000, 30_000, q1=0.25)
    assert codec.ArmState.decode(st.encode()) == st
    assert codec.ArmState(1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).torque_time_us == 0
    for bad in (codec.ArmState(1, math.nan, 0, 0, 0, 0, 0), codec.ArmState(1, 0, 0, 0, 0, math.inf, 0)):
        with pytest.raises(codec.CodecError):
            codec.ArmState.decode(bad.encode())
    for bad in (codec.ArmTorque(1, math.nan, 0.0), codec.ArmTorque(1, 0.0, -math.inf)):
        with pytest.raises(codec.CodecError):
            codec.ArmTorque.decode(bad.encode())


def test_drop_after_removes_only_the_newer_samples():
    buf = StampedBuffer(8)
    for t in (10, 20, 30, 40):
        buf.insert(_arm_state(t))
    assert buf.drop_after(25) == 2
    assert [s.time_us for s in buf] == [10, 20]
    assert buf.drop_after(25) == 0


# --- the plant's torque window ------------------------------------------------------------------------------

def test_torque_refusal_window():
    published = [10_000, 20_000, 30_000]
    assert torque_refusal(30_000, published) is None
    assert torque_refusal(10_000, published) is None
    assert torque_refusal(30_001, published) == "torque_future"
    assert torque_refusal(FAR_FUTURE, published) == "torque_future"
    assert torque_refusal(0, published) == "torque_past"
    assert torque_refusal(15_000, published) == "torque_past"  # no step of the plant's
    assert torque_refusal(10_000, []) == "torque_future"  # nothing published yet


def _plant_bus():
    bus = ArmBus(instance.endpoints(0))
    bus._pub = _Publisher()
    bus._arm_alive = bus._matched = True
    return bus


def _torque(bus, t_us, tau=(0.5, -0.5)):
    bus._on_torque(BusSample(codec.ArmTorque(t_us, *tau).encode()))


def test_a_future_torque_never_stands_in_for_a_later_step():
    bus = _plant_bus()
    bus.publish_state(_arm_state(10_000))
    _torque(bus, FAR_FUTURE, (1.0, -1.0))  # the attack of issue 13: froze every genuine torque after it
    _torque(bus, 20_000, (1.0, -1.0))  # one step ahead of the plant: no arm state of it exists yet
    _torque(bus, 10_000, (0.25, 0.5))
    assert bus.counters["torque_future"] == 2
    assert bus.wait_torque(10_000, time.monotonic() + 1.0) == codec.ArmTorque(10_000, 0.25, 0.5)
    for k in range(2, 40):  # every later step still gets its genuine answer
        bus.publish_state(_arm_state(k * STEP))
        _torque(bus, FAR_FUTURE)
        _torque(bus, k * STEP, (0.1 * k, 0.0))
        got = bus.wait_torque(k * STEP, time.monotonic() + 1.0)
        assert got is not None and got.time_us == k * STEP and got.tau1 == pytest.approx(0.1 * k)
    assert bus.counters["torque_future"] == 40
    assert bus.latest_torque().time_us == 39 * STEP


def test_past_torques_are_dropped_and_a_plant_restart_forgets_the_old_clock():
    bus = _plant_bus()
    for k in range(1, TORQUE_WINDOW + 3):
        bus.publish_state(_arm_state(k * STEP))
    _torque(bus, STEP)  # older than the window
    assert bus.counters["torque_past"] == 1 and bus.latest_torque() is None
    _torque(bus, (TORQUE_WINDOW + 2) * STEP)
    bus.publish_state(_arm_state(0))  # the plant restarted: the clock went back
    assert bus.latest_torque() is None
    _torque(bus, (TORQUE_WINDOW + 2) * STEP)
    assert bus.counters["torque_future"] == 1


def test_the_plant_stops_waiting_for_an_arm_that_does_not_answer_whatever_its_token(caplog):
    bus = _plant_bus()
    bus.publish_state(_arm_state(STEP))
    assert bus.expects_torque
    for k in range(GIVE_UP_STEPS):
        assert bus.expects_torque
        bus.torque_missed(k * STEP)
    assert bus.arm_alive  # the token is still there ...
    assert not bus.expects_torque  # ... but the plant no longer waits for it
    assert bus.counters["arm_not_answering"] == 1
    assert "not waiting for its torque" in caplog.text
    _torque(bus, STEP)  # a genuine answer, late: the arm answers again
    assert bus.expects_torque


# --- the arm controller's inputs ------------------------------------------------------------------------------

def _policy():
    counters = {name: 0 for name in COUNTERS}
    policy = InputPolicy(ArmConfig(), counters)
    policy.set_autopilot_alive(True)
    return policy, counters


def _answer(policy, t_us):
    policy.begin(_arm_state(t_us))
    return policy.select(_arm_state(t_us))


def test_future_setpoints_do_not_make_later_joint_commands_no_ops():
    policy, counters = _policy()
    for k in (1, 2):
        _answer(policy, k * STEP)
    # the attack of issue 13: 64 future-stamped NaN setpoints filled the history and pushed out every later one
    for i in range(ArmConfig().history):
        policy.push_setpoint(codec.ArmSetpoint(FAR_FUTURE - i, math.nan, math.nan))
    assert counters["future_inputs"] == ArmConfig().history and not policy.setpoints
    policy.push_setpoint(codec.ArmSetpoint(2 * STEP, 0.5, -0.25))
    _answer(policy, 3 * STEP)
    assert (policy.targets.q1, policy.targets.q2) == (0.5, -0.25)


def test_future_vehicle_states_are_refused_and_never_end_a_wait():
    policy, counters = _policy()
    for k in (1, 2):
        policy.push_vehicle_state(_vehicle_state((k - 1) * STEP))
        _answer(policy, k * STEP)
    policy.push_vehicle_state(_vehicle_state(4 * STEP))  # two steps ahead of the arm state answered
    assert counters["future_inputs"] == 1
    policy.push_vehicle_state(_vehicle_state(3 * STEP))  # the next step's: an honest one may be here
    assert counters["future_inputs"] == 1 and policy.vehicle_states.newest.time_us == 3 * STEP
    policy.vehicle_states.drop_after(STEP)
    policy.begin(_arm_state(3 * STEP))
    assert policy.vs_needed()  # t_{k-1} = 20 ms is missing: worth waiting for, not settled by a fake
    policy.push_vehicle_state(_vehicle_state(FAR_FUTURE))
    assert policy.vs_needed() and counters["future_inputs"] == 2


def test_before_the_step_is_known_what_is_beyond_is_dropped_as_soon_as_it_is():
    policy, counters = _policy()
    policy.push_vehicle_state(_vehicle_state(FAR_FUTURE))
    policy.push_setpoint(codec.ArmSetpoint(FAR_FUTURE, 0.3, 0.3))
    _answer(policy, STEP)
    assert counters["future_inputs"] == 0  # one arm state: the step is not known yet
    _answer(policy, 2 * STEP)
    assert counters["future_inputs"] == 2 and not policy.vehicle_states and not policy.setpoints


# --- the autopilot's arm states and its judgement of the arm controller ------------------------------------------

def _deliver(link, st):
    link._on_arm_state(BusSample(st.encode()))


def _token(link, declared=True):
    import zenoh

    link._put_kind = zenoh.SampleKind.PUT
    link._on_arm_alive(BusSample(b"", zenoh.SampleKind.PUT if declared else zenoh.SampleKind.DELETE))


def test_the_autopilot_refuses_arm_states_beyond_the_next_step():
    link = ArmLink(instance.endpoints(0))
    _deliver(link, _arm_state(STEP))
    _deliver(link, _arm_state(FAR_FUTURE))  # before its first step: kept for now ...
    link.begin_step(2 * STEP, STEP)  # ... and dropped once the step is known
    assert link.counters["future_arm_state"] == 1
    _deliver(link, _arm_state(2 * STEP, STEP))
    _deliver(link, _arm_state(4 * STEP, 3 * STEP))
    _deliver(link, _arm_state(FAR_FUTURE, FAR_FUTURE))
    assert link.counters["future_arm_state"] == 3
    _deliver(link, _arm_state(3 * STEP, 2 * STEP))  # the next step's: an honest plant may be there
    assert link.arm_state.time_us == 3 * STEP
    assert link.arm_state_for(2 * STEP, STEP, 0.5).time_us == 2 * STEP


def test_a_token_alone_does_not_keep_the_arm_controller_alive():
    link = ArmLink(instance.endpoints(0))
    _token(link)
    assert link.take_alive_news() == [True]  # no arm state yet: the token decides
    _deliver(link, _arm_state(1_000_000, 990_000))
    assert link.take_alive_news() == []
    # the arm controller died, a fake token stays: the plant's arm states say no torque comes
    _deliver(link, _arm_state(1_300_000, 990_000))
    assert link.take_alive_news() == [False]
    assert link.counters["arm_not_answering"] == 1
    _token(link)  # another token (fake, or an arm controller starting) does not revive it
    assert link.take_alive_news() == [False]
    _deliver(link, _arm_state(1_310_000, 1_300_000))  # torques applied again
    assert link.take_alive_news() == [True]
    _token(link, declared=False)
    assert link.take_alive_news() == [False]
    _deliver(link, _arm_state(1_320_000, 1_310_000))
    assert link.take_alive_news() == []  # answering without a token: still not alive


# --- the plant's bounded trust in its lockstep peer ----------------------------------------------------------

@pytest.fixture
def patient_server():
    """A plant with a short lockstep bound (0.2 s) and the motors stopped after 0.5 s of silence."""
    with running_server(motor_stop_after_s=0.5) as pair:
        yield pair


def test_a_peer_that_answers_once_and_goes_silent_ends_with_the_motors_off(patient_server, caplog):
    srv, plant = patient_server
    ap = Autopilot(srv.link.port)
    try:
        t = ap.synced_sensor().time_usec
        ap.reply(t, motors=(0.75, 0.75, 0.75, 0.75))
        t = ap.next_sensor().time_usec
        t_silent = time.monotonic()
        # silent: one late step (0.2 s) holds 0.75, the motors stop after 0.5 s without a usable reply
        while srv.counters["motor_stops"] == 0 and time.monotonic() - t_silent < 3.0:
            ap.next_sensor(timeout=3)
        assert srv.counters["motor_stops"] == 1
        assert 0.5 <= time.monotonic() - t_silent < 1.5
        ap.next_sensor(timeout=3)
        assert plant.commands[-1][1] == (0.0, 0.0, 0.0, 0.0)
        assert (0.75, 0.75, 0.75, 0.75) in [c[1] for c in plant.commands]
        assert "motors stopped" in caplog.text
        # an answer again puts its commands in force at once
        t = ap.next_sensor(timeout=3).time_usec
        ap.reply(t, motors=(0.5, 0.5, 0.5, 0.5))
        ap.next_sensor(timeout=3)
        assert plant.commands[-1][1] == (0.5, 0.5, 0.5, 0.5)
        assert srv.counters["motor_stops"] == 1 and not srv.motors_stopped
    finally:
        ap.close()


def test_rejected_replies_are_no_answer_for_the_motor_stop(patient_server):
    srv, plant = patient_server
    ap = Autopilot(srv.link.port)
    try:
        t = ap.synced_sensor().time_usec
        ap.reply(t, motors=(0.75, 0.75, 0.75, 0.75))
        end = time.monotonic() + 1.5
        while time.monotonic() < end:  # answers every step in time, with NaN: rejected, not usable
            t = ap.next_sensor().time_usec
            ap.reply(t, motors=(math.nan, 0.75, 0.75, 0.75))
        ap.next_sensor()
        assert srv.counters["motor_stops"] == 1 and srv.counters["late_replies"] == 0
        assert plant.commands[-1][1] == (0.0, 0.0, 0.0, 0.0)
    finally:
        ap.close()


def test_the_plant_reports_the_stamp_of_the_torque_it_applied():
    srv = SimServer(SimConfig(), instance.endpoints(0, sim_port=0), StandInPlant())
    bus = _plant_bus()
    srv.arm_bus = bus
    srv.link.send = lambda data: None
    state = srv.plant.state
    srv._publish(state)
    assert codec.ArmState.decode(bus._pub.puts[-1]).torque_time_us == 0
    _torque(bus, state.time_us, (0.25, 0.0))
    srv._take_latest_torque()
    assert srv.torque_time_us == state.time_us and np.allclose(srv.torques, [0.25, 0.0])
    srv._publish(srv.plant.step(np.zeros(4), srv.torques))
    assert codec.ArmState.decode(bus._pub.puts[-1]).torque_time_us == state.time_us
    assert arm_bus_mod.TORQUE_WINDOW >= 2


# --- joint commands: applied, or the operator is told why not ------------------------------------------------

def test_an_accepted_joint_command_without_an_arm_controller_says_so():
    from tests.unit.autopilot_sim import Sim
    from uam_sitl.contracts.mav import mavlink

    sim = Sim()
    sim.run(0.1)
    sim.vehicle.set_arm_controller_alive(False, sim.t_us)  # disarmed on the ground: nothing frozen
    assert sim.command(mavlink.MAV_CMD_DO_SET_ACTUATOR, 0.5).result == mavlink.MAV_RESULT_ACCEPTED
    assert [t for t in sim.texts() if "arm targets kept (command)" in t]
    sim.run(0.2)
    assert sim.out.arm_setpoint.q1 > 0  # kept: published, so an arm controller that comes applies it
    sim.vehicle.set_arm_controller_alive(True, sim.t_us)
    before = len(sim.texts())
    assert sim.command(mavlink.MAV_CMD_DO_SET_ACTUATOR, -0.5).result == mavlink.MAV_RESULT_ACCEPTED
    assert not [t for t in sim.texts()[before:] if "arm targets" in t]

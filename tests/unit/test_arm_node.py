"""The arm controller node: ordering (t_{k-1} inputs), targets (clamp, NaN), bad payloads, Zenoh wiring.

The logic tests drive ``ArmNode.answer`` directly with a recording law; the Zenoh tests run an
in-process router and fake plant / autopilot sessions on a free port.
"""

from __future__ import annotations

import math
import threading
import time

import pytest

from arm_controller.config import ArmConfig
from arm_controller.node import ArmNode
from uam_sitl.contracts.bus import open_session
from uam_sitl.contracts.codec import ArmSetpoint, ArmState, ArmTorque, VehicleState
from uam_sitl.contracts.config import ConfigError, load_config
from uam_sitl.contracts.instance import endpoints
from uam_sitl.orchestration.router import open_router
from uam_sitl.testing import free_port

STEP = 10_000  # us


class RecordingLaw:
    """Records its inputs; the torque is the target error, so clamping and NaN show in the output."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def update(self, t_us, arm_state, vehicle_state, arm_setpoint):
        self.calls.append((t_us, arm_state, vehicle_state, arm_setpoint))
        return arm_setpoint.q1 - arm_state.q1, arm_setpoint.q2 - arm_state.q2


def arm(t_us: int, q1: float = 0.0, q2: float = 0.0) -> ArmState:
    return ArmState(t_us, q1, q2, 0.0, 0.0, 0.0, 0.0)


def vehicle(t_us: int, x: float = 0.0) -> VehicleState:
    return VehicleState(t_us, (x, 0.0, 1.0, 0.0, 0.0, 0.0), (0.0,) * 6)


def make_node(**cfg) -> tuple[ArmNode, RecordingLaw]:
    law = RecordingLaw()
    return ArmNode(ArmConfig(**cfg), endpoints(0), law), law


# --- logic -----------------------------------------------------------------------------------------------

def test_answers_each_state_with_its_time_and_previous_step_vehicle_state():
    node, law = make_node()
    node.push_vehicle_state(vehicle(0, x=0.0))
    first = node.answer(arm(0))
    assert first.time_us == 0
    assert law.calls[-1][2] is None  # no vehicle state stamped before t=0: joints held
    for k in range(1, 6):
        # the autopilot's state of t_k may already be here (it is faster than the arm state): not used
        node.push_vehicle_state(vehicle(k * STEP, x=float(k)))
        torque = node.answer(arm(k * STEP))
        assert torque.time_us == k * STEP
        assert law.calls[-1][2].time_us == (k - 1) * STEP
        assert law.calls[-1][2].pose[0] == float(k - 1)
    assert len(law.calls) == 6
    assert node.counters["arm_states"] == 6
    assert node.counters["no_vehicle_state"] == 1


def test_holds_the_joints_without_vehicle_state():
    node, law = make_node()
    for k in range(3):
        node.answer(arm(k * STEP, q1=0.1))
    assert [c[2] for c in law.calls] == [None, None, None]
    assert node.counters["no_vehicle_state"] == 3
    # target stays at the hanging pose q = 0: the torque pulls back towards it
    assert law.calls[-1][3].q1 == 0.0 and law.calls[-1][3].q2 == 0.0


def test_vehicle_state_too_old_is_not_used():
    node, law = make_node(max_vehicle_state_age_us=50_000)
    node.push_vehicle_state(vehicle(0))
    node.answer(arm(STEP))
    assert law.calls[-1][2] is not None
    node.answer(arm(100_000))
    assert law.calls[-1][2] is None


def test_setpoint_applies_from_the_next_step_and_clamps_out_of_range():
    node, law = make_node(q1_min=-1.0, q1_max=1.0, q2_min=-0.5, q2_max=0.5)
    node.answer(arm(0))
    node.push_setpoint(ArmSetpoint(STEP, 2.0, -0.7, 0.3, 0.3))  # stamped t_1: used at t_2
    node.answer(arm(STEP))
    assert law.calls[-1][3].q1 == 0.0
    torque = node.answer(arm(2 * STEP))
    sp = law.calls[-1][3]
    assert (sp.q1, sp.q2) == (1.0, -0.5)
    assert (sp.dq1, sp.dq2) == (0.0, 0.0)  # clamped joints lose their feed-forward
    assert torque.tau1 == pytest.approx(1.0) and torque.tau2 == pytest.approx(-0.5)
    assert node.counters["clamped_targets"] == 2


def test_nan_target_keeps_that_joint():
    node, law = make_node()
    node.push_setpoint(ArmSetpoint(0, 0.3, 0.2))
    node.push_setpoint(ArmSetpoint(STEP, math.nan, 0.4))
    node.answer(arm(2 * STEP))
    sp = law.calls[-1][3]
    assert (sp.q1, sp.q2) == (0.3, 0.4)
    assert node.counters["nan_targets"] == 1
    assert node.counters["clamped_targets"] == 0


def test_waits_for_late_vehicle_state_while_autopilot_alive():
    node, law = make_node(input_timeout_s=10.0)
    node.set_autopilot_alive(True)
    node.push_vehicle_state(vehicle(0))
    node.answer(arm(0))
    node.answer(arm(STEP))  # uses t_0: here
    # the vehicle state of t_1 arrives only after the arm state of t_2: answer() must wait for it
    timer = threading.Timer(0.05, node.push_vehicle_state, args=(vehicle(STEP, x=1.0),))
    timer.start()
    try:
        node.answer(arm(2 * STEP))
    finally:
        timer.cancel()
    assert law.calls[-1][2].time_us == STEP
    assert law.calls[-1][2].pose[0] == 1.0
    assert node.counters["late_vehicle_state"] == 0


def test_late_vehicle_state_is_counted_once_then_not_waited_for():
    node, law = make_node(input_timeout_s=0.02)
    node.set_autopilot_alive(True)
    node.push_vehicle_state(vehicle(0))
    node.answer(arm(0))
    node.answer(arm(STEP))            # vehicle state of t_0 is here: no wait
    node.answer(arm(2 * STEP))        # t_1 missing: waits, counts one late, uses the newest (t_0)
    assert law.calls[-1][2].time_us == 0
    assert node.counters["late_vehicle_state"] == 1
    node.answer(arm(3 * STEP))        # stalled: no second wait until the autopilot publishes again
    assert node.counters["late_vehicle_state"] == 1
    node.push_vehicle_state(vehicle(3 * STEP))
    node.answer(arm(4 * STEP))
    assert law.calls[-1][2].time_us == 3 * STEP


def test_inputs_overtaken_by_newer_ones_take_their_place():
    """Should t_{k-1}'s inputs arrive after t_k's (two links), they still answer t_k: kept in time
    order, counted; one that arrives only after the answer shows as ``older_vehicle_state``."""
    node, law = make_node(input_timeout_s=10.0)
    node.set_autopilot_alive(True)
    for k in range(2):
        node.push_vehicle_state(vehicle(k * STEP, x=float(k)))
        node.push_setpoint(ArmSetpoint(k * STEP, 0.1 * k, 0.0))
        node.answer(arm(k * STEP))
    node.answer(arm(2 * STEP))  # uses t_1
    node.push_vehicle_state(vehicle(3 * STEP, x=3.0))  # t_3 overtook t_2
    node.push_setpoint(ArmSetpoint(3 * STEP, 0.3, 0.0))
    node.push_vehicle_state(vehicle(2 * STEP, x=2.0))
    node.push_setpoint(ArmSetpoint(2 * STEP, 0.2, 0.0))
    node.answer(arm(3 * STEP))
    t, _st, vs, sp = law.calls[-1]
    assert t == 3 * STEP and vs.time_us == 2 * STEP and vs.pose[0] == 2.0
    assert sp.q1 == pytest.approx(0.2)  # the target of t_2, not t_3's
    assert node.counters["reordered_inputs"] == 2 and node.counters["older_vehicle_state"] == 0
    node.answer(arm(4 * STEP))  # t_3's inputs, in their place
    assert law.calls[-1][2].time_us == 3 * STEP and law.calls[-1][3].q1 == pytest.approx(0.3)
    node.push_vehicle_state(vehicle(5 * STEP, x=5.0))  # t_4's never comes: older, counted, not waited for
    node.push_setpoint(ArmSetpoint(5 * STEP, 0.3, 0.0))
    node.answer(arm(5 * STEP))
    assert law.calls[-1][2].time_us == 3 * STEP and node.counters["older_vehicle_state"] == 1
    assert node.counters["late_vehicle_state"] == 0


def test_no_wait_when_autopilot_not_alive():
    node, law = make_node(input_timeout_s=10.0)  # a wait would hang this test into its timeout
    node.push_vehicle_state(vehicle(0))
    for k in range(4):
        node.answer(arm(k * STEP))
    assert node.counters["late_vehicle_state"] == 0
    assert len(law.calls) == 4


def test_setpoints_are_not_waited_for_only_the_vehicle_state():
    """The autopilot publishes a setpoint only on change, before that step's vehicle state: a run of
    per-step setpoints that stops must not make the node wait for one of t_{k-1} (it never comes)."""
    node, law = make_node(input_timeout_s=10.0)  # a wait would hang this test into its timeout
    node.set_autopilot_alive(True)
    for k in range(3):  # shaping: one setpoint per step
        node.push_setpoint(ArmSetpoint(k * STEP, 0.1 * k, 0.0))
        node.push_vehicle_state(vehicle(k * STEP))
        node.answer(arm(k * STEP))
    node.push_vehicle_state(vehicle(3 * STEP))  # unchanged from t_3 on: no setpoint
    node.answer(arm(3 * STEP))
    node.answer(arm(4 * STEP))
    assert law.calls[-1][3].q1 == pytest.approx(0.2)  # the last one published, t_2's
    assert node.counters["late_vehicle_state"] == 0


def test_the_vehicle_state_of_the_previous_step_is_waited_for_and_brings_its_setpoint():
    node, law = make_node(input_timeout_s=10.0)
    node.set_autopilot_alive(True)
    for k in range(2):
        node.push_vehicle_state(vehicle(k * STEP))
        node.answer(arm(k * STEP))

    def autopilot_step_2():  # setpoint first, then the vehicle state, as autopilot.arm_link does
        node.push_setpoint(ArmSetpoint(2 * STEP, 0.5, 0.0))
        node.push_vehicle_state(vehicle(2 * STEP, x=2.0))

    node.answer(arm(2 * STEP))
    timer = threading.Timer(0.05, autopilot_step_2)
    timer.start()
    try:
        node.answer(arm(3 * STEP))  # waits for the vehicle state of t_2
    finally:
        timer.cancel()
    assert law.calls[-1][2].time_us == 2 * STEP and law.calls[-1][3].q1 == 0.5
    assert node.counters["late_vehicle_state"] == 0 and node.counters["deferred"] == 0


def _published(node):
    """Record each torque ``node`` publishes with the name of the thread that published it."""
    out = []
    node._answerer.publish = lambda torque, acks: out.append((torque.time_us, threading.current_thread().name))
    return out


def _in_lockstep_before_step_2(node):
    """Arm states t_0 and t_1 answered at once (their inputs here), the vehicle state of t_1 not yet."""
    node.set_autopilot_alive(True)
    node.push_vehicle_state(vehicle(0))
    node._answerer.submit(arm(0))
    node._answerer.submit(arm(STEP))


def test_an_arm_state_early_for_its_inputs_is_answered_by_the_thread_that_brings_them():
    node, law = make_node(input_timeout_s=10.0)  # the worker is not even started: no thread wakes for it
    published = _published(node)
    _in_lockstep_before_step_2(node)
    node._answerer.submit(arm(2 * STEP))  # the vehicle state of t_1 is not here yet
    assert [t for t, _ in published] == [0, STEP] and node.counters["deferred"] == 1
    pusher = threading.Thread(target=node.push_vehicle_state, args=(vehicle(STEP, x=1.0),), name="vs-rx")
    pusher.start()
    pusher.join(5.0)
    assert published[-1] == (2 * STEP, "vs-rx")
    assert law.calls[-1][2].time_us == STEP and law.calls[-1][2].pose[0] == 1.0
    node._answerer.submit(arm(3 * STEP))  # the next one, its inputs late again, then the autopilot goes
    node.set_autopilot_alive(False)
    assert published[-1][0] == 3 * STEP and node.counters["late_vehicle_state"] == 0


def test_an_arm_state_whose_inputs_do_not_come_is_answered_by_the_worker_at_its_bound():
    node, law = make_node(input_timeout_s=0.05)
    published = _published(node)
    node._answerer.start()
    try:
        _in_lockstep_before_step_2(node)
        node._answerer.submit(arm(2 * STEP))
        deadline = time.monotonic() + 5.0
        while len(published) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        node._answerer.submit(arm(3 * STEP))  # stalled: not waited for again, answered at once
    finally:
        node._answerer.stop()
    assert published[2] == (2 * STEP, "arm-worker") and published[3] == (3 * STEP, threading.current_thread().name)
    assert law.calls[2][2].time_us == 0  # the newest there was
    assert node.counters["late_vehicle_state"] == 1 and node.counters["deferred"] == 1


def test_sim_time_going_back_resets_history():
    node, law = make_node()
    node.push_vehicle_state(vehicle(5 * STEP))
    node.answer(arm(6 * STEP))
    node.answer(arm(0))  # the plant restarted
    assert node.counters["time_reset"] == 1
    assert law.calls[-1][2] is None


def test_law_failure_gives_zero_torque_and_is_counted():
    class Broken:
        def update(self, *a):
            return math.nan, 0.0

    node = ArmNode(ArmConfig(), endpoints(0), Broken())
    torque = node.answer(arm(0))
    assert (torque.time_us, torque.tau1, torque.tau2) == (0, 0.0, 0.0)
    assert node.counters["law_errors"] == 1


def test_config_rejects_bad_values_and_names_the_file(tmp_path):
    with pytest.raises(ValueError):
        ArmConfig(q1_min=1.0, q1_max=0.0)
    with pytest.raises(ValueError):
        ArmConfig(controller="lqr")
    bad = tmp_path / "bad.toml"
    bad.write_text("[arm]\nq1_minn = 0.1\n")
    with pytest.raises(ConfigError, match="bad.toml"):
        load_config(bad, ArmConfig, "arm")
    good = tmp_path / "good.toml"
    good.write_text("[arm]\nq1_max = 1.0\ncontroller = \"pid\"\n")
    cfg = load_config(good, ArmConfig, "arm")
    assert (cfg.q1_max, cfg.controller) == (1.0, "pid")


# --- over Zenoh --------------------------------------------------------------------------------------------

@pytest.fixture
def router():
    ep = f"tcp/127.0.0.1:{free_port()}"
    session = open_router(ep)
    try:
        yield ep
    finally:
        session.close()


def _wait(predicate, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


@pytest.mark.timeout(60)
def test_zenoh_every_state_answered_once_and_garbage_counted(router):
    ep = endpoints(3, zenoh_router=router)  # sysid 4: keys uam/4/...
    law = RecordingLaw()
    torques: list[ArmTorque] = []
    got = threading.Event()
    n_states = 50

    def on_torque(sample):
        torques.append(ArmTorque.decode(sample.payload.to_bytes()))
        if len(torques) >= n_states:
            got.set()

    with open_session(router) as plant, ArmNode(ArmConfig(), ep, law) as node:
        sub = plant.declare_subscriber(ep.key_arm_torque, on_torque)
        pub_state = plant.declare_publisher(ep.key_arm_state)
        pub_vs = plant.declare_publisher(ep.key_vehicle_state)
        pub_sp = plant.declare_publisher(ep.key_arm_setpoint)
        assert _wait(lambda: pub_state.matching_status.matching and pub_vs.matching_status.matching
                     and pub_sp.matching_status.matching and node.torque_matched())
        # matched, but no arm state has reached the node yet: it does not say it is here
        assert not node.token_declared
        pub_state.put(arm(0).encode())
        assert _wait(lambda: node.token_declared)
        assert _wait(lambda: [str(r.ok.key_expr) for r in plant.liveliness().get(ep.key_alive("arm"), timeout=1.0)
                              if r.ok] == [ep.key_alive("arm")])
        # garbage on every input key: dropped and counted, the node keeps going
        pub_state.put(b"not a state")
        pub_vs.put(ArmTorque(0, 1.0, 2.0).encode())  # a valid payload of the wrong kind
        pub_sp.put(b"\x00" * 3)
        assert _wait(lambda: node.counters["garbled_arm_state"] == 1 and node.counters["garbled_vehicle_state"] == 1
                     and node.counters["garbled_setpoint"] == 1)
        pub_sp.put(ArmSetpoint(0, 5.0, 0.2).encode())  # out of range: clamped to pi/2
        # in a run it comes before the next arm state (lockstep): here, wait until it is in
        assert _wait(lambda: node.counters["setpoints"] == 1)
        for k in range(1, n_states):  # arm(0) was answered above
            pub_state.put(arm(k * STEP).encode())
        assert got.wait(20.0)
        sub.undeclare()
    assert [t.time_us for t in torques] == [k * STEP for k in range(n_states)]
    assert torques[-1].tau1 == pytest.approx(math.pi / 2) and torques[-1].tau2 == pytest.approx(0.2)
    assert node.counters["torques"] == n_states
    assert node.counters["clamped_targets"] == 1


@pytest.mark.timeout(60)
def test_zenoh_follows_autopilot_liveliness_and_declares_token_once_plant_listens_and_is_heard(router):
    ep = endpoints(0, zenoh_router=router)
    node = ArmNode(ArmConfig(), ep, RecordingLaw())
    with node, open_session(router) as autopilot:
        assert not node.autopilot_alive
        token = autopilot.liveliness().declare_token(ep.key_alive("autopilot"))
        assert _wait(lambda: node.autopilot_alive)
        # connected, but no plant subscribes to the torques yet: no liveliness token
        assert not node.token_declared
        assert not [r for r in autopilot.liveliness().get(ep.key_alive("arm"), timeout=2.0) if r.ok]
        plant_sub = autopilot.declare_subscriber(ep.key_arm_torque, lambda s: None)
        assert _wait(lambda: node.torque_matched())
        assert not node.token_declared  # a plant listens, but none of its arm states has come yet
        plant_pub = autopilot.declare_publisher(ep.key_arm_state)
        assert _wait(lambda: plant_pub.matching_status.matching)
        plant_pub.put(arm(0).encode())
        assert _wait(lambda: node.token_declared)
        assert _wait(lambda: [str(r.ok.key_expr) for r in autopilot.liveliness().get(ep.key_alive("arm"),
                                                                                     timeout=1.0)
                              if r.ok] == [ep.key_alive("arm")])
        plant_sub.undeclare()
        plant_pub.undeclare()
        node.push_vehicle_state(vehicle(0))
        token.undeclare()
        assert _wait(lambda: not node.autopilot_alive)
        before = node.counters["no_vehicle_state"]  # arm(0) above was answered without one
        assert node.answer(arm(STEP)) is not None
        assert node.counters["no_vehicle_state"] == before + 1  # its last state was dropped with it


def test_real_joint_law_after_warm_up_equals_a_fresh_one_and_holds_without_vehicle_state():
    from arm_controller.main import build_joint_law, warm_up

    warmed, fresh = build_joint_law("ismc"), build_joint_law("ismc")
    warm_up(warmed)
    outs = []
    for law in (warmed, fresh):
        node = ArmNode(ArmConfig(), endpoints(0), law)
        node.push_setpoint(ArmSetpoint(0, 0.5, 0.0))
        outs.append([node.answer(arm(k * STEP, q1=0.0)) for k in range(1, 20)])
    assert outs[0] == outs[1]  # warm-up leaves no state behind: runs stay deterministic
    # no vehicle state: the joint is pulled towards its target (positive torque on joint 1)
    assert all(t.tau1 > 0 for t in outs[0])


def test_no_wait_when_autopilot_lags_more_than_a_step():
    # free run before lockstep: the plant does not wait for the autopilot, whose newest state is
    # several steps old; waiting then would only slow the arm controller down
    node, law = make_node(input_timeout_s=10.0)  # a wait would hang this test into its timeout
    node.set_autopilot_alive(True)
    for k in range(3):
        node.answer(arm(k * STEP))
    for k in range(3, 10):
        node.push_vehicle_state(vehicle((k - 3) * STEP))  # three steps behind
        node.answer(arm(k * STEP))
        assert law.calls[-1][2].time_us == (k - 3) * STEP
    assert node.counters["late_vehicle_state"] == 0

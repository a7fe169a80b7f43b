"""The arm controller's t_{k-1} input rule (``arm_controller.inputs.InputPolicy``) on its own: no
threads, no waiting, no Zenoh; the caller decides what to do when it says an answer must wait."""

import math

from arm_controller.config import ArmConfig
from arm_controller.inputs import InputPolicy
from arm_controller.node import COUNTERS
from uam_sitl.contracts.codec import ArmSetpoint, ArmState, VehicleState

STEP = 10_000


def _policy(**cfg) -> InputPolicy:
    return InputPolicy(ArmConfig(**cfg), {name: 0 for name in COUNTERS})


def _arm(t_us: int) -> ArmState:
    return ArmState(t_us, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _vs(t_us: int, x: float = 0.0) -> VehicleState:
    return VehicleState(t_us, (x, 0.0, 1.0, 0.0, 0.0, 0.0), (0.0,) * 6)


def _answer(p: InputPolicy, t_us: int):
    """One answer as the worker makes it, minus the waiting: (may wait, vs_needed, selected)."""
    may_wait = p.begin(_arm(t_us))
    needed = may_wait and p.autopilot_alive and p.vs_needed()
    return may_wait, needed, p.select(_arm(t_us))


def test_the_arm_state_of_t_k_is_answered_with_the_vehicle_state_of_t_k_minus_1():
    p = _policy()
    p.set_autopilot_alive(True)
    for k in range(4):
        p.push_vehicle_state(_vs(k * STEP, x=float(k)))
        _, needed, sel = _answer(p, (k + 1) * STEP)
        assert not needed and sel.vehicle_state.time_us == k * STEP
    assert p.prev_time == 4 * STEP and p.prev2_time == 3 * STEP


def test_in_lockstep_the_missing_vehicle_state_of_t_k_minus_1_is_waited_for():
    p = _policy()
    p.set_autopilot_alive(True)
    p.push_vehicle_state(_vs(0))
    _answer(p, 0)
    _answer(p, STEP)  # uses t_0
    assert not p.ready_now(_arm(2 * STEP))  # the newest is t_0 = t_{k-2}: t_1's is in flight
    may_wait, needed, _ = _answer(p, 2 * STEP)
    assert may_wait and needed


def test_a_timed_out_wait_is_counted_and_not_repeated_until_new_input():
    p = _policy()
    p.set_autopilot_alive(True)
    p.push_vehicle_state(_vs(0))
    _answer(p, 0)
    _answer(p, STEP)
    p.begin(_arm(2 * STEP))
    assert p.vs_needed()
    p.input_timed_out()
    assert p.counters["late_vehicle_state"] == 1 and not p.vs_needed()
    p.select(_arm(2 * STEP))
    assert p.ready_now(_arm(3 * STEP))  # stalled: no second wait
    p.push_vehicle_state(_vs(2 * STEP))  # the autopilot publishes again
    _answer(p, 3 * STEP)
    assert not p.vs_stalled


def test_no_wait_in_free_run_without_autopilot_or_for_the_first_state():
    p = _policy()
    assert p.ready_now(_arm(0))  # nothing answered yet
    for k in range(3):
        _answer(p, k * STEP)
    p.push_vehicle_state(_vs(0))  # several steps behind: the plant does not wait for the autopilot
    assert p.ready_now(_arm(3 * STEP))
    p.set_autopilot_alive(True)
    assert p.ready_now(_arm(3 * STEP)) and not p.vs_needed()


def test_setpoints_stamped_before_t_k_set_the_targets_and_bad_ones_are_counted():
    p = _policy()
    p.push_setpoint(ArmSetpoint(0, 0.3, 0.2))
    p.push_setpoint(ArmSetpoint(STEP, math.nan, 5.0))
    p.push_setpoint(ArmSetpoint(2 * STEP, 0.1, 0.1))  # stamped t_k: for the next one
    sel = p.select(_arm(2 * STEP))
    assert sel.setpoint.q1 == 0.3 and sel.setpoint.q2 == math.pi / 2 and sel.setpoint.time_us == 2 * STEP
    assert p.counters["nan_targets"] == 1 and p.counters["clamped_targets"] == 1
    assert len(p.setpoints) == 1


def test_too_old_vehicle_state_is_not_used_and_autopilot_loss_drops_it():
    p = _policy(max_vehicle_state_age_us=50_000)
    p.push_vehicle_state(_vs(0))
    assert p.select(_arm(STEP)).vehicle_state is not None
    assert p.select(_arm(100_000)).vehicle_state is None
    p.push_vehicle_state(_vs(100_000))
    p.set_autopilot_alive(True)
    assert p.set_autopilot_alive(False) is True  # changed
    assert p.select(_arm(110_000)).vehicle_state is None
    assert p.counters["no_vehicle_state"] == 2


def test_sim_time_going_back_clears_the_history_and_duplicates_are_counted():
    p = _policy()
    p.push_vehicle_state(_vs(5 * STEP))
    _answer(p, 6 * STEP)
    _answer(p, 6 * STEP)
    assert p.counters["duplicate_arm_state"] == 1
    assert not p.begin(_arm(0))
    assert p.counters["time_reset"] == 1 and not p.vehicle_states and p.prev_time is None

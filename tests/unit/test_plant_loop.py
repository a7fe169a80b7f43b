"""The plant's step loop (uam_sitl.plant.loop), the fully actuated plant and the in-process
backend's seams (uam_sitl.paper.inprocess)."""

from __future__ import annotations

import dataclasses
import math
import threading

import numpy as np
import pytest

from arm_controller.inputs import InputPolicy
from uam_sitl.contracts import codec
from uam_sitl.model.dynamics import RobotModel
from uam_sitl.paper import inprocess
from uam_sitl.plant import loop
from uam_sitl.plant.disturbance import generalised_disturbance
from uam_sitl.plant.plant import FullyActuatedConfig, FullyActuatedPlant
from uam_sitl.plant.state import PlantState

pytestmark = pytest.mark.timeout(120)


def _state(t_us, z=0.0):
    q = np.zeros(8)
    q[2] = z
    return PlantState(t_us, q, np.zeros(8), np.zeros(8), np.zeros(4), np.zeros(4), np.zeros(2), np.zeros(8), False)


class CountingPlant:
    """Steps 10 ms per call and logs every call; raises FloatingPointError on the steps in ``fail``,
    sinks 1 m per step when ``sink``."""

    def __init__(self, fail=(), sink=False):
        self.state = _state(0)
        self.log = []
        self.fail = set(fail)
        self.sink = sink

    def step(self, *commands):
        self.log.append(("step", self.state.time_us, commands))
        if self.state.time_us in self.fail:
            self.fail.discard(self.state.time_us)
            raise FloatingPointError("test")
        self.state = _state(self.state.time_us + 10_000, self.state.q[2] - (1.0 if self.sink else 0.0))
        return self.state

    def reset(self):
        self.log.append(("reset",))
        self.state = _state(0)
        return self.state


class ScriptedBackend(loop.Backend):
    def __init__(self, plant, stop_at=None, take_failures=False, stop_flag=None, set_at=None):
        self.plant = plant
        self.stop_at = stop_at
        self.take_failures = take_failures
        self.stop_flag, self.set_at = stop_flag, set_at
        self.failures = 0

    def exchange(self, state):
        self.plant.log.append(("exchange", state.time_us))
        if state.time_us == self.stop_at:
            return None
        return (state.time_us, "cmd")

    def stepped(self, state):
        self.plant.log.append(("stepped", state.time_us))
        if self.set_at is not None and state.time_us == self.set_at:
            self.stop_flag.set()

    def plant_failed(self, exc):
        self.failures += 1
        return self.take_failures


def test_loop_hands_over_the_state_steps_with_its_commands_then_reports():
    plant = CountingPlant()
    end = loop.run(plant, ScriptedBackend(plant), steps=3)
    assert (end.reason, end.steps, end.state.time_us, end.diverged) == (loop.END_STEPS, 3, 30_000, False)
    assert plant.log == [("exchange", 0), ("step", 0, (0, "cmd")), ("stepped", 10_000),
                         ("exchange", 10_000), ("step", 10_000, (10_000, "cmd")), ("stepped", 20_000),
                         ("exchange", 20_000), ("step", 20_000, (20_000, "cmd")), ("stepped", 30_000)]


def test_loop_stops_on_the_flag_or_when_the_backend_returns_none():
    plant = CountingPlant()
    end = loop.run(plant, ScriptedBackend(plant, stop_at=20_000))
    assert (end.reason, end.steps, end.state.time_us) == (loop.END_STOPPED, 2, 20_000)
    assert plant.log[-1] == ("exchange", 20_000)  # not stepped
    plant = CountingPlant()
    flag = threading.Event()
    end = loop.run(plant, ScriptedBackend(plant, stop_flag=flag, set_at=30_000), stop=flag)
    assert (end.reason, end.steps) == (loop.END_STOPPED, 3)
    assert plant.log[-1] == ("stepped", 30_000)
    flag = threading.Event()
    flag.set()
    assert loop.run(CountingPlant(), ScriptedBackend(CountingPlant()), stop=flag).steps == 0


def test_a_failed_plant_is_reset_when_the_backend_takes_it_else_the_run_diverged():
    plant = CountingPlant(fail={20_000})
    backend = ScriptedBackend(plant, take_failures=True)
    end = loop.run(plant, backend, steps=4)
    assert backend.failures == 1 and end.reason == loop.END_STEPS
    assert ("reset",) in plant.log and end.state.time_us == 10_000  # reset to t = 0 in step 3, then one more
    plant = CountingPlant(fail={20_000})
    end = loop.run(plant, ScriptedBackend(plant), steps=10)
    assert (end.reason, end.steps, end.state.time_us, end.diverged) == (loop.END_DIVERGED, 2, 20_000, True)
    assert ("reset",) not in plant.log


def test_the_divergence_predicate_ends_the_run_after_the_step():
    plant = CountingPlant(sink=True)
    end = loop.run(plant, ScriptedBackend(plant), steps=100, diverged=lambda s: s.q[2] < -2.5)
    assert (end.reason, end.steps, end.state.q[2]) == (loop.END_DIVERGED, 3, -3.0)


# --- the in-process backend's pieces: the processes' objects ------------------------------------------------

def _vs(t):
    return codec.VehicleState(t, (0.0,) * 6, (0.0,) * 6)


class RecordingLaw:
    def __init__(self):
        self.calls = []

    def update(self, t_us, arm_state, vehicle_state, setpoint):
        self.calls.append((t_us, arm_state.time_us, None if vehicle_state is None else vehicle_state.time_us,
                           setpoint.q1))
        return 0.0, 0.0


ARM_SIDES = [inprocess.ArmSide, inprocess.LockstepArmSide]


@pytest.mark.parametrize("arm_side", ARM_SIDES)
def test_arm_side_answers_t_k_with_the_inputs_of_t_k_minus_1(arm_side):
    law = RecordingLaw()
    arm = arm_side(law, inprocess.ArmConfig())
    for k in range(3):
        t = k * 10_000
        arm.answer(codec.ArmState(t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        arm.push(_vs(t), codec.ArmSetpoint(t, 0.1 * (k + 1), 0.0))
    # first step: no vehicle state, the initial target; then the vehicle state and setpoint of t_{k-1}
    assert law.calls == [(0, 0, None, 0.0), (10_000, 10_000, 0, 0.1), (20_000, 20_000, 10_000, 0.2)]
    arm.push(_vs(30_000), codec.ArmSetpoint(30_000, 9.0, 0.0))  # beyond the joint range: clamped
    arm.answer(codec.ArmState(40_000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert law.calls[-1][3] == pytest.approx(inprocess.ArmConfig().q1_max)


@pytest.mark.parametrize("arm_side", ARM_SIDES)
def test_arm_side_answers_as_the_arm_controller_process_does(arm_side):
    """The same inputs in the same order: ArmSide's law calls are the arm controller's (its
    ``Answerer`` with its ``InputPolicy`` and ``LawInForce``), clamped, NaN and too old inputs
    included; LockstepArmSide's too."""
    from arm_controller.law import LawInForce
    from arm_controller.node import COUNTERS
    from arm_controller.worker import Answerer

    cfg = inprocess.ArmConfig(max_vehicle_state_age_us=25_000)
    ours, theirs = RecordingLaw(), RecordingLaw()
    arm = arm_side(ours, cfg)
    counters = {name: 0 for name in COUNTERS}
    policy = InputPolicy(cfg, counters)
    policy.set_autopilot_alive(True)
    node = Answerer(policy, LawInForce(theirs, None), lambda torque, acks: None, counters)
    pushes = {0: 0.1, 10_000: 9.0, 20_000: 0.3, 60_000: -0.2, 70_000: math.nan}  # 9 rad: clamped; NaN: kept
    # (nothing pushed for 30..50 ms: the vehicle state goes too old)
    for k in range(9):
        t = k * 10_000
        st = codec.ArmState(t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        arm.answer(st)
        node.answer(st)
        if t in pushes:
            sp = codec.ArmSetpoint(t, pushes[t], 0.0)
            arm.push(_vs(t), sp)
            policy.push_setpoint(sp)
            policy.push_vehicle_state(_vs(t))
    assert ours.calls == theirs.calls
    assert any(vs is None for _t, _a, vs, _q in ours.calls[4:7])  # the vehicle state went too old: held
    for name in ("clamped_targets", "nan_targets", "no_vehicle_state", "arm_states", "setpoints",
                 "vehicle_states"):
        assert arm.counters[name] == counters[name] > 0
    own = ("torques", "acks", "late_vehicle_state")  # the process's: it publishes, and waits for inputs
    assert {k: v for k, v in arm.counters.items() if v} == {k: v for k, v in counters.items() if v and k not in own}


def test_lockstep_arm_side_refuses_inputs_out_of_lockstep():
    arm = inprocess.LockstepArmSide(RecordingLaw(), inprocess.ArmConfig())
    st = lambda t: codec.ArmState(t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # noqa: E731
    with pytest.raises(ValueError, match="out of lockstep"):
        arm.push(_vs(0), None)  # before any arm state
    arm.answer(st(10_000))
    with pytest.raises(ValueError, match="out of lockstep"):
        arm.push(_vs(20_000), None)  # the step is not known yet: at most the arm state's stamp
    arm.push(_vs(10_000), None)
    with pytest.raises(ValueError, match="out of lockstep"):
        arm.push(_vs(10_000), None)  # not after the newest
    arm.answer(st(20_000))
    with pytest.raises(ValueError, match="out of lockstep"):
        arm.push(_vs(40_000), None)  # beyond the next step
    with pytest.raises(ValueError, match="out of lockstep"):
        arm.push(_vs(30_000), codec.ArmSetpoint(40_000, 0.0, 0.0))
    arm.push(_vs(30_000), None)  # the next step's: allowed, but it cannot answer that step
    with pytest.raises(ValueError, match="not before"):
        arm.answer(st(30_000))
    with pytest.raises(ValueError, match="not after"):
        arm.answer(st(20_000))


@pytest.mark.parametrize("controller,case", [("ismc", 2), ("pid", 1)])
def test_lockstep_arm_side_flies_as_the_input_policy_does(controller, case):
    """A whole flight with the arm controller's ``InputPolicy`` (ArmSide) and with LockstepArmSide
    (the default of run_quad): the same series, bit for bit, and the same counters of the rule."""
    spec = dataclasses.replace(inprocess.quad_spec(controller, case), duration_us=20_000_000)
    plant = inprocess.make_plant(spec)
    control, law = inprocess.make_controllers(spec)
    arm = inprocess.ArmSide(law, spec.arm, (plant.state.q[6], plant.state.q[7]))
    backend = inprocess.QuadBackend(spec, plant.state,
                                    autopilot=inprocess.ScenarioAutopilot(spec, control, plant.state), arm=arm)
    loop.run(plant, backend, steps=spec.duration_us // spec.step_us, diverged=inprocess._diverged)
    ref = inprocess.QuadBackend(spec, inprocess.make_plant(spec).state)
    assert isinstance(ref.arm, inprocess.LockstepArmSide)
    ref_plant = inprocess.make_plant(spec)
    loop.run(ref_plant, ref, steps=spec.duration_us // spec.step_us, diverged=inprocess._diverged)
    for name in ("q", "motor", "torque", "shaped", "att_target"):
        np.testing.assert_array_equal(getattr(backend.rec, name), getattr(ref.rec, name))
    assert arm.counters["setpoints"] > 10 and arm.counters["no_vehicle_state"] == 1
    assert {k: v for k, v in arm.counters.items() if v} == {k: v for k, v in ref.arm.counters.items() if v}


class RecordingAutopilot:
    def __init__(self, inner):
        self.inner = inner
        self.arm_times = []

    def step(self, t_us, estimate, arm_state):
        self.arm_times.append((t_us, arm_state.time_us))
        return self.inner.step(t_us, estimate, arm_state)


def test_quad_backend_gives_the_flight_controller_the_joints_of_t_k_minus_1():
    spec = dataclasses.replace(inprocess.quad_spec("ismc", 1), duration_us=50_000)
    plant = inprocess.make_plant(spec)
    control, law = inprocess.make_controllers(spec)
    ap = RecordingAutopilot(inprocess.ScenarioAutopilot(spec, control, plant.state))
    backend = inprocess.QuadBackend(spec, plant.state, autopilot=ap, arm=inprocess.ArmSide(law, spec.arm))
    end = loop.run(plant, backend, steps=5)
    assert end.steps == 5 and backend.rec.n == 5
    assert ap.arm_times == [(0, 0), (10_000, 0), (20_000, 10_000), (30_000, 20_000), (40_000, 30_000)]
    # the processes' objects did the work: the autopilot's intake and the arm controller's rule
    assert ap.inner.intake.counters["steps"] == 5 and ap.inner.control.counters["controller_nonfinite"] == 0
    assert backend.arm.counters["arm_states"] == 5 and backend.arm.counters["vehicle_states"] == 5
    # the pieces passed in are what run_quad uses by default: the same flight
    ref = inprocess.run_quad(spec)
    np.testing.assert_array_equal(backend.rec.q[:5], ref.q)
    np.testing.assert_array_equal(backend.rec.motor[:5], ref.motor)


# --- the fully actuated plant ------------------------------------------------------------------------------

def _rk4_generalised(model, q, dq, u, h):
    """Textbook RK4 of D q'' + C + G = u over h with u held: the reference of the plant's kernel."""
    a1 = model.forward_dynamics(q, dq, u)
    q2, v2 = q + 0.5 * h * dq, dq + 0.5 * h * a1
    a2 = model.forward_dynamics(q2, v2, u)
    q3, v3 = q + 0.5 * h * v2, dq + 0.5 * h * a2
    a3 = model.forward_dynamics(q3, v3, u)
    q4, v4 = q + h * v3, dq + h * a3
    a4 = model.forward_dynamics(q4, v4, u)
    return q + h / 6.0 * (dq + 2 * v2 + 2 * v3 + v4), dq + h / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)


@pytest.mark.parametrize("model", ["paper", "full"])
def test_fully_actuated_plant_is_rk4_of_the_generalised_force(model):
    """The quad's kernel with no rotors and no ground: exactly RK4 of the model under u (+ the
    disturbance from t = 0), through z < 0 (no contact)."""
    cfg = FullyActuatedConfig(model=model, params="paper", disturbance="paper")
    plant = FullyActuatedPlant(cfg)
    rm = RobotModel(model, "paper")
    q, dq = np.zeros(8), np.zeros(8)
    rng = np.random.default_rng(3)
    for k in range(300):
        u = rm.gravity(q) * 0.9 + rng.normal(0.0, 0.05, 8)  # gravity not quite held: it sinks below z = 0
        d = generalised_disturbance("paper", k * 1e-3, q)
        q, dq = _rk4_generalised(rm, q, dq, u + d, 1e-3)
        s = plant.step(u)
        np.testing.assert_allclose(s.q, q, rtol=0, atol=1e-12)
        np.testing.assert_allclose(s.dq, dq, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(s.joint_torque, u[6:8])
        np.testing.assert_allclose(s.disturbance, d, rtol=1e-12, atol=0)
    assert s.time_us == 300_000 and s.q[2] < -0.01 and not s.on_ground
    assert plant.counters["steps"] == 300
    np.testing.assert_allclose(s.ddq, rm.forward_dynamics(s.q, s.dq, u + d), atol=1e-9)  # at the new state


def test_fully_actuated_plant_raises_on_a_non_finite_state_and_checks_its_input():
    plant = FullyActuatedPlant()
    with pytest.raises(ValueError, match="8 numbers"):
        plant.step(np.zeros(6))
    with pytest.raises(FloatingPointError, match="non-finite"):
        plant.step(np.full(8, np.nan))
    assert plant.state.time_us == 0 and np.all(np.isfinite(plant.state.q))
    with pytest.raises(ValueError, match="step_us"):
        FullyActuatedConfig(step_us=0)


def test_ideal_run_stops_as_diverged_when_its_plant_fails():
    class NanController:
        def update(self, *_args):
            return np.full(8, np.nan)

    spec = dataclasses.replace(inprocess.ideal_spec("ismc", 1), duration_us=10_000)
    plant = inprocess.make_plant(spec)
    backend = inprocess.IdealBackend(spec)
    backend.ctrl = NanController()
    end = loop.run(plant, backend, steps=10, diverged=inprocess._diverged)
    assert end.diverged and end.steps == 0 and backend.rec.n == 1


def test_arm_state_of_is_the_sensors_arm_state():
    """The in-process loop's arm state is ``sensors.arm_state_from_state``'s, bounded values included."""
    from uam_sitl.plant.sensors import arm_state_from_state

    rng = np.random.default_rng(7)
    specials = [math.nan, math.inf, -math.inf, 2.0e4, -3.0e6, 1.0e3, -0.0]
    for k in range(400):
        q, dq, tau = rng.normal(0.0, 1.0, 8), rng.normal(0.0, 1.0, 8), rng.normal(0.0, 0.1, 2)
        if k % 2:  # some values out of their limits (one or many), elsewhere in the state too
            for _ in range(1 + k % 5):
                arr = (q, dq, tau)[rng.integers(3)]
                arr[rng.integers(len(arr))] = specials[rng.integers(len(specials))]
        st = PlantState(10_000 * k, q, dq, rng.normal(0.0, 1.0, 8), np.zeros(4), np.zeros(4), tau, np.zeros(8),
                        False)
        ours, theirs = inprocess.arm_state_of(st), arm_state_from_state(st)
        assert ours == theirs  # bounded: never NaN
        assert [math.copysign(1.0, v) for v in ours[1:7]] == [math.copysign(1.0, v) for v in theirs[1:7]]


def _same_autopilot_step(a, b):
    for name in ("motor_commands", "attitude_target", "raw"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.vehicle_state == b.vehicle_state and a.arm_setpoint == b.arm_setpoint
    np.testing.assert_array_equal(a.reference.pos, b.reference.pos)


def test_inline_autopilot_steps_as_the_autopilots_intake_and_control_step():
    """Step by step on the same inputs, bad ones included (non-finite estimates and arm states, no
    arm state, a controller whose output goes non-finite): InlineAutopilot's outputs and counters
    are ScenarioAutopilot's (the autopilot's StateIntake and ControlStep)."""
    from uam_sitl.control.estimator import Estimate

    spec = inprocess.quad_spec("ismc", 1)
    initial = inprocess.make_plant(spec).state
    (c1, _), (c2, _) = inprocess.make_controllers(spec), inprocess.make_controllers(spec)
    theirs, ours = inprocess.ScenarioAutopilot(spec, c1, initial), inprocess.InlineAutopilot(spec, c2, initial)
    rng = np.random.default_rng(11)
    for k in range(120):
        t = k * 1_000
        pose = np.array([0.0, 0.0, 0.001 * k, 0.0, 0.0, 0.0]) + rng.normal(0.0, 0.01, 6)
        rates = rng.normal(0.0, 0.1, 6)
        if k in (20, 21, 45):
            pose[k % 6] = (math.nan, math.inf)[k % 2]
        est = None if k == 2 else Estimate(t, pose, rates)
        arm = None if k == 0 else codec.ArmState(t - 1_000, 0.01 * k, -0.01 * k, 0.1, 0.0, 0.0, 0.0)
        if k in (30, 70):
            arm = arm._replace(dq1=math.nan)
        if k in (60, 90):  # a non-finite state inside the position law: non-finite commands
            for c in (c1, c2):
                c.controller.pos_law.integral[k % 3] = math.nan
        _same_autopilot_step(ours.step(t, est, arm), theirs.step(t, est, arm))
    assert ours.counters == theirs.intake.counters
    assert ours.counters["bad_estimates"] == 4 and ours.counters["bad_arm_states"] == 2
    assert c2.counters == c1.counters and c1.counters["controller_nonfinite"] == 2


def test_inline_autopilot_makes_the_exact_estimate_in_its_tick_as_the_loop_does():
    """``step_state`` on plant states (non-finite ones included) is ``step`` on their exact
    estimate (``estimate_source(None)``): the same outputs, counters and controller state."""
    spec = inprocess.quad_spec("pid", 1)
    initial = inprocess.make_plant(spec).state
    (c1, _), (c2, _) = inprocess.make_controllers(spec), inprocess.make_controllers(spec)
    theirs, ours = inprocess.ScenarioAutopilot(spec, c1, initial), inprocess.InlineAutopilot(spec, c2, initial)
    exact = inprocess.estimate_source(None)
    rng = np.random.default_rng(12)
    for k in range(100):
        q = np.concatenate([[0.0, 0.0, 0.002 * k], rng.normal(0.0, 0.05, 5)])
        dq = rng.normal(0.0, 0.1, 8)
        if k in (10, 11, 50):
            (q, dq)[k % 2][3 + k % 3] = math.nan
        st = initial._replace(time_us=k * 10_000, q=q, dq=dq)
        arm = codec.ArmState(st.time_us, q[6], q[7], dq[6], dq[7], 0.0, 0.0)
        _same_autopilot_step(ours.step_state(st.time_us, st, arm), theirs.step(st.time_us, exact(st), arm))
        np.testing.assert_array_equal(c2.controller.pos_law.integral, c1.controller.pos_law.integral)
    assert ours.counters == theirs.intake.counters and ours.counters["bad_estimates"] == 3


@pytest.mark.parametrize("controller,case,noise_seed", [("ismc", 2, None), ("smc", 3, 5)])
def test_inline_autopilot_flies_as_the_scenario_autopilot(controller, case, noise_seed):
    """A flight with ScenarioAutopilot (the autopilot's StateIntake and ControlStep) and one with
    InlineAutopilot (the default of run_quad): the same series, bit for bit, and the same counters."""
    spec = dataclasses.replace(inprocess.quad_spec(controller, case), duration_us=20_000_000, noise_seed=noise_seed)
    plant = inprocess.make_plant(spec)
    control, _law = inprocess.make_controllers(spec)
    ap = inprocess.ScenarioAutopilot(spec, control, plant.state)
    backend = inprocess.QuadBackend(spec, plant.state, autopilot=ap)
    loop.run(plant, backend, steps=spec.duration_us // spec.step_us, diverged=inprocess._diverged)
    ref = inprocess.QuadBackend(spec, inprocess.make_plant(spec).state)
    assert isinstance(ref.autopilot, inprocess.InlineAutopilot)
    loop.run(inprocess.make_plant(spec), ref, steps=spec.duration_us // spec.step_us, diverged=inprocess._diverged)
    for name in ("q", "motor", "torque", "shaped", "raw", "att_target"):
        np.testing.assert_array_equal(getattr(backend.rec, name), getattr(ref.rec, name))
    assert ref.autopilot.counters == ap.intake.counters and ap.intake.counters["steps"] == 2000

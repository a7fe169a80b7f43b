"""The reference loop: plant + flight controller + joint controller in one process, no sockets.

This is ``uam_sitl.plant.loop`` (the step loop the SITL plant process runs too) with a backend that
calls the controllers directly instead of going through TCP and Zenoh (docs/ARCHITECTURE.md, "Time
step and ordering"). For step k at sim time t_k (integer microseconds), :class:`QuadBackend`:

1. passes the plant's state at t_k through ``uam_sitl.plant.sensors.odometry_from_state`` (float32
   ODOMETRY) and ``uam_sitl.control.estimator.estimate_from_odometry``, exactly as the autopilot sees
   it, and the arm state ``sensors.arm_state_from_state`` gives (:func:`arm_state_of`: the plant's
   ``uam/S/arm/state``);
2. :class:`ScenarioAutopilot`: the scenario driver, which stands in for the autopilot's mission and
   commander (it stays here: the autopilot has no scenario). The scenario's raw targets
   (``uam_sitl.scenario.sequence.paper_targets``, times from the start of the sequence = the arming
   tick) switch at their exact times; vehicle targets enter the setpoint path in NED like a mission
   item, joint targets pass through the DO_SET_ACTUATOR normalisation (float32 over the joint range).
   Then the autopilot's own control step runs as ``autopilot.vehicle.Vehicle.step`` runs it
   (``autopilot.control_step.StateIntake`` and ``ControlStep``) on the estimate of t_k and the arm
   state of t_{k-1} (``uam_sitl.contracts.lockstep.flight_control_arm_state``; on the first step,
   at rest, the one of t_k), giving the motor commands, the vehicle state (with the expected
   acceleration) and the arm setpoint of t_k. By default :class:`InlineAutopilot` does it: the same
   step with ``StateIntake`` and ``ControlStep`` written out around one compiled call (with the
   exact estimate, the estimate made in that call too);
3. :class:`ArmSide`: the arm controller's own input rule (``arm_controller.inputs.InputPolicy``)
   picks the vehicle state and applies the arm setpoints of t_{k-1} (on the first step there is no
   vehicle state: the joints are held), and its joint law (``uam_sitl.control.joint.JointController``,
   built as ``arm_controller.law.build_joint_law`` builds it) answers the arm state of t_k (by
   default :class:`LockstepArmSide`: the same rule on what the loop hands over, without
   ``InputPolicy``'s buffers); the
   step's vehicle state, and its setpoint when the autopilot's ``ArmLink`` would publish it
   (``autopilot.arm_link.setpoint_due``: changed, or a second old), are handed to it afterwards,
   for the next step;
4. the loop steps the plant to t_{k+1} with those commands held (zero-order hold).

The sequence starts on the arming tick with the vehicle on the ground at rest (the plant's initial
state). ``run_quad`` is that loop on the underactuated quad; ``run_ideal`` is the paper's fully
actuated numerical experiment (``uam_sitl.plant.plant.FullyActuatedPlant``, :class:`IdealBackend`:
the law on all eight coordinates, generalised forces applied directly, raw steps, a 1 kHz control
rate standing for the paper's variable-step ode45).

Recorded series are in the frame the ground station sees (NED metres, NED yaw, joint radians), so
``uam_sitl.scenario.indices`` gives the same numbers from either source.
"""

from __future__ import annotations

import _thread
import collections
import dataclasses
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from arm_controller.config import ArmConfig
from arm_controller.inputs import InputPolicy
from arm_controller.targets import JointTargets, apply_setpoint
from autopilot.arm_link import setpoint_due
from autopilot import control_step
from autopilot.control_step import ControlStep, StateIntake
from uam_sitl.control import kernels
from uam_sitl.control.cascade import FlightController, FullyActuatedController
from uam_sitl.control.config import ControlConfig
from uam_sitl.control.joint import JointController
from uam_sitl.control.reference import SetpointPath, denormalise_joint, normalise_joint
from uam_sitl.control.estimator import Estimate, estimate_from_odometry, exact_estimate_kernel

from uam_sitl.contracts import codec, frames, lockstep
from uam_sitl.scenario import cases, sequence as scenario
from uam_sitl.model.dynamics import RobotModel
from uam_sitl.paper.compiled_loop import CompiledSteps, runaway
from uam_sitl.plant import loop as plant_loop
from uam_sitl.plant.plant import PlantConfig
from uam_sitl.plant.sensors import (ANGLE_LIMIT_RAD, RATE_LIMIT, TORQUE_LIMIT_NM, SensorNoise, noisy_odometry,
                                    odometry_from_state)

CHANNEL_NAMES = tuple(name for name, _attr, _kind in scenario.CHANNELS)  # x, y, z, yaw, q1, q2


@dataclass(frozen=True)
class RunSpec:
    """One in-process run.

    plant: "quad" (underactuated, ``uam_sitl.plant.plant.Plant``) | "ideal" (fully actuated).
    model, params: the *plant's* model ("paper" | "full") and preset ("paper" | "physical").
    control: the controllers' configuration (their own internal model, gains, shaping).
    case: 1 (no disturbance) | 2 (the ``paper`` disturbance, from lift-off / from t = 0 for ideal) |
        3 (persistent: ``uam_sitl.scenario.cases``; quad only).
    step_us: plant / control step (us). duration_us: length of the sequence (us).
    arm: the joint range of the DO_SET_ACTUATOR normalisation and the arm controller's clamping.
    plant_config: quad only: the plant is exactly this ``PlantConfig`` (its ``step_us`` must be the
        spec's; ``model``, ``params`` and ``case`` then do not build it); None: built from them.
    noise_seed: quad only: seeded white noise (``sensors.noisy_odometry``) on the odometry the
        autopilot receives; None: exact.
    """

    plant: str = "quad"
    model: str = "full"
    params: str = "physical"
    control: ControlConfig = field(default_factory=ControlConfig)
    case: int = 1
    step_us: int = 10_000
    duration_us: int = scenario.DURATION_US
    arm: ArmConfig = field(default_factory=ArmConfig)
    plant_config: PlantConfig | None = None
    noise_seed: int | None = None

    def __post_init__(self):
        if self.plant not in ("quad", "ideal"):
            raise ValueError(f"plant must be 'quad' or 'ideal', got {self.plant!r}")
        if self.case not in cases.CASES:
            raise ValueError(f"case must be one of {', '.join(map(str, cases.CASES))}, got {self.case!r}")
        if self.step_us <= 0 or self.duration_us <= 0:
            raise ValueError("step_us and duration_us must be positive")
        if self.plant == "ideal" and (self.case == 3 or self.plant_config is not None or self.noise_seed is not None):
            raise ValueError("the ideal experiment takes cases 1 and 2 only, no plant_config and no noise_seed")
        if self.plant_config is not None and self.plant_config.step_us != self.step_us:
            raise ValueError(f"plant_config.step_us {self.plant_config.step_us} differs from step_us {self.step_us}")

    def quad_plant_config(self) -> PlantConfig:
        """The quad's plant: ``plant_config``, or the model, preset and case's plant options."""
        if self.plant_config is not None:
            return self.plant_config
        return PlantConfig(model=self.model, params=self.params, step_us=self.step_us,
                           **cases.plant_options(self.case))


@dataclass
class RunResult:
    """Sampled series of one run (one row per step, time at the start of the step).

    t_us (n,); actual, shaped, raw: (n, 6) over CHANNEL_NAMES (NED m, NED yaw rad, joint rad);
    q: (n, 8) model-frame generalised coordinates; motor: (n, 4) motor commands (zeros for ideal);
    torque: (n, 2) commanded joint torques (N m; for ideal the law's u[6:8], the disturbance apart); att_target: (n, 3) the cascade's [phi_d, theta_d, psi_d]
    (model frame, rad; the reference for ideal); diverged: True if the run stopped on a non-finite or runaway
    state; counters: the plant's counters; disturbance_onset_us: sequence time (us) at which a 'step'
    disturbance switched on (None for every other kind, or if it never did).
    """

    spec: RunSpec
    t_us: np.ndarray
    actual: np.ndarray
    shaped: np.ndarray
    raw: np.ndarray
    q: np.ndarray
    motor: np.ndarray
    torque: np.ndarray
    att_target: np.ndarray
    diverged: bool = False
    counters: dict = field(default_factory=dict)
    disturbance_onset_us: int | None = None

    def series(self) -> dict:
        """{channel: (t_us, actual, shaped, raw)}: the input of ``uam_sitl.scenario.indices.compute_indices``."""
        return {name: (self.t_us, self.actual[:, i], self.shaped[:, i], self.raw[:, i])
                for i, name in enumerate(CHANNEL_NAMES)}


def joint_target_via_actuator(q: float, lo: float, hi: float) -> float:
    """A joint target as it arrives after DO_SET_ACTUATOR's float32 normalisation (rad)."""
    return denormalise_joint(normalise_joint(q, lo, hi), lo, hi)


def _raw_row(t: scenario.Target, arm: ArmConfig) -> np.ndarray:
    """Raw targets as the ground station sees them: NED + joints after DO_SET_ACTUATOR."""
    return np.array([t.x, t.y, t.z, t.yaw,
                     joint_target_via_actuator(t.q1, arm.q1_min, arm.q1_max),
                     joint_target_via_actuator(t.q2, arm.q2_min, arm.q2_max)])


def _ned_row(q: np.ndarray) -> np.ndarray:
    """[x, y, z, yaw] NED and the joints from model-frame q (8,)."""
    p = frames.vec_ned_from_model(q[0:3])
    return np.array([p[0], p[1], p[2], frames.yaw_ned_from_model(q[5]), q[6], q[7]])


def _ned_rows(q: np.ndarray) -> np.ndarray:
    """``_ned_row`` of every row of q (n, 8) -> (n, 6)."""
    out = np.empty((len(q), 6))
    out[:, 0:3] = frames.vec_ned_from_model(q[:, 0:3])  # T = diag(1, -1, -1) broadcasts over rows
    out[:, 3] = frames.yaw_ned_from_model(q[:, 5])
    out[:, 4:6] = q[:, 6:8]
    return out


class _Recorder:
    def __init__(self, n: int):
        self.t = np.zeros(n, dtype=np.int64)
        self.actual = np.zeros((n, 6))
        self.shaped = np.zeros((n, 6))
        self.raw = np.zeros((n, 6))
        self.q = np.zeros((n, 8))
        self.motor = np.zeros((n, 4))
        self.torque = np.zeros((n, 2))
        self.att_target = np.zeros((n, 3))
        self.n = 0

    def result(self, spec, diverged, counters=None) -> RunResult:
        k = self.n
        return RunResult(spec, self.t[:k], self.actual[:k], self.shaped[:k], self.raw[:k], self.q[:k],
                         self.motor[:k], self.torque[:k], self.att_target[:k], diverged, dict(counters or {}))


def _diverged(state) -> bool:
    """The loop's divergence test of a run (``compiled_loop.runaway`` of the state's q: non-finite,
    50 m away, or roll / pitch beyond 1.5 rad)."""
    return runaway(state.q)


def make_plant(spec: RunSpec):
    """The plant of a run: ``uam_sitl.plant.plant.Plant`` for a quad run (the SITL's plant code),
    ``FullyActuatedPlant`` for an ideal one (the same integrator), each at rest at its initial state."""
    from uam_sitl.plant.plant import FullyActuatedConfig, FullyActuatedPlant, Plant

    if spec.plant == "ideal":
        return FullyActuatedPlant(FullyActuatedConfig(model=spec.model, params=spec.params, step_us=spec.step_us,
                                                      disturbance=cases.case(spec.case).disturbance))
    return Plant(spec.quad_plant_config())


def estimate_source(noise_seed: int | None):
    """state -> the autopilot's estimate of the odometry it receives: exact
    (``estimator.exact_estimate_kernel``: the compiled halves of ``sensors.odometry_from_state`` and
    ``estimator.estimate_from_odometry`` in one call, without the Odometry in between), or with
    ``noise_seed`` seeded white noise on that odometry (``sensors.noisy_odometry``, ``SensorNoise``
    defaults)."""
    if noise_seed is None:
        def exact(state):
            pose, rates = exact_estimate_kernel(state.q, state.dq)
            return Estimate(state.time_us, pose, rates)

        return exact
    return NoisyEstimates(noise_seed)


class NoisyEstimates:
    """state -> the autopilot's estimate of the ODOMETRY it receives with seeded white noise on it
    (``sensors.noisy_odometry``, ``SensorNoise`` defaults: ``noise``), drawn from its own generator
    ``rng`` (12 draws per call)."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)
        self.noise = SensorNoise()

    def __call__(self, state) -> Estimate:
        return estimate_from_odometry(noisy_odometry(odometry_from_state(state), self.noise, self.rng))


def _bound(v: float, lim: float) -> float:
    """``v`` as ``sensors.bounded_state`` bounds one value: NaN -> 0, clamped to [-lim, lim]."""
    if -lim <= v <= lim:
        return v
    return 0.0 if v != v else max(-lim, min(lim, v))


def arm_state_of(state) -> codec.ArmState:
    """``sensors.arm_state_from_state(state)`` (no torque stamp), the same values: bounding the
    state bounds each value on its own, so only the six the arm state carries are looked at."""
    _x, _y, _z, _phi, _theta, _psi, q1, q2 = state.q.tolist()
    dq = state.dq.tolist()
    tau1, tau2 = state.joint_torque.tolist()
    dq1, dq2 = dq[6], dq[7]
    a, r, m = ANGLE_LIMIT_RAD, RATE_LIMIT, TORQUE_LIMIT_NM
    if not (-a <= q1 <= a and -a <= q2 <= a and -r <= dq1 <= r and -r <= dq2 <= r
            and -m <= tau1 <= m and -m <= tau2 <= m):  # NaN fails here too
        q1, q2, dq1, dq2 = _bound(q1, a), _bound(q2, a), _bound(dq1, r), _bound(dq2, r)
        tau1, tau2 = _bound(tau1, m), _bound(tau2, m)
    return codec.ArmState(state.time_us, q1, q2, dq1, dq2, tau1, tau2, 0)


def make_controllers(spec: RunSpec):
    """(the autopilot's ``ControlStep`` on the flight cascade, the arm controller's joint law), each
    with the control config's own internal model and the run's step as the tick of its first call
    (the processes' default factories build the same at the SITL's 10 ms)."""
    model = RobotModel(spec.control.model, spec.control.params)
    step_us = spec.step_us
    control = ControlStep(spec.control, lambda cfg: FlightController(cfg, model, step_us))
    return control, JointController(spec.control, model, step_us)


# ----------------------------------------------------------------------------- the quad: the backend's pieces

class AutopilotStep(NamedTuple):
    """The autopilot's output of one step (what it sends and publishes, and what is recorded; a
    NamedTuple, as one is built every step: a frozen dataclass takes 2.5 us more).

    motor_commands (4,) 0..1; vehicle_state, arm_setpoint: published on the bus (stamped t_k);
    reference: the flight controller's (model frame); attitude_target: [phi_d, theta_d, psi_d] (rad);
    raw: the raw targets in force as the ground station sees them (NED + joints).
    """

    motor_commands: np.ndarray
    vehicle_state: codec.VehicleState
    arm_setpoint: codec.ArmSetpoint
    reference: object
    attitude_target: np.ndarray
    raw: np.ndarray


class ScenarioAutopilot:
    """The autopilot's part of a step with the scenario in place of the mission: ``step(t_us,
    estimate, arm_state) -> AutopilotStep``. ``control``: the autopilot's ``ControlStep``;
    ``initial``: the plant's state at the arming tick."""

    def __init__(self, spec: RunSpec, control: ControlStep, initial):
        self.control = control
        self.intake = StateIntake()
        self.arm = spec.arm
        q = initial.q
        self.t0 = initial.time_us  # the arming tick: the sequence starts here
        self.path = SetpointPath(spec.control.shaping_s, (q[0], q[1], q[2], q[5]), (q[6], q[7]))
        self.targets = scenario.paper_targets()
        self._next = 0
        self.raw = _raw_row(self.targets[0], self.arm)

    def _switch_targets(self, t_us: int) -> None:
        targets = self.targets
        while self._next < len(targets) and targets[self._next].time_us <= t_us - self.t0:
            tg = targets[self._next]
            self.raw = raw = _raw_row(tg, self.arm)
            self.path.set_vehicle_target_ned(t_us, tg.x, tg.y, tg.z, tg.yaw)
            self.path.set_joint_targets(t_us, raw[4], raw[5])
            self._next += 1

    def step(self, t_us: int, estimate, arm_state: codec.ArmState) -> AutopilotStep:
        """The step as ``autopilot.vehicle.Vehicle.step`` makes it: armed from the arming tick (the
        controller reset there), always with a target to fly to, so idle only without a usable
        estimate."""
        if t_us == self.t0:
            self.control.reset()
        self._switch_targets(t_us)
        path, intake = self.path, self.intake
        intake.take(t_us, estimate, arm_state)
        ref, arm_sp = path.references(t_us)
        motors, vs = self.control.step(t_us, intake.estimate, intake.joints, ref, idle=not intake.ok)
        out = self.control.last_output
        return AutopilotStep(motors, vs, arm_sp, ref, out.attitude_target if out is not None else np.zeros(3),
                             self.raw)


class InlineAutopilot(ScenarioAutopilot):
    """:class:`ScenarioAutopilot` with the autopilot's ``StateIntake`` and ``ControlStep`` written
    out around the compiled tick (``FlightController.commanded_tick``: the tick and ControlStep's
    check of its output in one call), for a controller that has one.

    The same step, the same results: the estimate taken when finite (else the last finite one, and
    the step idle: motors off, the controller reset), the joints of the last finite arm state, the
    motor commands clamped to 0..1 when the tick's output is finite (else counted in
    ``control.counters``, logged, the controller reset, NaN made 0), the vehicle state with the
    expected acceleration. ``counters``: ``StateIntake``'s. ``tests/unit/test_plant_loop.py``
    compares the two, step by step and over flights.
    """

    def __init__(self, spec: RunSpec, control: ControlStep, initial):
        super().__init__(spec, control, initial)
        self.controller = control.controller
        if not self.controller.compiled:
            raise ValueError("InlineAutopilot needs a flight controller with a compiled tick")
        self.counters = {"steps": 0, "bad_estimates": 0, "bad_arm_states": 0}
        self.estimate = None  # the last finite estimate
        self.joints = np.zeros(4)  # q1, q2, dq1, dq2 of the last finite arm state

    def step(self, t_us: int, estimate, arm_state: codec.ArmState) -> AutopilotStep:
        """As :meth:`ScenarioAutopilot.step`."""
        self._begin(t_us, arm_state)
        ok = estimate is not None and math.isfinite(sum(estimate.pose.tolist()) + sum(estimate.rates.tolist()))
        if ok:
            self.estimate = estimate
        else:
            self.counters["bad_estimates"] += 1
        ref, arm_sp = self.path.references(t_us)
        out = finite = None
        if ok:
            est = self.estimate
            out, finite = self.controller.commanded_tick(t_us, est.pose, est.rates, self.joints, ref)
        return self._finish(t_us, ok, out, finite, ref, arm_sp)

    def step_state(self, t_us: int, state, arm_state: codec.ArmState) -> AutopilotStep:
        """``step(t_us, estimate, arm_state)`` with the estimate of the exact ODOMETRY of the plant's
        ``state`` (``estimate_source(None)``'s), made in the compiled tick's call
        (``FlightController.exact_commanded_tick``)."""
        self._begin(t_us, arm_state)
        ref, arm_sp = self.path.references(t_us)
        out, ok, finite = self.controller.exact_commanded_tick(t_us, state.q, state.dq, self.joints, ref)
        if ok:
            n = kernels.FLIGHT_OUT
            self.estimate = Estimate(state.time_us, out[n:n + 6], out[n + 6:n + 12])
        else:
            self.counters["bad_estimates"] += 1
        return self._finish(t_us, ok, out, finite, ref, arm_sp)

    def _begin(self, t_us: int, arm_state: codec.ArmState | None) -> None:
        """The step's start: the controller reset on the arming tick, the targets due, the joints."""
        if t_us == self.t0:
            self.controller.reset()
        if self._next < len(self.targets):
            self._switch_targets(t_us)
        self.counters["steps"] += 1
        if arm_state is not None:
            a = arm_state
            isfinite = math.isfinite
            if isfinite(a.q1) and isfinite(a.q2) and isfinite(a.dq1) and isfinite(a.dq2):
                self.joints = np.array([a.q1, a.q2, a.dq1, a.dq2], dtype=float)
            else:
                self.counters["bad_arm_states"] += 1

    def _finish(self, t_us: int, ok: bool, out, finite: bool, ref, arm_sp) -> AutopilotStep:
        """The step's output from the tick's (``ok``: the estimate was usable, else the step idles)."""
        fc = self.controller
        if not ok:
            motors = np.zeros(4)
            fc.reset()
            accel = (0.0,) * 6
            attitude = np.zeros(3)
        else:
            if finite:
                motors = out[0:4]
                accel = tuple(out[11:17].tolist())
            else:
                raw = out[0:4]
                self.control.counters["controller_nonfinite"] += 1
                control_step.log.error("flight controller gave non-finite output at %d us: %s", t_us, raw)
                fc.reset()
                motors = np.clip(np.nan_to_num(raw, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
                accel = tuple(np.nan_to_num(out[11:17], nan=0.0, posinf=0.0, neginf=0.0).tolist())
            attitude = out[8:11]
        est = self.estimate
        if est is not None:
            pose, rates = tuple(est.pose.tolist()), tuple(est.rates.tolist())
        else:
            pose, rates = (0.0,) * 6, (0.0,) * 6
        return AutopilotStep(motors, codec.VehicleState(t_us, pose, rates, accel), arm_sp, ref, attitude, self.raw)


class _UncontendedLock(_thread.RLock):
    """The lock of an ``InputPolicy`` only one thread ever calls: re-entrant like the
    ``threading.Condition`` it stands for, with a ``notify_all`` that has nobody to wake (in-process
    nothing waits). The condition's Python-level enter, exit and notify cost about 2 us a step."""

    def notify_all(self) -> None:
        pass


class ArmSide:
    """The arm controller's part of a step: its ``InputPolicy`` and joint law, called directly.

    ``answer(arm_state) -> (tau1, tau2)`` answers the plant's arm state of t_k with the vehicle state
    and the setpoints handed over before (``push``), as ``arm_controller.worker`` does, except that it
    never waits: in-process every input of t_{k-1} is there before its answer. ``law``: ``update(t_us,
    arm_state, vehicle_state | None, setpoint) -> (tau1, tau2)``; ``joints``: the initial targets (rad).
    ``counters``: the arm controller's counters of the rule (``arm_controller.node.COUNTERS``).
    """

    def __init__(self, law, arm: ArmConfig, joints=(0.0, 0.0)):
        self.law = law
        self.counters = collections.Counter()
        self.policy = InputPolicy(arm, self.counters, _UncontendedLock())
        self.policy.targets = JointTargets(float(joints[0]), float(joints[1]))
        self.policy.set_autopilot_alive(True)

    def push(self, vehicle_state: codec.VehicleState, setpoint: codec.ArmSetpoint | None) -> None:
        """The autopilot published ``setpoint`` (None: none this step) and then ``vehicle_state``
        (one step's, in time order)."""
        if setpoint is not None:
            self.policy.push_setpoint(setpoint)
        self.policy.push_vehicle_state(vehicle_state)

    def answer(self, arm_state: codec.ArmState):
        """The joint torques (N m) answering the plant's arm state of t_k."""
        policy = self.policy
        policy.begin(arm_state)
        chosen = policy.select(arm_state)
        return self.law.update(arm_state.time_us, arm_state, chosen.vehicle_state, chosen.setpoint)


class LockstepArmSide:
    """:class:`ArmSide` for inputs that come in lockstep, without the stamp machinery around the rule.

    The same ``push`` / ``answer`` / ``counters``, the same law calls: the rule is the contract's
    (``lockstep.setpoints_due``, ``lockstep.joint_control_vehicle_state``) and the targets the arm
    controller's (``arm_controller.targets.apply_setpoint``), applied to what the in-process loop
    hands over. What it leaves out, ``InputPolicy``'s time-ordered buffers, its refusal of stamps
    from beyond the next step and its reset on a clock that goes back, has nothing to do when the
    inputs come as the loop hands them over: each arm state newer than the last, each input pushed
    after an arm state, in time order, stamped at most one step after it (at it while the step is
    not known yet), and the newest vehicle state stamped before the arm state it answers (so it is
    the one the rule picks). Anything else raises ValueError. ``tests/unit/test_plant_loop.py``
    compares the two: law calls and counters.
    """

    def __init__(self, law, arm: ArmConfig, joints=(0.0, 0.0)):
        self.law = law
        self.config = arm
        self.counters = collections.Counter()
        self.targets = JointTargets(float(joints[0]), float(joints[1]))
        self._max_age_us = arm.max_vehicle_state_age_us
        self._vehicle_states: tuple = ()  # the newest vehicle state pushed (in a 1-tuple), or none
        self._setpoints: list = []  # pushed, not yet applied, oldest first
        self._prev_us: int | None = None  # the last arm state answered (t_{k-1})
        self._limit_us: int | None = None  # the latest stamp an input may have

    def _check(self, sample, newest) -> None:
        if self._limit_us is None or sample.time_us > self._limit_us or (
                newest is not None and sample.time_us <= newest.time_us):
            raise ValueError(f"input stamped {sample.time_us} us out of lockstep (last arm state "
                             f"{self._prev_us} us, newest input {None if newest is None else newest.time_us})")

    def push(self, vehicle_state: codec.VehicleState, setpoint: codec.ArmSetpoint | None) -> None:
        """As :meth:`ArmSide.push`, for inputs in lockstep (class docstring)."""
        if setpoint is not None:
            self._check(setpoint, self._setpoints[-1] if self._setpoints else None)
            self.counters["setpoints"] += 1
            self._setpoints.append(setpoint)
        self._check(vehicle_state, self._vehicle_states[0] if self._vehicle_states else None)
        self.counters["vehicle_states"] += 1
        self._vehicle_states = (vehicle_state,)

    def answer(self, arm_state: codec.ArmState):
        """The joint torques (N m) answering the plant's arm state of t_k (newer than the last one)."""
        t = arm_state.time_us
        prev = self._prev_us
        if prev is not None and t <= prev:
            raise ValueError(f"arm state of {t} us not after the last one answered ({prev} us)")
        states = self._vehicle_states
        if states and states[0].time_us >= t:
            raise ValueError(f"the newest vehicle state ({states[0].time_us} us) is not before the arm state {t} us")
        counters = self.counters
        counters["arm_states"] += 1
        if self._setpoints:
            due = lockstep.setpoints_due(self._setpoints, t)
            del self._setpoints[:len(due)]
            for sp in due:
                self.targets, clamped = apply_setpoint(self.targets, sp, self.config)
                if math.isnan(sp.q1) or math.isnan(sp.q2):
                    counters["nan_targets"] += math.isnan(sp.q1) + math.isnan(sp.q2)
                if clamped:
                    counters["clamped_targets"] += len(clamped)
        vs = lockstep.joint_control_vehicle_state(states, t, self._max_age_us)
        if vs is None:
            counters["no_vehicle_state"] += 1
        elif prev is not None and vs.time_us < prev:
            counters["older_vehicle_state"] += 1
        self._prev_us = t
        self._limit_us = t if prev is None else 2 * t - prev  # one step on (InputPolicy's refusal bound)
        return self.law.update(t, arm_state, vs, self.targets.as_setpoint(t))


class QuadBackend(plant_loop.Backend):
    """The in-process backend of the quad (module docstring, steps 1-3), recording every step.

    ``autopilot`` (``step(t_us, estimate, arm_state) -> AutopilotStep``) and ``arm`` (``push``,
    ``answer``) default to :class:`InlineAutopilot` (:class:`ScenarioAutopilot` for a flight
    controller without a compiled tick) and :class:`LockstepArmSide` (the rule of :class:`ArmSide`
    without its buffers) on ``make_controllers``."""

    def __init__(self, spec: RunSpec, initial, *, autopilot=None, arm=None):
        if autopilot is None or arm is None:
            control, law = make_controllers(spec)
            if autopilot is None:
                inline = control.controller.compiled
                autopilot = (InlineAutopilot if inline else ScenarioAutopilot)(spec, control, initial)
            arm = arm if arm is not None else LockstepArmSide(law, spec.arm, (initial.q[6], initial.q[7]))
        self.autopilot = autopilot
        self.arm = arm
        self.t0 = initial.time_us
        self.rec = _Recorder(spec.duration_us // spec.step_us)
        self._arm_states: tuple = ()  # the plant's arm states the autopilot has (the last one)
        self._estimate = estimate_source(spec.noise_seed)
        # the exact estimate made in the autopilot's compiled tick (InlineAutopilot.step_state)
        self._step_state = getattr(autopilot, "step_state", None) if spec.noise_seed is None else None
        self._published: codec.ArmSetpoint | None = None  # the last arm setpoint handed to the arm

    def exchange(self, state):
        t = state.time_us
        arm_state = arm_state_of(state)
        used = lockstep.flight_control_arm_state(self._arm_states, t)
        if used is None:  # the run's first step: the one of t_k (at rest, the same state)
            used = arm_state
        if self._step_state is not None:
            ap = self._step_state(t, state, used)
        else:
            ap = self.autopilot.step(t, self._estimate(state), used)
        self._arm_states = (arm_state,)
        tau = self.arm.answer(arm_state)
        sp = ap.arm_setpoint
        if setpoint_due(self._published, sp):  # what the autopilot's ArmLink publishes
            self._published = sp
        else:
            sp = None
        self.arm.push(ap.vehicle_state, sp)
        # record (model frame here; NED for the series at the end, as the ground station sees it)
        rec = self.rec
        i = rec.n
        ref, sp = ap.reference, ap.arm_setpoint
        rec.t[i] = t - self.t0
        rec.shaped[i] = (ref.pos[0], ref.pos[1], ref.pos[2], ref.yaw, sp.q1, sp.q2)
        rec.raw[i] = ap.raw
        rec.q[i] = state.q
        rec.motor[i] = ap.motor_commands
        rec.torque[i] = tau
        rec.att_target[i] = ap.attitude_target
        rec.n += 1
        return ap.motor_commands, tau


def run_quad(spec: RunSpec, plant=None, compiled_steps: bool = True) -> RunResult:
    """The reference loop on the underactuated quad (module docstring); ``plant`` defaults to
    ``make_plant(spec)``, initially on the ground at rest. ``compiled_steps``: the ordinary steps as
    one compiled call (``uam_sitl.paper.compiled_loop``: the same flight, bit for bit) where the
    backend's parts allow it; False: every step through the backend."""
    plant = make_plant(spec) if plant is None else plant
    backend = QuadBackend(spec, plant.state)
    fast = None
    if compiled_steps:
        fast = CompiledSteps.for_backend(plant, backend)
    end = plant_loop.run(plant, backend, steps=spec.duration_us // spec.step_us, diverged=_diverged,
                         fast_forward=None if fast is None else fast.advance)
    rec = backend.rec
    k = rec.n
    rec.actual[:k] = _ned_rows(rec.q[:k])
    rec.shaped[:k, 0:3] = frames.vec_ned_from_model(rec.shaped[:k, 0:3])
    rec.shaped[:k, 3] = frames.yaw_ned_from_model(rec.shaped[:k, 3])
    result = rec.result(spec, end.diverged, getattr(plant, "counters", {}))
    result.disturbance_onset_us = step_onset_us(plant, backend.t0, int(rec.t[k - 1]) if k else 0)
    return result


def step_onset_us(plant, t0_us: int, last_us: int) -> int | None:
    """Sequence time (us, from the arming tick ``t0_us``) at which the plant's 'step' disturbance
    switched on: its lift-off time plus ``bias.onset_s``; None for other kinds, without a lift-off or
    after ``last_us`` (the last recorded sample)."""
    cfg = getattr(plant, "config", None)
    since = getattr(plant.state, "airborne_since_us", None)
    if getattr(cfg, "disturbance", None) != "step" or since is None:
        return None
    onset = since - t0_us + round(cfg.bias.onset_s * 1e6)
    return onset if onset <= last_us else None


# ----------------------------------------------------------------------------- the fully actuated experiment

class IdealBackend(plant_loop.Backend):
    """The paper's experiment's controller, called directly: at t_k the law on all 8 coordinates
    towards the raw targets in force (model frame), the generalised force u = D v + C + G to hold."""

    def __init__(self, spec: RunSpec):
        self.ctrl = FullyActuatedController(spec.control, RobotModel(spec.control.model, spec.control.params),
                                            spec.step_us)
        self.arm = spec.arm
        self.targets = scenario.paper_targets()
        self.rec = _Recorder(spec.duration_us // spec.step_us)
        self._zeros8 = np.zeros(8)

    def exchange(self, state):
        t = state.time_us
        q = state.q
        raw = _raw_row(scenario.target_at(t, self.targets), self.arm)
        pos = frames.vec_model_from_ned(raw[0:3])
        q_ref = np.array([pos[0], pos[1], pos[2], 0.0, 0.0, -raw[3], raw[4], raw[5]])
        u = self.ctrl.update(t, q, state.dq, q_ref, self._zeros8, self._zeros8)
        rec = self.rec
        i = rec.n
        rec.t[i] = t
        rec.actual[i] = _ned_row(q)
        rec.shaped[i] = raw
        rec.raw[i] = raw
        rec.q[i] = q
        rec.torque[i] = u[6:8]
        rec.att_target[i] = q_ref[3:6]
        rec.n += 1
        return (u,)


def run_ideal(spec: RunSpec) -> RunResult:
    """The paper's fully actuated experiment: the law on all 8 coordinates, u = D v + C + G applied
    directly (the plant adds the disturbance in case 2, from t = 0), raw steps, starting at rest at
    the origin."""
    plant = make_plant(spec)
    backend = IdealBackend(spec)
    end = plant_loop.run(plant, backend, steps=spec.duration_us // spec.step_us, diverged=_diverged)
    return backend.rec.result(spec, end.diverged, plant.counters)


def run(spec: RunSpec) -> RunResult:
    """``run_quad`` or ``run_ideal`` according to ``spec.plant``."""
    return run_ideal(spec) if spec.plant == "ideal" else run_quad(spec)


def ideal_spec(controller: str = "ismc", case: int = 1, model: str = "paper") -> RunSpec:
    """The paper's experiment: ``paper`` model and PAPER preset for plant and controller, raw steps,
    1 kHz control."""
    control = dataclasses.replace(ControlConfig(), controller=controller, model=model, params="paper",
                                  shaping_s=0.0)
    return RunSpec(plant="ideal", model=model, params="paper", control=control, case=case, step_us=1_000)


def quad_spec(controller: str = "ismc", case: int = 1, model: str = "full", params: str = "physical",
              control: ControlConfig | None = None) -> RunSpec:
    """The underactuated vehicle with the SITL defaults (``full`` model, PHYSICAL preset, 10 ms step,
    default shaping); the controller's internal model follows the plant's unless ``control`` is given
    (its ``controller`` is replaced by ``controller``)."""
    if control is None:
        control = dataclasses.replace(ControlConfig(), model=model, params=params)
    control = dataclasses.replace(control, controller=controller)
    return RunSpec(plant="quad", model=model, params=params, control=control, case=case)

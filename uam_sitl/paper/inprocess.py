"""The reference loop: plant + flight controller + joint controller in one process, no sockets.

This is the loop the SITL processes reproduce step for step (docs/ARCHITECTURE.md, "Time step and
ordering"). For step k at sim time t_k (integer microseconds):

1. the plant's state at t_k goes through ``uam_sitl.plant.sensors.odometry_from_state`` (float32 ODOMETRY)
   and ``uam_sitl.control.estimator.estimate_from_odometry``, exactly as the autopilot sees it;
2. the scenario's raw targets (``uam_sitl.scenario.sequence.paper_targets``, times from the start of the
   sequence = the arming tick) switch at their exact times; vehicle targets enter the setpoint path
   in NED like a mission item, joint targets pass through the DO_SET_ACTUATOR normalisation (float32
   over the joint range) and the arm controller's target handling;
3. the flight controller runs on the estimate of t_k and the arm state of t_{k-1} (on the first step,
   at rest, the one of t_k), giving the motor commands, the vehicle state (with the expected
   acceleration) and the arm setpoint of t_k;
4. the joint controller answers the arm state of t_k with the vehicle state and arm setpoint of
   t_{k-1} (on the first step: none, the joints are held);
5. the plant integrates to t_{k+1} with those commands held (zero-order hold).

The sequence starts on the arming tick with the vehicle on the ground at rest (the plant's initial
state). ``run_quad`` is that loop on the underactuated quad; ``run_ideal`` is the paper's fully
actuated numerical experiment (the law on all eight coordinates, generalised forces applied
directly, raw steps, a 1 kHz control rate standing for the paper's variable-step ode45).

Recorded series are in the frame the ground station sees (NED metres, NED yaw, joint radians), so
``uam_sitl.scenario.indices`` gives the same numbers from either source.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from arm_controller.config import ArmConfig
from arm_controller.targets import JointTargets, apply_setpoint
from uam_sitl.control.cascade import FlightController, FullyActuatedController
from uam_sitl.control.config import ControlConfig
from uam_sitl.control.joint import JointController
from uam_sitl.control.reference import SetpointPath, denormalise_joint, normalise_joint
from uam_sitl.control.estimator import estimate_from_odometry

from uam_sitl.contracts import codec, frames
from uam_sitl.scenario import sequence as scenario
from uam_sitl.plant.disturbance import generalised_disturbance
from uam_sitl.model.dynamics import RobotModel
from uam_sitl.plant.sensors import odometry_from_state

CHANNEL_NAMES = tuple(name for name, _attr, _kind in scenario.CHANNELS)  # x, y, z, yaw, q1, q2


@dataclass(frozen=True)
class RunSpec:
    """One in-process run.

    plant: "quad" (underactuated, ``uam_sitl.plant.plant.Plant``) | "ideal" (fully actuated).
    model, params: the *plant's* model ("paper" | "full") and preset ("paper" | "physical").
    control: the controllers' configuration (their own internal model, gains, shaping).
    case: 1 (no disturbance) | 2 (the ``paper`` disturbance, from lift-off / from t = 0 for ideal).
    step_us: plant / control step (us). duration_us: length of the sequence (us).
    arm: the joint range of the DO_SET_ACTUATOR normalisation and the arm controller's clamping.
    """

    plant: str = "quad"
    model: str = "full"
    params: str = "physical"
    control: ControlConfig = field(default_factory=ControlConfig)
    case: int = 1
    step_us: int = 10_000
    duration_us: int = scenario.DURATION_US
    arm: ArmConfig = field(default_factory=ArmConfig)

    def __post_init__(self):
        if self.plant not in ("quad", "ideal"):
            raise ValueError(f"plant must be 'quad' or 'ideal', got {self.plant!r}")
        if self.case not in (1, 2):
            raise ValueError(f"case must be 1 or 2, got {self.case!r}")
        if self.step_us <= 0 or self.duration_us <= 0:
            raise ValueError("step_us and duration_us must be positive")


@dataclass
class RunResult:
    """Sampled series of one run (one row per step, time at the start of the step).

    t_us (n,); actual, shaped, raw: (n, 6) over CHANNEL_NAMES (NED m, NED yaw rad, joint rad);
    q: (n, 8) model-frame generalised coordinates; motor: (n, 4) motor commands (zeros for ideal);
    torque: (n, 2) joint torques (N m); att_target: (n, 3) the cascade's [phi_d, theta_d, psi_d]
    (model frame, rad; the reference for ideal); diverged: True if the run stopped on a non-finite or runaway
    state; counters: the plant's counters (quad).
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
    return np.array([p[0], p[1], p[2], -q[5], q[6], q[7]])


def _ned_rows(q: np.ndarray) -> np.ndarray:
    """``_ned_row`` of every row of q (n, 8) -> (n, 6)."""
    out = np.empty((len(q), 6))
    out[:, 0:3] = frames.vec_ned_from_model(q[:, 0:3])  # T = diag(1, -1, -1) broadcasts over rows
    out[:, 3] = -q[:, 5]  # psi_ned = -psi (frames.euler_ned_from_model)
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


def _runaway(q: np.ndarray) -> bool:
    """Non-finite state, 50 m away, or roll/pitch beyond 1.5 rad: the run has diverged."""
    x, y, z, phi, theta = float(q[0]), float(q[1]), float(q[2]), float(q[3]), float(q[4])
    if not (math.isfinite(x + y + z + phi + theta + float(q[5]) + float(q[6]) + float(q[7]))):
        return True
    return abs(x) > 50.0 or abs(y) > 50.0 or abs(z) > 50.0 or abs(phi) > 1.5 or abs(theta) > 1.5


def make_plant(spec: RunSpec):
    """The ``uam_sitl.plant.plant.Plant`` of a quad run (the SITL's plant code)."""
    from uam_sitl.plant.plant import Plant, PlantConfig

    cfg = PlantConfig(model=spec.model, params=spec.params, step_us=spec.step_us,
                      disturbance="paper" if spec.case == 2 else "none")
    return Plant(cfg)


def make_controllers(spec: RunSpec):
    """(FlightController, JointController) with the control config's own internal model."""
    model = RobotModel(spec.control.model, spec.control.params)
    return (FlightController(spec.control, model, spec.step_us),
            JointController(spec.control, model, spec.step_us))


def run_quad(spec: RunSpec, plant=None) -> RunResult:
    """The reference loop on the underactuated quad (module docstring); ``plant`` defaults to
    ``make_plant(spec)``, initially on the ground at rest."""
    plant = make_plant(spec) if plant is None else plant
    fc, jc = make_controllers(spec)
    arm = spec.arm
    n = spec.duration_us // spec.step_us
    rec = _Recorder(n)
    state = plant.state
    t0 = state.time_us  # the arming tick: the sequence starts here
    path = SetpointPath(spec.control.shaping_s,
                        (state.q[0], state.q[1], state.q[2], state.q[5]), (state.q[6], state.q[7]))
    targets = scenario.paper_targets()
    next_target = 0
    raw = _raw_row(targets[0], arm)
    joint_targets = JointTargets(float(state.q[6]), float(state.q[7]))
    prev_vs = None
    prev_sp = None
    prev_arm = None
    diverged = False
    for k in range(n):
        t = state.time_us
        while next_target < len(targets) and targets[next_target].time_us <= t - t0:
            tg = targets[next_target]
            raw = _raw_row(tg, arm)
            path.set_vehicle_target_ned(t, tg.x, tg.y, tg.z, tg.yaw)
            path.set_joint_targets(t, raw[4], raw[5])
            next_target += 1
        # autopilot: estimate -> flight controller
        est = estimate_from_odometry(odometry_from_state(state))
        arm_state = codec.ArmState(t, float(state.q[6]), float(state.q[7]), float(state.dq[6]),
                                   float(state.dq[7]), float(state.joint_torque[0]), float(state.joint_torque[1]))
        ref = path.flight_reference(t)
        used = arm_state if prev_arm is None else prev_arm  # the autopilot's joints are one step old
        out = fc.update(t, est, (used.q1, used.q2, used.dq1, used.dq2), ref)
        prev_arm = arm_state
        vs = codec.VehicleState(t, tuple(est.pose), tuple(est.rates), tuple(out.expected_accel))
        sp = path.arm_setpoint(t)
        # arm controller: answers the arm state of t_k with the inputs of t_{k-1}
        if prev_sp is not None:
            joint_targets, _clamped = apply_setpoint(joint_targets, prev_sp, arm)
        tau = jc.update(t, arm_state, prev_vs, joint_targets.as_setpoint(t))
        prev_vs, prev_sp = vs, sp
        # record (model frame here; NED for the series at the end, as the ground station sees it)
        i = rec.n
        rec.t[i] = t - t0
        rec.shaped[i] = (ref.pos[0], ref.pos[1], ref.pos[2], ref.yaw, sp.q1, sp.q2)
        rec.raw[i] = raw
        rec.q[i] = state.q
        rec.motor[i] = out.motor_commands
        rec.torque[i] = tau
        rec.att_target[i] = out.attitude_target
        rec.n += 1
        state = plant.step(out.motor_commands, tau)
        if _runaway(state.q):
            diverged = True
            break
    k = rec.n
    rec.actual[:k] = _ned_rows(rec.q[:k])
    rec.shaped[:k, 0:3] = frames.vec_ned_from_model(rec.shaped[:k, 0:3])
    rec.shaped[:k, 3] = -rec.shaped[:k, 3]  # psi_ned = -psi (frames.euler_ned_from_model)
    return rec.result(spec, diverged, getattr(plant, "counters", {}))


def _rk4_generalised(model: RobotModel, q, dq, u, dt: float, substeps: int = 1):
    """Fully actuated plant: RK4 of D q'' + C + G = u over dt (s), u held (zero-order hold)."""
    h = dt / substeps
    for _ in range(substeps):
        a1 = model.forward_dynamics(q, dq, u)
        q2, v2 = q + 0.5 * h * dq, dq + 0.5 * h * a1
        a2 = model.forward_dynamics(q2, v2, u)
        q3, v3 = q + 0.5 * h * v2, dq + 0.5 * h * a2
        a3 = model.forward_dynamics(q3, v3, u)
        q4, v4 = q + h * v3, dq + h * a3
        a4 = model.forward_dynamics(q4, v4, u)
        q = q + h / 6.0 * (dq + 2 * v2 + 2 * v3 + v4)
        dq = dq + h / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
    return q, dq


def run_ideal(spec: RunSpec) -> RunResult:
    """The paper's fully actuated experiment: the law on all 8 coordinates, u = D v + C + G (+ the
    disturbance in case 2) applied directly, raw steps, starting at rest at the origin."""
    plant_model = RobotModel(spec.model, spec.params)
    ctrl = FullyActuatedController(spec.control, RobotModel(spec.control.model, spec.control.params),
                                   spec.step_us)
    arm = spec.arm
    n = spec.duration_us // spec.step_us
    dt = spec.step_us * 1e-6
    rec = _Recorder(n)
    q = np.zeros(8)
    dq = np.zeros(8)
    zeros8 = np.zeros(8)
    diverged = False
    targets = scenario.paper_targets()
    for k in range(n):
        t = k * spec.step_us
        tg = scenario.target_at(t, targets)
        raw = _raw_row(tg, arm)
        pos = frames.vec_model_from_ned(raw[0:3])
        q_ref = np.array([pos[0], pos[1], pos[2], 0.0, 0.0, -raw[3], raw[4], raw[5]])
        u = ctrl.update(t, q, dq, q_ref, zeros8, zeros8)
        if spec.case == 2:
            u = u + generalised_disturbance("paper", t * 1e-6, q)
        i = rec.n
        rec.t[i] = t
        rec.actual[i] = _ned_row(q)
        rec.shaped[i] = raw
        rec.raw[i] = raw
        rec.q[i] = q
        rec.torque[i] = u[6:8]
        rec.att_target[i] = q_ref[3:6]
        rec.n += 1
        q, dq = _rk4_generalised(plant_model, q, dq, u, dt)
        if _runaway(q):
            diverged = True
            break
    return rec.result(spec, diverged)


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

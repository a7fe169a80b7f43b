"""The simulated vehicle: rigid-body model + rotors + ground contact + disturbance, stepped in sim time.

``Plant(config).step(motor_commands, joint_torques)`` advances one ``step_us`` with the commands held
constant (zero-order hold) by fixed-step RK4 in ``substeps`` sub-steps. The state integrated is
[q (8), dq (8), omega_rotor (4)]: model frame (world NWU z-up, body FLU, ZYX Euler, see
uam_sitl/contracts/frames.py), rotor speeds in rad/s. The motor lag is integrated in the same RK4 stages.
The whole step (sub-steps, RK4 stages, model, rotors, contact) is one numba call.

Generalised force in flight: u = [R e_z T, W^T tau_body, tau_joint] + disturbance, with the rotor
thrust T and body moments tau_body = A[1:] @ thrusts from ``uam_sitl.model.rotors.wrench_matrix``.

Ground contact (flat ground, rigid landing gear): z = 0 is the resting height of the body origin (the
gear keeps the hanging arm clear of the ground). On the ground the base (x, y, z, phi, theta, psi) is
held still and only the joints move (driven by their torques and gravity); at the start of every
sub-step the plant lifts off when the free 8-DOF dynamics would accelerate it upward (thrust above
weight). A body origin that comes down to z < 0 touches down inelastically: z = 0, base velocities
zero, roll and pitch levelled (the gear settles flat), yaw kept. With q = 0, dq = 0 and motors off
the state is exactly stationary (bit for bit).

The returned PlantState carries q'' at its own time under the inputs just applied (what an
accelerometer reads then), and the joint torques and disturbance that acted over the step that ended
there (the disturbance is evaluated at the start of each step and held, like the commands).

Crash (``PlantState.crashed``): a touchdown faster than ``crash_impact_speed_mps`` or more tilted
than ``crash_tilt_rad``, or an integration that diverged (non-finite, or past the Euler angles'
gimbal lock at |theta| = 90 deg in a tumble: |theta| beyond 89 deg, or any value beyond 1e6), ends in
the crash state: the vehicle rests on the ground where it came
down (for a non-finite integration: below where the step began) with z = 0, level, yaw and joint
angles kept, every rate zero, its rotors and the arm's motors stopped. While crashed the plant keeps stepping and holds that rest state (sim time
advances, every value finite) and ignores the commands, until a step whose motor commands are all
zero (the autopilot disarmed): from then on it is an ordinary vehicle resting on the ground. Each
crash is counted (``crashes``) and logged (ERROR). A crash never raises.

Bad commands (non-finite, out of range, wrong shape) are clamped or rejected, counted in
``counters`` and logged; the plant keeps going. Deterministic: same inputs, same outputs, bit for bit.

``FullyActuatedPlant`` (the paper's numerical experiment: every coordinate actuated, the generalised
force applied directly, no ground) is integrated by the same kernel, the one RK4 of both plants,
with no rotors and the contact off.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from numba import njit

from uam_sitl.plant import disturbance as dist_mod
from uam_sitl.model.dynamics import mass_and_bias, model_id, solve_spd
from uam_sitl.model.params import preset, UAMParams
from uam_sitl.model.rotors import RotorConfig, rotor_config_vector
from uam_sitl.plant.state import PlantState
from uam_sitl.plant.uncertainty import Bias, Uncertainty, plant_params, plant_rotors

log = logging.getLogger(__name__)

N_STATE = 20  # q (8), dq (8), rotor speeds (4)


@dataclass(frozen=True)
class PlantConfig:
    """Plant options (TOML section ``[sim]`` or part of it; defaults are the SITL defaults).

    model: "full" (3-D multibody, SITL default) | "paper" (planar).
    params: UAMParams preset, "physical" (default) | "paper" (Table 1 as printed, see model/params.py).
    step_us: one step of sim time (us); commands are held over it.
    substeps: RK4 sub-steps per step (2 at 10 ms: 5 ms steps, 5e-6 m from the exact solution over the
        test's 10 s flight; 4: 3e-7 m).
    disturbance: "none" | "paper" | "bias" | "step" | "slow" (uam_sitl/plant/disturbance.py), applied
        from the first lift-off on; ``bias`` sizes the last three (TOML ``[sim.bias]``).
    uncertainty: what the real plant has that the controllers' model does not (parameter factors, rotor
        kf and motor time constant factors, a payload; uam_sitl/plant/uncertainty.py, TOML
        ``[sim.uncertainty]``): ``uam_params`` and ``plant_rotors`` are the plant's own, with it.
    joint_torque_limit: |tau_joint| limit of the arm's motors (N m); larger commands are clamped.
    rotors: nominal rotor constants (uam_sitl/model/rotors.py; the plant flies ``plant_rotors``).
    initial_q, initial_dq: initial state (model frame); z = 0 means resting on the ground, z > 0
        airborne (then the base velocities are kept).
    initial_rotor_speed: rad/s (4).
    noise_seed: seed of the optional sensor noise (the sensors use it; the physics is noise-free).
    crash_impact_speed_mps: a touchdown descending faster than this (m/s, at the start of the step
        that touches down) is a crash (6 m/s: a fall from 1.8 m; a landing comes down at < 1 m/s).
    crash_tilt_rad: a touchdown with the body z axis tilted more than this from the vertical (rad,
        at the start of that step) is a crash (landing on its side or back).
    """

    model: str = "full"
    params: str = "physical"
    step_us: int = 10_000
    substeps: int = 2
    disturbance: str = "none"
    joint_torque_limit: float = 1.0
    rotors: RotorConfig = field(default_factory=RotorConfig)
    initial_q: tuple[float, ...] = (0.0,) * 8
    initial_dq: tuple[float, ...] = (0.0,) * 8
    initial_rotor_speed: tuple[float, ...] = (0.0,) * 4
    noise_seed: int = 0
    uncertainty: Uncertainty = field(default_factory=Uncertainty)
    bias: Bias = field(default_factory=Bias)
    crash_impact_speed_mps: float = 6.0
    crash_tilt_rad: float = math.radians(60.0)

    def __post_init__(self):
        model_id(self.model)
        preset(self.params)
        dist_mod.check_kind(self.disturbance)
        if not isinstance(self.uncertainty, Uncertainty):
            raise ValueError(f"uncertainty must be an Uncertainty, got {self.uncertainty!r}")
        if not isinstance(self.bias, Bias):
            raise ValueError(f"bias must be a Bias, got {self.bias!r}")
        if not (isinstance(self.step_us, int) and self.step_us > 0):
            raise ValueError(f"step_us must be a positive integer (us), got {self.step_us!r}")
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ValueError(f"substeps must be an integer >= 1, got {self.substeps!r}")
        if not (math.isfinite(self.joint_torque_limit) and self.joint_torque_limit > 0):
            raise ValueError(f"joint_torque_limit must be > 0 (N m), got {self.joint_torque_limit!r}")
        for name, n in (("initial_q", 8), ("initial_dq", 8), ("initial_rotor_speed", 4)):
            v = getattr(self, name)
            if len(v) != n or not all(math.isfinite(float(a)) for a in v):
                raise ValueError(f"{name} must be {n} finite numbers, got {v!r}")
        if self.initial_q[2] < 0:
            raise ValueError(f"initial_q: z = {self.initial_q[2]} is below the ground (z >= 0)")
        if abs(self.initial_q[4]) >= math.pi / 2:
            raise ValueError("initial_q: |theta| must be below 90 deg (gimbal lock)")
        if not (math.isfinite(self.crash_impact_speed_mps) and self.crash_impact_speed_mps > 0):
            raise ValueError(f"crash_impact_speed_mps must be > 0 (m/s), got {self.crash_impact_speed_mps!r}")
        if not (math.isfinite(self.crash_tilt_rad) and 0 < self.crash_tilt_rad <= math.pi):
            raise ValueError(f"crash_tilt_rad must be in (0, pi] (rad), got {self.crash_tilt_rad!r}")

    @property
    def nominal_params(self) -> UAMParams:
        """The preset ``params`` names (what the controllers' model is built from)."""
        return preset(self.params)

    @property
    def uam_params(self) -> UAMParams:
        """The plant's own parameters: the preset with ``uncertainty`` (factors, payload) applied."""
        return plant_params(preset(self.params), self.uncertainty)

    @property
    def plant_rotors(self) -> RotorConfig:
        """The plant's own rotors: ``rotors`` with ``uncertainty``'s kf and motor time constant factors."""
        return plant_rotors(self.rotors, self.uncertainty)


# ----------------------------------------------------------------------------- compiled kernel

@njit(cache=True)
def _generalised_input(q, w, tau_j, dist, rp):
    """Generalised force (8,) of rotor speeds w (rad/s), joint torques and disturbance.

    ``rp`` = rotors.rotor_config_vector: [kf, tau_motor, omega_max, A (4x4 wrench matrix, row-major)];
    body FLU [T, tau_x, tau_y, tau_z] = A @ (kf w^2).
    """
    kf = rp[0]
    T = 0.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    for i in range(4):
        ti = kf * w[i] * w[i]
        T += rp[3 + i] * ti
        tx += rp[7 + i] * ti
        ty += rp[11 + i] * ti
        tz += rp[15 + i] * ti
    cf, sf = math.cos(q[3]), math.sin(q[3])
    ct, st = math.cos(q[4]), math.sin(q[4])
    cp, sp = math.cos(q[5]), math.sin(q[5])
    u = dist.copy()
    # world force R e_z T
    u[0] += (cp * st * cf + sp * sf) * T
    u[1] += (sp * st * cf - cp * sf) * T
    u[2] += ct * cf * T
    # u_E = W^T tau_body, W = [[1, 0, -st], [0, cf, sf ct], [0, -sf, cf ct]]
    u[3] += tx
    u[4] += cf * ty - sf * tz
    u[5] += -st * tx + sf * ct * ty + cf * ct * tz
    u[6] += tau_j[0]
    u[7] += tau_j[1]
    return u


@njit(cache=True)
def _free_accel(mid, x, tau_j, dist, p, rp):
    """Accelerations (8,) of the free 8-DOF vehicle."""
    q = x[0:8]
    dq = x[8:16]
    w = x[16:20]
    D, h = mass_and_bias(mid, q, dq, p)
    u = _generalised_input(q, w, tau_j, dist, rp)
    return solve_spd(D, u - h)


@njit(cache=True)
def _ground_accel(mid, x, tau_j, dist, p, rp):
    """Accelerations with the base held: only q1, q2 move (2x2 block of D)."""
    q = x[0:8]
    dq = x[8:16].copy()
    dq[0:6] = 0.0
    D, h = mass_and_bias(mid, q, dq, p)
    r6 = tau_j[0] + dist[6] - h[6]
    r7 = tau_j[1] + dist[7] - h[7]
    a, b, d = D[6, 6], D[6, 7], D[7, 7]
    det = a * d - b * b
    ddq = np.zeros(8)
    ddq[6] = (d * r6 - b * r7) / det
    ddq[7] = (a * r7 - b * r6) / det
    return ddq


@njit(cache=True)
def _rhs(mid, x, on_ground, w_cmd, tau_j, dist, p, rp):
    """State derivative (20,): [dq, ddq, omega_rotor']."""
    dx = np.empty(20)
    if on_ground:
        ddq = _ground_accel(mid, x, tau_j, dist, p, rp)
        dx[0:6] = 0.0
        dx[6:8] = x[14:16]
    else:
        ddq = _free_accel(mid, x, tau_j, dist, p, rp)
        dx[0:8] = x[8:16]
    dx[8:16] = ddq
    inv_tau = 1.0 / rp[1]
    for i in range(4):
        dx[16 + i] = (w_cmd[i] - x[16 + i]) * inv_tau
    return dx


@njit(cache=True)
def plant_rhs(mid, x, on_ground, w_cmd, tau_j, dist, p, rp):
    """Public compiled right-hand side (the reference integrator of the tests uses it)."""
    return _rhs(mid, x, on_ground, w_cmd, tau_j, dist, p, rp)


@njit(cache=True)
def plant_step_kernel(mid, x0, on_ground, contact, w_cmd, tau_j, dist, p, rp, dt, substeps):
    """Advance x (20,) by dt seconds in ``substeps`` RK4 sub-steps with inputs held.

    ``contact``: the ground is there (the quad); without it the body is free everywhere and
    ``on_ground`` stays as given (False for the fully actuated plant). ``dist`` is the generalised
    force added to the rotors' and the joints' (8,).
    Returns (x (20,), on_ground, ddq at the end (8,), index of the first sub-step at whose start the
    vehicle lifted off or -1, number of lift-offs, number of touchdowns).
    """
    x = x0.copy()
    h = dt / substeps
    liftoff = -1
    n_lift = 0
    n_touch = 0
    for k in range(substeps):
        if on_ground:
            a = _free_accel(mid, x, tau_j, dist, p, rp)
            if a[2] > 0.0:
                on_ground = False
                n_lift += 1
                if liftoff < 0:
                    liftoff = k
        # classical RK4 of _rhs, inputs held
        k1 = _rhs(mid, x, on_ground, w_cmd, tau_j, dist, p, rp)
        k2 = _rhs(mid, x + (0.5 * h) * k1, on_ground, w_cmd, tau_j, dist, p, rp)
        k3 = _rhs(mid, x + (0.5 * h) * k2, on_ground, w_cmd, tau_j, dist, p, rp)
        k4 = _rhs(mid, x + h * k3, on_ground, w_cmd, tau_j, dist, p, rp)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        if on_ground:
            for i in range(8, 14):
                x[i] = 0.0
        elif contact and x[2] < 0.0:
            # inelastic touchdown: on the ground, base still, levelled
            x[2] = 0.0
            x[3] = 0.0
            x[4] = 0.0
            for i in range(8, 14):
                x[i] = 0.0
            on_ground = True
            n_touch += 1
    if on_ground:
        ddq = _ground_accel(mid, x, tau_j, dist, p, rp)
    else:
        ddq = _free_accel(mid, x, tau_j, dist, p, rp)
    return x, on_ground, ddq, liftoff, n_lift, n_touch


@njit(cache=True)
def bias_disturbance(active, f, channels, phi, theta):
    """``disturbance.generalised_disturbance`` of a bias kind (``uncertainty.BIAS_KINDS``) in one
    call, the same arithmetic: the 8 channels (N, N m) times their factor ``f`` when ``active``
    (airborne for a time t > 0; zeros before), mapped to the generalised force [F_world,
    W(phi, theta)^T tau_body, tau_joint] (``frames.euler_rates_to_body_rates_matrix``, ``matvec``)."""
    c = np.zeros(8)
    if active:
        for i in range(8):
            c[i] = f * channels[i]
    return dist_mod.to_generalised(c, phi, theta)


# the disturbance kinds ``step_disturbance`` computes (the paper's case 2 and the campaigns' biases);
# the others take ``disturbance.generalised_disturbance`` in Python
DISTURBANCE_CODES = {"none": 0, "paper": 1, "bias": 2, "step": 3, "slow": 4}


@njit(cache=True)
def step_disturbance(code, t_s, phi, theta, channels, onset_s, period_s, phase_rad, sines, gusts):
    """The generalised disturbance (8,: N, N m) held over a step that starts ``t_s`` seconds after
    lift-off at roll, pitch ``phi``, ``theta`` (rad), of the kind ``DISTURBANCE_CODES`` numbers
    (code > 0), in one compiled call with ``disturbance.generalised_disturbance``'s numbers: "paper"
    (``sines``, ``gusts``: ``disturbance.PAPER_SINES``, ``PAPER_GUSTS``) or a bias kind, the 8
    ``channels`` times ``uncertainty.bias_factor`` (``onset_s``, ``period_s``, ``phase_rad``: the
    ``Bias``'s)."""
    if code == 1:
        return dist_mod.paper_kernel(t_s, phi, theta, sines, gusts)
    if not t_s > 0.0:
        f = 0.0
    elif code == 2:
        f = 1.0
    elif code == 3:
        f = 1.0 if t_s >= onset_s else 0.0
    else:
        f = 0.5 * (1.0 - math.cos(2.0 * math.pi * t_s / period_s + phase_rad))
    return bias_disturbance(t_s > 0.0, f, channels, phi, theta)


class KernelInputs(NamedTuple):
    """A quad plant's constants as its compiled step takes them: model id and vector, rotor vector,
    step (s), RK4 sub-steps, joint torque limit (N m), largest rotor speed (rad/s), the disturbance's
    ``DISTURBANCE_CODES`` code (-1: no compiled form) and ``step_disturbance``'s tables."""

    mid: int
    p: np.ndarray
    rp: np.ndarray
    dt: float
    substeps: int
    tau_lim: float
    omega_max: float
    dist_code: int
    bias_channels: np.ndarray
    bias_onset_s: float
    bias_period_s: float
    bias_phase_rad: float
    sines: np.ndarray
    gusts: np.ndarray


class LoopState(NamedTuple):
    """``Plant.loop_state``: the integrated state x (20,), on the ground, the last clean motor
    commands (4,) and joint torques (2,), the disturbance held (8,), sim time (us), first lift-off
    (us; -1: none yet) and the plant's ``KernelInputs``."""

    x: np.ndarray
    on_ground: bool
    motor: np.ndarray
    tau: np.ndarray
    dist: np.ndarray
    time_us: int
    airborne_since_us: int
    inputs: KernelInputs


N_PACKED = 42  # [x (20), ddq (8), rotor thrust (4), joint torque (2), disturbance (8)]
# no state value of a flight comes near this (m, rad, m/s, rad/s; rotor speeds ~1e3 rad/s): beyond it
# the integration has diverged
STATE_BOUND = 1e6
# the Euler angles' range: at the gimbal lock (|theta| = 90 deg) roll and yaw rates grow without bound
# (1 / cos theta: 57 times the body rates at 89 deg) and the integration diverges soon after
PITCH_LIMIT_RAD = math.radians(89.0)


@njit(cache=True)
def _step_packed(mid, x0, on_ground, contact, w_cmd, tau_j, dist, p, rp, dt, substeps):
    """``plant_step_kernel`` with its results packed in one fresh array (one allocation per step).

    Returns (packed (42,), on_ground, first lift-off sub-step or -1, n lift-offs, n touchdowns, finite).
    ``finite``: every state value finite and the step inside the model's range: pitch within
    :data:`PITCH_LIMIT_RAD` (short of the Euler angles' gimbal lock, past which the integration
    diverges to huge but finite values) and no value beyond :data:`STATE_BOUND`.
    """
    x, on_ground, ddq, liftoff, n_lift, n_touch = plant_step_kernel(
        mid, x0, on_ground, contact, w_cmd, tau_j, dist, p, rp, dt, substeps)
    out = np.empty(N_PACKED)
    finite = abs(x[4]) < PITCH_LIMIT_RAD
    for i in range(20):
        out[i] = x[i]
        if not (abs(x[i]) <= STATE_BOUND):  # NaN fails too
            finite = False
    out[20:28] = ddq
    for i in range(4):
        out[28 + i] = rp[0] * x[16 + i] * x[16 + i]
    out[32:34] = tau_j
    out[34:42] = dist
    return out, on_ground, liftoff, n_lift, n_touch, finite


@njit(cache=True)
def _clean(a, last, lo, hi):
    """Commands ``a`` with non-finite values replaced by ``last`` and the rest clipped to [lo, hi].

    Returns (clean (n,), number non-finite, number out of range).
    """
    n = a.shape[0]
    out = np.empty(n)
    n_bad = 0
    n_clip = 0
    for i in range(n):
        v = a[i]
        if not np.isfinite(v):
            out[i] = last[i]
            n_bad += 1
        elif v < lo:
            out[i] = lo
            n_clip += 1
        elif v > hi:
            out[i] = hi
            n_clip += 1
        else:
            out[i] = v
    return out, n_bad, n_clip


@njit(cache=True)
def _step_commanded(mid, x0, on_ground, motor, last_motor, tau, last_tau, tau_lim, omega_max, dist, p, rp, dt,
                    substeps):
    """One quad step from raw commands: ``_clean`` of the motor commands (0..1) and the joint torques
    (+-tau_lim), then ``_step_packed`` with them. One call per step.

    Returns (packed (N_PACKED + 4,): ``_step_packed``'s, then the clean motor commands (4); on_ground,
    lift-off sub-step or -1, n lift-offs, n touchdowns, finite, (motor non-finite, motor out of
    range, joint non-finite, joint clamped), their sum): one array, the counts as numbers (each
    array handed back costs ~0.5 us).
    """
    m, m_bad, m_clip = _clean(motor, last_motor, 0.0, 1.0)
    t, t_bad, t_clip = _clean(tau, last_tau, -tau_lim, tau_lim)
    out, on_ground, liftoff, n_lift, n_touch, finite = _step_packed(
        mid, x0, on_ground, True, m * omega_max, t, dist, p, rp, dt, substeps)
    packed = np.empty(N_PACKED + 4)
    packed[0:N_PACKED] = out
    packed[N_PACKED:] = m
    return (packed, on_ground, liftoff, n_lift, n_touch, finite, (m_bad, m_clip, t_bad, t_clip),
            m_bad + m_clip + t_bad + t_clip)


# ----------------------------------------------------------------------------- the plant

class Plant:
    """The vehicle. ``step()`` advances one ``config.step_us``; ``state`` is the current PlantState.

    Construction does no I/O (the numba kernels compile or load from cache on first import).
    """

    COUNTER_NAMES = ("steps", "motor_nonfinite", "motor_out_of_range", "joint_nonfinite",
                     "joint_torque_clamped", "commands_rejected", "liftoffs", "touchdowns",
                     "state_nonfinite", "crashes", "steps_crashed")

    def __init__(self, config: PlantConfig | None = None):
        self.config = config if config is not None else PlantConfig()
        cfg = self.config
        self._mid = model_id(cfg.model)
        self._p = cfg.uam_params.model_vector()
        rotors = cfg.plant_rotors
        self._rp = rotor_config_vector(rotors)
        self._omega_max = rotors.omega_max
        self._kf = rotors.kf
        self._dt = cfg.step_us * 1e-6
        self._step_us = cfg.step_us
        self._substeps = cfg.substeps
        self._tau_lim = cfg.joint_torque_limit
        self._dist_kind = cfg.disturbance
        self._bias = cfg.bias
        self._bias_channels = np.array(cfg.bias.channels(), dtype=float)
        b = cfg.bias
        self.kernel_inputs = KernelInputs(
            self._mid, self._p, self._rp, self._dt, self._substeps, float(self._tau_lim), float(self._omega_max),
            DISTURBANCE_CODES.get(self._dist_kind, -1), self._bias_channels, float(b.onset_s), float(b.period_s),
            float(b.phase_rad), dist_mod.PAPER_SINES, dist_mod.PAPER_GUSTS)
        if self.kernel_inputs.dist_code > 0:  # its kernel loaded (or compiled) now, not on the first airborne step
            k = self.kernel_inputs
            step_disturbance(k.dist_code, 0.0, 0.0, 0.0, k.bias_channels, k.bias_onset_s, k.bias_period_s,
                             k.bias_phase_rad, k.sines, k.gusts)
        self._crash_speed = cfg.crash_impact_speed_mps
        self._crash_cos_tilt = math.cos(cfg.crash_tilt_rad)
        self.counters: dict[str, int] = {k: 0 for k in self.COUNTER_NAMES}
        self.reset()

    def reset(self) -> PlantState:
        """Back to the configured initial state at time 0 (counters kept)."""
        cfg = self.config
        x = np.zeros(N_STATE)
        x[0:8] = cfg.initial_q
        x[8:16] = cfg.initial_dq
        x[16:20] = cfg.initial_rotor_speed
        self._on_ground = bool(x[2] == 0.0)
        if self._on_ground:
            x[8:14] = 0.0
        self._x = x
        self._time_us = 0
        self._airborne_since_us = None if self._on_ground else 0
        self._motor = np.zeros(4)
        self._tau = np.zeros(2)
        self._dist = np.zeros(8)
        self._crashed = False
        ddq = self._accel()
        self._state = self._make_state(ddq)
        return self._state

    def _accel(self) -> np.ndarray:
        """Accelerations (8,) of the current state under the held inputs."""
        dx = plant_rhs(self._mid, self._x, self._on_ground, self._motor * self._omega_max, self._tau,
                       self._dist, self._p, self._rp)
        return dx[8:16].copy()

    @property
    def state(self) -> PlantState:
        return self._state

    @property
    def time_us(self) -> int:
        return self._time_us

    @property
    def crashed(self) -> bool:
        """In the crash state (module docstring): resting on the ground, motors stopped."""
        return self._crashed

    # -- input checking: clamp / reject, count, log

    def _count(self, name: str, detail: str, k: int = 1) -> None:
        before = self.counters[name]
        n = self.counters[name] = before + k
        if before == 0 or n // 1000 != before // 1000:
            log.warning("plant: %s (%s; %d so far)", name.replace("_", " "), detail, n)

    def _as_vector(self, values, n: int, what: str):
        try:
            a = np.asarray(values, dtype=np.float64)
        except (TypeError, ValueError):
            a = None
        if a is None or a.shape != (n,):
            self._count("commands_rejected", f"{what} {values!r} are not {n} numbers; last held")
            return None
        return a

    def _count_cleaning(self, motor, tau, counts) -> None:
        """Count and log what ``_step_commanded`` replaced or clamped in the raw commands."""
        if counts[0]:
            self._count("motor_nonfinite", f"motor commands {motor.tolist()}; last value held", int(counts[0]))
        if counts[1]:
            self._count("motor_out_of_range", f"motor commands {motor.tolist()}; clamped to 0..1", int(counts[1]))
        if counts[2]:
            self._count("joint_nonfinite", f"joint torques {tau.tolist()} N m; last value held", int(counts[2]))
        if counts[3]:
            self._count("joint_torque_clamped",
                        f"joint torques {tau.tolist()} N m; clamped to +-{self._tau_lim}", int(counts[3]))

    def step(self, motor_commands=(0.0, 0.0, 0.0, 0.0), joint_torques=(0.0, 0.0)) -> PlantState:
        """Advance one step_us with ``motor_commands`` (4, 0..1, PX4 quad-X order) and
        ``joint_torques`` (2, N m) held; returns the state at the new time."""
        motor = self._as_vector(motor_commands, 4, "motor commands")
        if motor is None:  # rejected: the last (clean) commands held
            motor = self._motor
        tau = self._as_vector(joint_torques, 2, "joint torques")
        if tau is None:
            tau = self._tau
        if self._crashed:
            # commands only decide when the crash ends (all zero); non-finite ones hold the last
            self._motor = np.where(np.isfinite(motor), np.clip(motor, 0.0, 1.0), self._motor)
            return self._step_crashed()
        if self._dist_kind != "none" and self._airborne_since_us is not None:
            t_s = (self._time_us - self._airborne_since_us) * 1e-6
            k = self.kernel_inputs
            if k.dist_code > 0:  # case 2 and the campaigns' kinds: compiled, the same numbers
                self._dist = step_disturbance(k.dist_code, t_s, float(self._x[3]), float(self._x[4]), k.bias_channels,
                                              k.bias_onset_s, k.bias_period_s, k.bias_phase_rad, k.sines, k.gusts)
            else:
                self._dist = dist_mod.generalised_disturbance(self._dist_kind, t_s, self._x[0:8], self._bias)
        out, on_ground, liftoff, n_lift, n_touch, finite, counts, n_cleaned = _step_commanded(
            self._mid, self._x, self._on_ground, motor, self._motor, tau, self._tau, self._tau_lim,
            self._omega_max, self._dist, self._p, self._rp, self._dt, self._substeps)
        self._motor = out[N_PACKED:N_PACKED + 4]
        self._tau = out[32:34].copy()
        if n_cleaned:
            self._count_cleaning(motor, tau, counts)
        if not finite:
            # a NaN or inf in the integrator (in a tumble: the Euler angles' gimbal lock at
            # |theta| = 90 deg) is never propagated: the vehicle has crashed
            self._count("state_nonfinite", f"integration diverged at t = {self._time_us} us "
                        f"(theta = {self._x[4]:.3f} rad at the step's start, gimbal lock at +-pi/2)")
            return self._crash(self._x, "the integration diverged")  # where the step began
        if n_lift or n_touch:
            self.counters["liftoffs"] += n_lift
            self.counters["touchdowns"] += n_touch
            if liftoff >= 0 and self._airborne_since_us is None:
                self._airborne_since_us = self._time_us + (liftoff * self.config.step_us) // self._substeps
                log.info("plant: lift-off at t = %d us", self._airborne_since_us)
            if n_touch:
                why = self._impact(self._x)
                if why is not None:
                    return self._crash(out, why)
        self._x = out[0:20].copy()
        self._on_ground = on_ground
        self._time_us += self._step_us
        self.counters["steps"] += 1
        self._state = self._state_of_packed(out, on_ground)
        return self._state

    def _state_of_packed(self, out: np.ndarray, on_ground: bool) -> PlantState:
        """The state at the current time from a ``_step_commanded`` result ``out`` (views into it)."""
        return PlantState(self._time_us, out[0:8], out[8:16], out[20:28], out[16:20], out[28:32],
                          out[32:34], out[34:42], on_ground, self._airborne_since_us)

    # -- a compiled loop's steps (uam_sitl.paper.compiled_loop)

    def loop_state(self) -> LoopState | None:
        """What a compiled loop needs to make this plant's next steps as ``step`` makes them while a
        step is only the integration (no command cleaned, no lift-off, touchdown or divergence): the
        state to start from (copies) and ``kernel_inputs``. None while ``step`` takes more than that:
        crashed, or a disturbance kind without a compiled form (``DISTURBANCE_CODES``)."""
        k = self.kernel_inputs
        if self._crashed or k.dist_code < 0:
            return None
        since = self._airborne_since_us
        return LoopState(self._x.copy(), self._on_ground, self._motor.copy(), self._tau.copy(), self._dist.copy(),
                         self._time_us, -1 if since is None else since, k)

    def take_steps(self, n: int, out: np.ndarray, dist: np.ndarray) -> PlantState:
        """Take over after ``n`` steps that a compiled loop made from ``loop_state()`` as ``step``
        makes them: ``out`` the last step's ``_step_commanded`` result, ``dist`` the disturbance it
        held. Returns the new state."""
        self._x = out[0:20].copy()
        self._motor = out[N_PACKED:N_PACKED + 4]
        self._tau = out[32:34].copy()
        self._dist = dist.copy()
        self._time_us += n * self._step_us
        self.counters["steps"] += n
        self._state = self._state_of_packed(out, self._on_ground)
        return self._state

    # -- the crash state (module docstring, "Crash")

    def _impact(self, x) -> str | None:
        """Why a touchdown from state ``x`` (the step's start) is a crash, or None for a landing."""
        descent = -float(x[10])  # m/s, model z is up
        cos_tilt = math.cos(x[3]) * math.cos(x[4])  # body z axis . world z axis
        if descent > self._crash_speed:
            return f"ground impact at {descent:.1f} m/s (limit {self._crash_speed:g} m/s)"
        if cos_tilt < self._crash_cos_tilt:
            return (f"touchdown tilted {math.degrees(math.acos(max(-1.0, min(1.0, cos_tilt)))):.0f} deg "
                    f"(limit {math.degrees(math.acos(self._crash_cos_tilt)):.0f} deg)")
        return None

    def _crash(self, where: np.ndarray, why: str) -> PlantState:
        """Enter the crash state at ``where`` (a state: the touchdown's, or the last finite one): rest
        on the ground there, level, yaw and joint angles kept, rates zero, rotors and arm motors stopped."""
        x = np.zeros(N_STATE)
        for i in (0, 1, 5, 6, 7):  # x, y, yaw, joint angles
            v = float(where[i])
            x[i] = v if math.isfinite(v) else 0.0
        x[5] = math.remainder(x[5], 2.0 * math.pi)
        self._x = x
        self._on_ground = True
        self._crashed = True
        self.counters["crashes"] += 1
        log.error("plant: CRASH at t = %d us: %s; the vehicle rests on the ground at x %.2f, y %.2f m, "
                  "motors stopped (%d crash(es) so far)", self._time_us, why, x[0], x[1], self.counters["crashes"])
        return self._step_crashed(may_end=False)

    def _step_crashed(self, may_end: bool = True) -> PlantState:
        """A step in the crash state: the rest state held. It ends at a later step whose motor
        commands are all zero (``may_end``: this is such a later step)."""
        self._tau = np.zeros(2)
        self._dist = np.zeros(8)
        if may_end and not self._motor.any():
            self._crashed = False
            log.warning("plant: motors commanded off after the crash at t = %d us: the vehicle rests on the "
                        "ground and may fly again", self._time_us)
        self._time_us += self._step_us
        self.counters["steps"] += 1
        self.counters["steps_crashed"] += 1
        self._state = self._make_state(np.zeros(8))
        return self._state

    def _make_state(self, ddq) -> PlantState:
        x = self._x
        w = x[16:20].copy()
        return PlantState(
            time_us=self._time_us,
            q=x[0:8].copy(),
            dq=x[8:16].copy(),
            ddq=ddq,
            rotor_speed=w,
            rotor_thrust=self._kf * w * w,
            joint_torque=self._tau.copy(),
            disturbance=self._dist.copy(),
            on_ground=self._on_ground,
            airborne_since_us=self._airborne_since_us,
            crashed=self._crashed,
        )


# ----------------------------------------------------------------------------- the fully actuated plant

# Rotor constants of a body without rotors: zero thrust coefficient and wrench matrix, so the
# generalised force reaches the body only through the kernel's direct input (``dist``). The motor
# time constant only has to be positive (the rotor speeds stay 0).
_NO_ROTORS = np.concatenate(([0.0, 1.0, 0.0], np.zeros(16)))


@dataclass(frozen=True)
class FullyActuatedConfig:
    """The paper's numerical experiment's plant: every coordinate actuated, no ground.

    model, params: as ``PlantConfig`` (defaults: the ``paper`` model, the PAPER preset).
    step_us: one step (us), the generalised force held over it. substeps: RK4 sub-steps per step.
    disturbance: "none" | "paper", acting from t = 0 (the experiment starts in the air).
    initial_q, initial_dq: initial state (model frame); no ground, so any z.
    """

    model: str = "paper"
    params: str = "paper"
    step_us: int = 1_000
    substeps: int = 1
    disturbance: str = "none"
    initial_q: tuple[float, ...] = (0.0,) * 8
    initial_dq: tuple[float, ...] = (0.0,) * 8

    def __post_init__(self):
        model_id(self.model)
        preset(self.params)
        if dist_mod.check_kind(self.disturbance) not in ("none", "paper"):
            raise ValueError(f"the fully actuated experiment takes disturbance 'none' or 'paper', "
                             f"got {self.disturbance!r}")
        if not (isinstance(self.step_us, int) and self.step_us > 0):
            raise ValueError(f"step_us must be a positive integer (us), got {self.step_us!r}")
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ValueError(f"substeps must be an integer >= 1, got {self.substeps!r}")
        for name in ("initial_q", "initial_dq"):
            v = getattr(self, name)
            if len(v) != 8 or not all(math.isfinite(float(a)) for a in v):
                raise ValueError(f"{name} must be 8 finite numbers, got {v!r}")

    @property
    def uam_params(self) -> UAMParams:
        return preset(self.params)


class FullyActuatedPlant:
    """D(q) q'' + C + G = u + disturbance with the generalised force u (8,) applied directly.

    Integrated by the quad's kernel (``plant_step_kernel``: the same RK4, the same model code) with
    no rotors and no ground contact. ``step(u)`` advances one ``config.step_us`` with u held;
    ``state`` is the current PlantState (its ``joint_torque`` is u[6:8], the rotor fields are 0).
    A non-finite state (the experiment diverged) raises FloatingPointError: a numerical
    experiment stops there (the plant loop reports it as diverged). Construction does no I/O.
    """

    COUNTER_NAMES = ("steps",)

    def __init__(self, config: FullyActuatedConfig | None = None):
        self.config = config if config is not None else FullyActuatedConfig()
        cfg = self.config
        self._mid = model_id(cfg.model)
        self._p = cfg.uam_params.model_vector()
        self._dt = cfg.step_us * 1e-6
        self._zeros2 = np.zeros(2)
        self._zeros4 = np.zeros(4)
        self.counters: dict[str, int] = {k: 0 for k in self.COUNTER_NAMES}
        self.reset()

    def reset(self) -> PlantState:
        """Back to the configured initial state at time 0 (counters kept)."""
        cfg = self.config
        x = np.zeros(N_STATE)
        x[0:8] = cfg.initial_q
        x[8:16] = cfg.initial_dq
        self._x = x
        self._time_us = 0
        zeros8 = np.zeros(8)
        ddq = plant_rhs(self._mid, x, False, self._zeros4, self._zeros2, zeros8, self._p, _NO_ROTORS)[8:16].copy()
        self._state = self._make_state(x.copy(), ddq, zeros8, zeros8)
        return self._state

    @property
    def state(self) -> PlantState:
        return self._state

    @property
    def time_us(self) -> int:
        return self._time_us

    def step(self, generalised_force) -> PlantState:
        """Advance one step_us with ``generalised_force`` (8,: N on x, y, z; N m on the Euler angles
        as W^T tau_body and on the joints) held, plus the disturbance of the step's start."""
        u = np.asarray(generalised_force, dtype=np.float64)
        if u.shape != (8,):
            raise ValueError(f"generalised force must be 8 numbers, got shape {u.shape}")
        if self.config.disturbance != "none":
            dist = dist_mod.generalised_disturbance(self.config.disturbance, self._time_us * 1e-6, self._x[0:8])
            applied = u + dist
        else:
            dist = np.zeros(8)
            applied = u
        out, _on_ground, _lift, _n_lift, _n_touch, finite = _step_packed(
            self._mid, self._x, False, False, self._zeros4, self._zeros2, applied, self._p, _NO_ROTORS,
            self._dt, self.config.substeps)
        if not finite:
            raise FloatingPointError(f"fully actuated plant: the state became non-finite at t = {self._time_us} us")
        self._x = out[0:20].copy()
        self._time_us += self.config.step_us
        self.counters["steps"] += 1
        self._state = self._make_state(out, out[20:28], u, dist)
        return self._state

    def _make_state(self, x, ddq, u, dist) -> PlantState:
        return PlantState(self._time_us, x[0:8], x[8:16], ddq, self._zeros4.copy(), self._zeros4.copy(),
                          np.array(u[6:8]), dist, False, 0)

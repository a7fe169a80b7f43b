"""Controller configuration (TOML section ``[control]``) and the MAVLink parameters that map onto it.

``ControlConfig`` is a frozen dataclass; the paper's gains (Section 4) are the defaults of the loops the
paper applies them to: every generalised coordinate in the fully actuated experiment, and in the
realistic cascade the position loop and the joint loop. The cascade's attitude loop is an inner loop
that has to be several times faster than the position loop it serves, so it has gains of its own
(``att_ismc`` / ``att_pid``); see docs/CONTROL.md.

``PARAMETERS`` is the one table of the MAVLink parameters (name <= 16 characters) that map to a field
of ``ControlConfig``; the autopilot builds its parameter list from it and applies a set parameter with
``config_with_params``. Units: SI, seconds, radians.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Optional

from uam_sitl.model.rotors import RotorConfig

CONTROLLERS = ("ismc", "smc", "pid")  # index = value of parameter UAM_CTRL


@dataclass(frozen=True)
class IsmcGains:
    """ISMC gains (the SMC uses the same ones without ``k2``).

    s = k1 e + k2 int(e) + de/dt; reaching law ds/dt = -W s - Q sat(s / lam).
    k1 (1/s), k2 (1/s^2), W (1/s), Q (units of e/s^2), lam (boundary layer, units of e/s).
    """

    k1: float = 5.0
    k2: float = 0.3
    W: float = 20.0
    Q: float = 0.6
    lam: float = 0.4

    def __post_init__(self):
        for name in ("k1", "k2", "W", "Q"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0.0):
                raise ValueError(f"IsmcGains.{name} must be finite and >= 0, got {getattr(self, name)!r}")
        if not (math.isfinite(self.lam) and self.lam > 0.0):
            raise ValueError(f"IsmcGains.lam must be > 0, got {self.lam!r}")


@dataclass(frozen=True)
class PidGains:
    """PID gains, applied inertia-scaled: acc = kp e + ki int(e) + kd de/dt (1/s^2, 1/s^3, 1/s)."""

    kp: float = 35.0
    ki: float = 15.0
    kd: float = 4.5

    def __post_init__(self):
        for name in ("kp", "ki", "kd"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0.0):
                raise ValueError(f"PidGains.{name} must be finite and >= 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class ControlLimits:
    """Saturation limits of the cascade and of the integrators (anti-windup).

    max_tilt_rad:       largest roll/pitch the position loop may command (rad)
    max_accel_xy:       largest horizontal acceleration command (m/s^2)
    max_accel_z:        largest vertical acceleration command, up or down (m/s^2)
    max_joint_torque:   joint motor torque limit the joint controller respects (N m)
    integral_limit_pos: bound on |int(e)| of each position channel (m s)
    integral_limit_att: bound on |int(e)| of each attitude channel (rad s)
    integral_limit_joint: bound on |int(e)| of each joint channel (rad s)
    """

    max_tilt_rad: float = 0.6
    max_accel_xy: float = 6.0
    max_accel_z: float = 6.0
    max_joint_torque: float = 1.0
    integral_limit_pos: float = 2.0
    integral_limit_att: float = 1.0
    integral_limit_joint: float = 2.0


@dataclass(frozen=True)
class ControlConfig:
    """Everything the controllers need (TOML ``[control]``).

    controller: "ismc" | "smc" | "pid"
    ismc, pid: the paper's gains: position and joint loops of the cascade, every coordinate of the
        fully actuated experiment
    att_ismc, att_pid: attitude loop of the cascade (roll, pitch, yaw)
    joint_ismc, joint_pid: optional gains of the joint loop alone; None (default) = ``ismc``/``pid``,
        the paper's, which the ISMC_* / PID_* parameters then set for the joints too
    model, params: the controller's internal model ("paper" | "full") and parameter preset
        ("paper" | "physical"), separate from the plant's so that model mismatch can be studied
    shaping_s: minimum-jerk transition time of the setpoint path (s); 0 = raw steps
    limits: saturations and integrator bounds
    rotors: the autopilot's own idea of its rotors (geometry, thrust curve, motor time constant)
        for the allocation; the plant has its own (``uam_sitl.plant.plant.PlantConfig``)
    attitude_feedforward: 0 none, 1 the attitude target's rate (finite difference), 2 also its
        acceleration, fed to the attitude loop
    motor_lag_compensation: allocate within what the rotors reach in one step and command the speed
        that gets there (the controller's own model of its rotor speeds)
    joint_feedforward: which expected vehicle accelerations the joint controller compensates:
        "translational" (default), "full", "none" (docs/CONTROL.md says why)
    """

    controller: str = "ismc"
    ismc: IsmcGains = field(default_factory=IsmcGains)
    pid: PidGains = field(default_factory=PidGains)
    att_ismc: IsmcGains = field(default_factory=lambda: IsmcGains(k1=8.0, k2=0.3, W=25.0, Q=0.6, lam=0.4))
    att_pid: PidGains = field(default_factory=lambda: PidGains(kp=200.0, ki=15.0, kd=33.0))
    # typing.Optional, not "X | None": uam_sitl.contracts.config's loader recognises typing.Union only
    joint_ismc: Optional[IsmcGains] = None
    joint_pid: Optional[PidGains] = None
    model: str = "full"
    params: str = "physical"
    shaping_s: float = 2.0
    limits: ControlLimits = field(default_factory=ControlLimits)
    rotors: RotorConfig = field(default_factory=RotorConfig)
    attitude_feedforward: int = 1
    motor_lag_compensation: bool = True
    joint_feedforward: str = "translational"

    def __post_init__(self):
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {', '.join(CONTROLLERS)}, got {self.controller!r}")
        if self.model not in ("paper", "full"):
            raise ValueError(f"model must be 'paper' or 'full', got {self.model!r}")
        if self.params not in ("paper", "physical"):
            raise ValueError(f"params must be 'paper' or 'physical', got {self.params!r}")
        if self.joint_feedforward not in ("full", "translational", "none"):
            raise ValueError(f"joint_feedforward must be full, translational or none, got {self.joint_feedforward!r}")
        if self.attitude_feedforward not in (0, 1, 2):
            raise ValueError(f"attitude_feedforward must be 0, 1 or 2, got {self.attitude_feedforward!r}")
        if not (math.isfinite(self.shaping_s) and self.shaping_s >= 0.0):
            raise ValueError(f"shaping_s must be >= 0 s, got {self.shaping_s!r}")


def joint_gains(cfg: "ControlConfig") -> tuple[IsmcGains, PidGains]:
    """(ISMC/SMC gains, PID gains) of the joint loop: ``joint_*`` when set, else the paper's ``ismc``/``pid``."""
    return (cfg.joint_ismc or cfg.ismc, cfg.joint_pid or cfg.pid)


# --- MAVLink parameters ------------------------------------------------------------------------------

@dataclass(frozen=True)
class ParamSpec:
    """One MAVLink parameter mapped to a ``ControlConfig`` field.

    name: parameter id (<= 16 chars); path: dotted field path in ControlConfig; type: int or float;
    default/min/max: in the parameter's units (for UAM_CTRL the index into CONTROLLERS).
    """

    name: str
    path: str
    type: type
    default: float
    min: float
    max: float
    description: str


def _get(cfg, path: str):
    obj = cfg
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


_DEFAULT = ControlConfig()


def _row(name, path, typ, lo, hi, desc) -> ParamSpec:
    value = _get(_DEFAULT, path)
    default = CONTROLLERS.index(value) if path == "controller" else value
    return ParamSpec(name, path, typ, typ(default), lo, hi, desc)


PARAMETERS: tuple[ParamSpec, ...] = (
    _row("UAM_CTRL", "controller", int, 0, 2, "Controller: 0 ISMC, 1 SMC, 2 PID"),
    _row("ISMC_K1", "ismc.k1", float, 0.0, 100.0, "ISMC/SMC sliding surface gain on e (1/s), position+joints"),
    _row("ISMC_K2", "ismc.k2", float, 0.0, 100.0, "ISMC sliding surface gain on int(e) (1/s^2)"),
    _row("ISMC_W", "ismc.W", float, 0.0, 200.0, "ISMC/SMC reaching law linear gain W (1/s)"),
    _row("ISMC_Q", "ismc.Q", float, 0.0, 100.0, "ISMC/SMC reaching law switching gain Q"),
    _row("ISMC_LAMBDA", "ismc.lam", float, 0.001, 10.0, "ISMC/SMC boundary layer width lambda"),
    _row("PID_KP", "pid.kp", float, 0.0, 1000.0, "PID proportional gain (1/s^2), position+joints"),
    _row("PID_KI", "pid.ki", float, 0.0, 1000.0, "PID integral gain (1/s^3)"),
    _row("PID_KD", "pid.kd", float, 0.0, 100.0, "PID derivative gain (1/s)"),
    _row("ATT_ISMC_K1", "att_ismc.k1", float, 0.0, 200.0, "Attitude ISMC/SMC surface gain k1 (1/s)"),
    _row("ATT_ISMC_K2", "att_ismc.k2", float, 0.0, 200.0, "Attitude ISMC integral gain k2 (1/s^2)"),
    _row("ATT_ISMC_W", "att_ismc.W", float, 0.0, 400.0, "Attitude ISMC/SMC reaching gain W (1/s)"),
    _row("ATT_ISMC_Q", "att_ismc.Q", float, 0.0, 100.0, "Attitude ISMC/SMC switching gain Q"),
    _row("ATT_ISMC_LAM", "att_ismc.lam", float, 0.001, 10.0, "Attitude ISMC/SMC boundary layer lambda"),
    _row("ATT_PID_KP", "att_pid.kp", float, 0.0, 5000.0, "Attitude PID proportional gain (1/s^2)"),
    _row("ATT_PID_KI", "att_pid.ki", float, 0.0, 5000.0, "Attitude PID integral gain (1/s^3)"),
    _row("ATT_PID_KD", "att_pid.kd", float, 0.0, 200.0, "Attitude PID derivative gain (1/s)"),
    _row("UAM_TILT_MAX", "limits.max_tilt_rad", float, 0.05, 1.2, "Largest commanded roll/pitch (rad)"),
    _row("UAM_SHAPE_T", "shaping_s", float, 0.0, 10.0, "Min-jerk setpoint transition time (s), 0 = steps"),
)

PARAMETERS_BY_NAME = {p.name: p for p in PARAMETERS}


def param_values(cfg: ControlConfig) -> dict[str, float]:
    """The current value of every parameter of ``PARAMETERS`` in ``cfg``."""
    out = {}
    for p in PARAMETERS:
        v = _get(cfg, p.path)
        out[p.name] = CONTROLLERS.index(v) if p.path == "controller" else p.type(v)
    return out


def _replace_path(obj, parts: list[str], value):
    if len(parts) == 1:
        return dataclasses.replace(obj, **{parts[0]: value})
    child = getattr(obj, parts[0])
    return dataclasses.replace(obj, **{parts[0]: _replace_path(child, parts[1:], value)})


def config_with_params(cfg: ControlConfig, values: dict) -> ControlConfig:
    """A copy of ``cfg`` with the parameters ``{name: value}`` applied.

    Raises KeyError for an unknown name and ValueError for a value that is not finite, out of
    [min, max], or not an integer where the parameter is one; ``cfg`` is never changed.
    """
    out = cfg
    for name, value in values.items():
        try:
            spec = PARAMETERS_BY_NAME[name]
        except KeyError:
            raise KeyError(f"unknown control parameter {name!r}") from None
        v = float(value)
        if not math.isfinite(v):
            raise ValueError(f"{name}: value must be finite, got {value!r}")
        if v < spec.min or v > spec.max:
            raise ValueError(f"{name}: {v} outside [{spec.min}, {spec.max}]")
        if spec.type is int:
            if v != int(v):
                raise ValueError(f"{name}: integer expected, got {value!r}")
            v = int(v)
        new = CONTROLLERS[v] if spec.path == "controller" else v
        out = _replace_path(out, spec.path.split("."), new)
    return out

"""Controller configuration (TOML section ``[control]``).

``ControlConfig`` is a frozen dataclass; the paper's gains (Section 4) are the defaults of the loops the
paper applies them to: every generalised coordinate in the fully actuated experiment, and in the
realistic cascade the position loop and the joint loop. The cascade's attitude loop is an inner loop
that has to be several times faster than the position loop it serves, so it has gains of its own
(``att_ismc`` / ``att_pid``); see docs/CONTROL.md.

Which controllers exist (the built-in laws and the plug-ins) and the MAVLink parameters that map onto
this configuration are ``uam_sitl.control.registry``'s. Units: SI, seconds, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

from uam_sitl.model.rotors import RotorConfig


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

    controller: a name of ``uam_sitl.control.registry``: "ismc" | "smc" | "pid" or a plug-in's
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
    law_params: values of plug-in parameters as sorted (name, value) pairs (one not listed has its
        declared default); TOML: a table ``[control.law_params]`` of NAME = value (or a list of
        pairs). Built-in laws take their gains from the fields above.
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
    law_params: tuple = ()

    def __post_init__(self):
        from uam_sitl.control import registry  # the registry builds on this module

        if not registry.is_controller(self.controller):
            raise ValueError(f"controller must be one of {', '.join(registry.controller_names())}, "
                             f"got {self.controller!r}")
        object.__setattr__(self, "law_params", _law_param_pairs(self.law_params))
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


def _law_param_pairs(value) -> tuple[tuple[str, float], ...]:
    """``law_params`` as sorted (name, float) pairs, from a mapping or from pairs; finite values only."""
    items = value.items() if isinstance(value, dict) else value
    out = {}
    for item in items:
        try:
            name, v = item
        except (TypeError, ValueError):
            raise ValueError(f"law_params: expected (name, value) pairs, got {item!r}") from None
        if not isinstance(name, str) or isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"law_params: expected a name and a number, got {item!r}")
        if not math.isfinite(v):
            raise ValueError(f"law_params: {name} must be finite, got {v!r}")
        if name in out:
            raise ValueError(f"law_params: {name} given twice")
        out[name] = float(v)
    return tuple(sorted(out.items()))


def joint_gains(cfg: "ControlConfig") -> tuple[IsmcGains, PidGains]:
    """(ISMC/SMC gains, PID gains) of the joint loop: ``joint_*`` when set, else the paper's ``ismc``/``pid``."""
    return (cfg.joint_ismc or cfg.ismc, cfg.joint_pid or cfg.pid)

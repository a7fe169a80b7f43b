"""What the real plant has that the controllers' nominal model does not: parameter mismatch, a payload,
and the persistent disturbances (``bias``, ``step``, ``slow``). The controllers never see any of it:
these options change only the plant's ``UAMParams`` and ``RotorConfig`` (``PlantConfig.uam_params``,
``PlantConfig.plant_rotors``) and the force the plant adds; the autopilot and arm controller keep
their own configuration (``uam_sitl.control.config.ControlConfig``: model, preset, rotors).

Payload geometry (docs/MODEL.md, "Payload"): a point mass ``payload_kg`` at the tip of link 2, on the
link's axis at ``link2_tip_m(p) = 2 b`` from joint 2 (Table 1 gives link 2's centre of mass b, not
its length: a uniform link has its centre at mid-length). A rigid point mass on the link is the
link with mass, centre and inertia changed (parallel-axis theorem), so the generated dynamics hold
unchanged with

    m2' = m2 + mp,   b' = (m2 b + mp l2) / m2',   I2' = I2 + m2 (b' - b)^2 + mp (l2 - b')^2

(I2 about both transverse axes through the new centre; the axial inertia is unchanged, the point
lies on the axis). Parameter factors apply first, then the payload (on the scaled link).

Command-line options shared by ``uam-sim``, ``uam-sitl up`` and ``uam-sitl reproduce``:
``add_plant_arguments``, ``plant_options_from_args`` (-> PlantConfig fields) and ``plant_flags`` (the
inverse, what the launcher passes to ``uam-sim``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from uam_sitl.model.params import UAMParams
from uam_sitl.model.rotors import RotorConfig

# Table 1's masses, lengths and inertias (``d``, the rotor arm, also scales the plant's rotor geometry)
SCALABLE_PARAMS: tuple[str, ...] = ("m_uav", "m_link1", "m_link2", "d", "c", "b", "l1",
                                    "I_link1", "I_link2", "Ix", "Iy", "Iz")
DISTURBANCE_KINDS = ("none", "paper", "bias", "step", "slow")
BIAS_KINDS = ("bias", "step", "slow")


def _finite_tuple(value, n: int, what: str) -> tuple:
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be {n} numbers, got {value!r}") from None
    if len(out) != n or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{what} must be {n} finite numbers, got {value!r}")
    return out


@dataclass(frozen=True)
class Uncertainty:
    """What the real plant has that the controllers' nominal model does not (the controllers never see it).

    param_scale: ((UAMParams field name, factor), ...), names from SCALABLE_PARAMS, factors > 0
        (a TOML table ``NAME = factor`` is accepted and sorted by name).
    thrust_coefficient_scale: factor on the rotors' kf. motor_time_constant_scale: on tau_motor.
    payload_kg: point mass (kg) at the tip of link 2 (module docstring).
    """

    param_scale: tuple = ()
    thrust_coefficient_scale: float = 1.0
    motor_time_constant_scale: float = 1.0
    payload_kg: float = 0.0

    def __post_init__(self):
        items = self.param_scale.items() if isinstance(self.param_scale, dict) else self.param_scale
        try:
            pairs = tuple(sorted((str(k), float(v)) for k, v in items))
        except (TypeError, ValueError):
            raise ValueError(f"param_scale must be NAME=factor pairs, got {self.param_scale!r}") from None
        for name, f in pairs:
            if name not in SCALABLE_PARAMS:
                raise ValueError(f"param_scale: unknown parameter {name!r}; known: {', '.join(SCALABLE_PARAMS)}")
            if not (math.isfinite(f) and f > 0):
                raise ValueError(f"param_scale: {name} factor must be a finite number > 0, got {f!r}")
        if len({n for n, _ in pairs}) != len(pairs):
            raise ValueError(f"param_scale: a parameter is named twice in {self.param_scale!r}")
        object.__setattr__(self, "param_scale", pairs)
        for name in ("thrust_coefficient_scale", "motor_time_constant_scale"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if isinstance(self.payload_kg, bool) or not (isinstance(self.payload_kg, (int, float))
                                                     and math.isfinite(self.payload_kg) and self.payload_kg >= 0):
            raise ValueError(f"payload_kg must be a finite mass >= 0 (kg), got {self.payload_kg!r}")


@dataclass(frozen=True)
class Bias:
    """A persistent disturbance (the 'bias', 'step' and 'slow' kinds), applied from lift-off.

    force_world_n: model frame (world NWU z-up), N. torque_body_nm: body FLU, N m. joint_nm: on q1, q2, N m.
    onset_s: 'step': seconds after lift-off when it switches on (unused by 'bias' and 'slow').
    period_s, phase_rad: 'slow': the bias times (1 - cos(2 pi t / period_s + phase_rad)) / 2.
    """

    force_world_n: tuple = (0.0, 0.0, 0.0)
    torque_body_nm: tuple = (0.0, 0.0, 0.0)
    joint_nm: tuple = (0.0, 0.0)
    onset_s: float = 0.0
    period_s: float = 20.0
    phase_rad: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "force_world_n", _finite_tuple(self.force_world_n, 3, "force_world_n"))
        object.__setattr__(self, "torque_body_nm", _finite_tuple(self.torque_body_nm, 3, "torque_body_nm"))
        object.__setattr__(self, "joint_nm", _finite_tuple(self.joint_nm, 2, "joint_nm"))
        if not (math.isfinite(self.onset_s) and self.onset_s >= 0):
            raise ValueError(f"onset_s must be a finite time >= 0 (s), got {self.onset_s!r}")
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"period_s must be a finite time > 0 (s), got {self.period_s!r}")
        if not math.isfinite(self.phase_rad):
            raise ValueError(f"phase_rad must be finite, got {self.phase_rad!r}")

    def channels(self) -> tuple:
        """The 8 channel values at full size: [Fx, Fy, Fz, tau_x, tau_y, tau_z, tau_q1, tau_q2]."""
        return self.force_world_n + self.torque_body_nm + self.joint_nm


def bias_factor(kind: str, bias: Bias, t_s: float) -> float:
    """The fraction (0..1) of ``bias`` acting at ``t_s`` seconds since lift-off (0 before it)."""
    if not t_s > 0.0:
        return 0.0
    if kind == "bias":
        return 1.0
    if kind == "step":
        return 1.0 if t_s >= bias.onset_s else 0.0
    if kind == "slow":
        return 0.5 * (1.0 - math.cos(2.0 * math.pi * t_s / bias.period_s + bias.phase_rad))
    raise ValueError(f"{kind!r} is not a bias kind ({', '.join(BIAS_KINDS)})")


# ----------------------------------------------------------------------------- the plant's parameters

def link2_tip_m(p: UAMParams) -> float:
    """Joint 2 to the tip of link 2 (m): 2 b, a uniform link's length (module docstring)."""
    return 2.0 * p.b


def with_payload(p: UAMParams, payload_kg: float) -> UAMParams:
    """``p`` with a point mass ``payload_kg`` at the tip of link 2 merged into link 2 (module docstring)."""
    if payload_kg == 0.0:
        return p
    m2, b, l2 = p.m_link2, p.b, link2_tip_m(p)
    m = m2 + payload_kg
    b_new = (m2 * b + payload_kg * l2) / m
    inertia = p.I_link2 + m2 * (b_new - b) ** 2 + payload_kg * (l2 - b_new) ** 2
    return dataclasses.replace(p, m_link2=m, b=b_new, I_link2=inertia)


def plant_params(nominal: UAMParams, u: Uncertainty) -> UAMParams:
    """The real plant's parameters: ``nominal`` with each factor of ``u.param_scale``, then the payload."""
    scaled = dataclasses.replace(nominal, **{n: getattr(nominal, n) * f for n, f in u.param_scale})
    return with_payload(scaled, u.payload_kg)


def plant_rotors(nominal: RotorConfig, u: Uncertainty) -> RotorConfig:
    """The real plant's rotors: kf, tau_motor (and d, when ``param_scale`` names it) scaled."""
    d = nominal.d * dict(u.param_scale).get("d", 1.0)
    return dataclasses.replace(nominal, kf=nominal.kf * u.thrust_coefficient_scale,
                               tau_motor=nominal.tau_motor * u.motor_time_constant_scale, d=d)


# ----------------------------------------------------------------------------- command-line options

def _floats(text: str, n: int, flag: str) -> tuple:
    try:
        out = tuple(float(v) for v in str(text).split(","))
    except ValueError:
        out = ()
    if len(out) != n or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{flag}: expected {n} comma-separated numbers, got {text!r}")
    return out


def _float(text, flag: str, low: float, strict: bool) -> float:
    try:
        v = float(text)
    except (TypeError, ValueError):
        v = math.nan
    if not math.isfinite(v) or v < low or (strict and v == low):
        bound = f" {'>' if strict else '>='} {low:g}" if math.isfinite(low) else ""
        raise ValueError(f"{flag}: expected a finite number{bound}, got {text!r}")
    return v


def parse_param_scale(text: str) -> tuple:
    """``"m_uav=1.1,Iz=0.9"`` -> (("Iz", 0.9), ("m_uav", 1.1)); ValueError naming ``--param-scale``."""
    pairs = []
    for item in str(text).split(","):
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--param-scale: expected NAME=F[,NAME=F...], got {text!r}")
        pairs.append((name.strip(), _float(value, f"--param-scale {name.strip()}", 0.0, True)))
    try:
        return Uncertainty(param_scale=tuple(pairs)).param_scale
    except ValueError as exc:
        raise ValueError(f"--param-scale: {exc}") from None


def add_plant_arguments(p, *, with_disturbance: bool = True) -> None:
    """The plant's uncertainty options (module docstring); ``with_disturbance``: also ``--disturbance``."""
    if with_disturbance:
        p.add_argument("--disturbance", default=None, choices=DISTURBANCE_KINDS,
                       help="plant disturbance (default none)")
    p.add_argument("--bias-force", default=None, metavar="FX,FY,FZ", help="bias world force (N, NWU)")
    p.add_argument("--bias-torque", default=None, metavar="TX,TY,TZ", help="bias body torque (N m, FLU)")
    p.add_argument("--bias-joint", default=None, metavar="T1,T2", help="bias joint torques (N m)")
    p.add_argument("--bias-onset", default=None, metavar="S", help="'step': onset after lift-off (s)")
    p.add_argument("--bias-period", default=None, metavar="S", help="'slow': period of the variation (s)")
    p.add_argument("--bias-phase", default=None, metavar="RAD", help="'slow': phase of the variation (rad)")
    p.add_argument("--payload", default=None, metavar="KG", help="point mass at the end effector (kg)")
    p.add_argument("--param-scale", default=None, metavar="NAME=F[,NAME=F...]",
                   help=f"scale the plant's parameters ({', '.join(SCALABLE_PARAMS)})")
    p.add_argument("--kf-scale", default=None, metavar="F", help="scale the plant's rotor thrust coefficient")
    p.add_argument("--motor-tau-scale", default=None, metavar="F", help="scale the plant's motor time constant")


def plant_options_from_args(args, base: dict | None = None) -> dict:
    """PlantConfig fields (``disturbance``, ``bias``, ``uncertainty``) from the options of
    ``add_plant_arguments`` over ``base`` (a dict of the same fields, e.g. a case's); options not
    given keep ``base``. ValueError naming the flag on a bad value."""
    out = dict(base or {})
    if getattr(args, "disturbance", None) is not None:
        out["disturbance"] = args.disturbance
    bias = out.get("bias", Bias())
    changes = {}
    if args.bias_force is not None:
        changes["force_world_n"] = _floats(args.bias_force, 3, "--bias-force")
    if args.bias_torque is not None:
        changes["torque_body_nm"] = _floats(args.bias_torque, 3, "--bias-torque")
    if args.bias_joint is not None:
        changes["joint_nm"] = _floats(args.bias_joint, 2, "--bias-joint")
    if args.bias_onset is not None:
        changes["onset_s"] = _float(args.bias_onset, "--bias-onset", 0.0, False)
    if args.bias_period is not None:
        changes["period_s"] = _float(args.bias_period, "--bias-period", 0.0, True)
    if args.bias_phase is not None:
        changes["phase_rad"] = _float(args.bias_phase, "--bias-phase", -math.inf, False)
    if changes:
        out["bias"] = dataclasses.replace(bias, **changes)
    unc = out.get("uncertainty", Uncertainty())
    changes = {}
    if args.payload is not None:
        changes["payload_kg"] = _float(args.payload, "--payload", 0.0, False)
    if args.param_scale is not None:
        changes["param_scale"] = parse_param_scale(args.param_scale)
    if args.kf_scale is not None:
        changes["thrust_coefficient_scale"] = _float(args.kf_scale, "--kf-scale", 0.0, True)
    if args.motor_tau_scale is not None:
        changes["motor_time_constant_scale"] = _float(args.motor_tau_scale, "--motor-tau-scale", 0.0, True)
    if changes:
        out["uncertainty"] = dataclasses.replace(unc, **changes)
    return out


def _csv(values) -> str:
    return ",".join(repr(float(v)) for v in values)


def plant_flags(options: dict) -> list[str]:
    """The ``uam-sim`` flags that give PlantConfig fields ``options`` (``disturbance``, ``bias``,
    ``uncertainty``; the inverse of ``plant_options_from_args``; nominal values give no flag). Each is
    one ``--flag=value`` word, so a value that starts with a minus sign is not read as a flag."""
    pairs: list[tuple[str, str]] = []
    if "disturbance" in options:
        pairs.append(("--disturbance", options["disturbance"]))
    b, nb = options.get("bias", Bias()), Bias()
    for flag, attr in (("--bias-force", "force_world_n"), ("--bias-torque", "torque_body_nm"),
                       ("--bias-joint", "joint_nm")):
        if getattr(b, attr) != getattr(nb, attr):
            pairs.append((flag, _csv(getattr(b, attr))))
    for flag, attr in (("--bias-onset", "onset_s"), ("--bias-period", "period_s"), ("--bias-phase", "phase_rad")):
        if getattr(b, attr) != getattr(nb, attr):
            pairs.append((flag, repr(getattr(b, attr))))
    u, nu = options.get("uncertainty", Uncertainty()), Uncertainty()
    if u.payload_kg != nu.payload_kg:
        pairs.append(("--payload", repr(u.payload_kg)))
    if u.param_scale:
        pairs.append(("--param-scale", ",".join(f"{n}={f!r}" for n, f in u.param_scale)))
    if u.thrust_coefficient_scale != 1.0:
        pairs.append(("--kf-scale", repr(u.thrust_coefficient_scale)))
    if u.motor_time_constant_scale != 1.0:
        pairs.append(("--motor-tau-scale", repr(u.motor_time_constant_scale)))
    return [f"{flag}={value}" for flag, value in pairs]


def parse_plant_flags(flags) -> dict:
    """PlantConfig fields of a list of ``uam-sim`` plant flags (``plant_flags``' output); ValueError
    naming the flag on a bad or unknown one."""
    import argparse

    p = argparse.ArgumentParser(add_help=False, exit_on_error=False)
    add_plant_arguments(p)
    try:
        args, unknown = p.parse_known_args([str(f) for f in flags])
    except argparse.ArgumentError as exc:
        raise ValueError(str(exc)) from None
    if unknown:
        raise ValueError(f"not a plant option: {' '.join(unknown)}")
    return plant_options_from_args(args)

"""The one registry of controllers: every law the stack can fly, its ``UAM_CTRL`` index, its MAVLink
parameters and the factories of its flight law and its joint law.

- Built-in laws (``laws.py``): 0 ``ismc``, 1 ``smc``, 2 ``pid`` (the paper's gains), 3
  ``pid-matched`` (the PID with the ISMC's equivalent linear gains, derived from the ISMC gains in
  force: it has no parameters of its own, docs/CONTROL.md says why); their gains are fields of
  ``ControlConfig`` (``ismc``, ``pid``, ``att_ismc``, ``att_pid``, ``joint_*``).
- Plug-ins: every entry point of the group ``uam_sitl.controllers`` (``importlib.metadata``) whose
  object is a ``protocol.ControllerPlugin`` (or a callable that returns one), with the indices 4, 5, ...
  in the order of their names; their parameter values live in ``ControlConfig.law_params``. A plug-in
  that fails to import, declares itself wrongly, takes a name or a parameter name already taken, or
  whose factories do not build a working law (checked once, with the declared defaults) is reported
  in one log line and skipped.

Everything that needs the list asks here: ``ControlConfig``'s check of ``controller``, the
``--controller`` choices of every command, the autopilot's parameter table, the tables' column order.

The MAVLink control parameters (``parameters()``; ids <= 16 characters): ``UAM_CTRL`` (the index),
the built-in gains and the cascade's limits (each mapped onto a ``ControlConfig`` field by a dotted
path), then each plug-in's own. ``param_values(cfg)`` reads them from a configuration,
``config_with_params(cfg, values)`` applies a set. What is physically meaningless is declared here
once: ``ParamSpec.positive`` (the gains a law needs > 0) and ``BUILTIN_RELATIONS`` (conditions
among related gains: the ISMC's reaching gains not both 0, the PID's Routh condition); the
autopilot's parameter store and ``config_with_params`` refuse both.

The plug-ins are looked up once per process, on the first question that needs them; a built-in name
needs none, so building a built-in law never loads a plug-in.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.metadata
import logging
import math
import threading
from dataclasses import dataclass
from types import MappingProxyType
from typing import Callable, Iterable, Mapping

import numpy as np

from uam_sitl.control.config import ControlConfig, IsmcGains, PidGains, joint_gains
from uam_sitl.control.protocol import FLIGHT_AXES, JOINT_CHANNELS, ControlLaw, ControllerPlugin

log = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "uam_sitl.controllers"
BUILTIN_CONTROLLERS = ("ismc", "smc", "pid", "pid-matched")  # UAM_CTRL 0, 1, 2, 3
AXES = (*FLIGHT_AXES, "joint")  # the axis groups a law is built for


@dataclass(frozen=True)
class ParamSpec:
    """One MAVLink control parameter.

    name: parameter id (<= 16 chars); path: dotted ``ControlConfig`` field (None for a plug-in's
    parameter, held in ``ControlConfig.law_params``); type: int or float; default/min/max: in
    ``unit`` (for UAM_CTRL the controller's index); description: one line; positive: the law needs
    a value > 0 (0 is refused although ``min`` is 0: the loop would lose its restoring term).
    """

    name: str
    path: str | None
    type: type
    default: float
    min: float
    max: float
    description: str
    unit: str = ""
    positive: bool = False


@dataclass(frozen=True)
class ControllerEntry:
    """A controller of the registry: its name, ``UAM_CTRL`` index, one-line description, its own
    parameters, where it comes from ("built-in" or the entry point and its distribution) and, for a
    plug-in, the ``ControllerPlugin``."""

    name: str
    index: int
    description: str
    params: tuple[ParamSpec, ...]
    source: str
    plugin: ControllerPlugin | None = None

    @property
    def builtin(self) -> bool:
        return self.plugin is None


# --- the built-in laws --------------------------------------------------------------------------------

def _get(cfg, path: str):
    obj = cfg
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def _replace_path(obj, parts: list[str], value):
    if len(parts) == 1:
        return dataclasses.replace(obj, **{parts[0]: value})
    child = getattr(obj, parts[0])
    return dataclasses.replace(obj, **{parts[0]: _replace_path(child, parts[1:], value)})


# name, ControlConfig path, type, min, max, unit, description (the default is ControlConfig()'s)
_BUILTIN_ROWS = (
    ("ISMC_K1", "ismc.k1", float, 0.0, 100.0, "1/s", "ISMC/SMC sliding surface gain on e (1/s), position+joints"),
    ("ISMC_K2", "ismc.k2", float, 0.0, 100.0, "1/s^2", "ISMC sliding surface gain on int(e) (1/s^2)"),
    ("ISMC_W", "ismc.W", float, 0.0, 200.0, "1/s", "ISMC/SMC reaching law linear gain W (1/s)"),
    ("ISMC_Q", "ismc.Q", float, 0.0, 100.0, "e/s^2", "ISMC/SMC reaching law switching gain Q"),
    ("ISMC_LAMBDA", "ismc.lam", float, 0.001, 10.0, "e/s", "ISMC/SMC boundary layer width lambda"),
    ("PID_KP", "pid.kp", float, 0.0, 1000.0, "1/s^2", "PID proportional gain (1/s^2), position+joints"),
    ("PID_KI", "pid.ki", float, 0.0, 1000.0, "1/s^3", "PID integral gain (1/s^3)"),
    ("PID_KD", "pid.kd", float, 0.0, 100.0, "1/s", "PID derivative gain (1/s)"),
    ("ATT_ISMC_K1", "att_ismc.k1", float, 0.0, 200.0, "1/s", "Attitude ISMC/SMC surface gain k1 (1/s)"),
    ("ATT_ISMC_K2", "att_ismc.k2", float, 0.0, 200.0, "1/s^2", "Attitude ISMC integral gain k2 (1/s^2)"),
    ("ATT_ISMC_W", "att_ismc.W", float, 0.0, 400.0, "1/s", "Attitude ISMC/SMC reaching gain W (1/s)"),
    ("ATT_ISMC_Q", "att_ismc.Q", float, 0.0, 100.0, "rad/s^2", "Attitude ISMC/SMC switching gain Q"),
    ("ATT_ISMC_LAM", "att_ismc.lam", float, 0.001, 10.0, "rad/s", "Attitude ISMC/SMC boundary layer lambda"),
    ("ATT_PID_KP", "att_pid.kp", float, 0.0, 5000.0, "1/s^2", "Attitude PID proportional gain (1/s^2)"),
    ("ATT_PID_KI", "att_pid.ki", float, 0.0, 5000.0, "1/s^3", "Attitude PID integral gain (1/s^3)"),
    ("ATT_PID_KD", "att_pid.kd", float, 0.0, 200.0, "1/s", "Attitude PID derivative gain (1/s)"),
    ("UAM_TILT_MAX", "limits.max_tilt_rad", float, 0.05, 1.2, "rad", "Largest commanded roll/pitch (rad)"),
    ("UAM_SHAPE_T", "shaping_s", float, 0.0, 10.0, "s", "Min-jerk setpoint transition time (s), 0 = steps"),
)
# Gains without which a law has no restoring term: the ISMC/SMC surface slope k1 (s = k1 e + de
# with k1 = 0 never brings e back), the PID's kp and kd (without kd the PID on a double integrator
# has no damping, without kp no stiffness).
_POSITIVE_GAINS = frozenset({"ISMC_K1", "PID_KP", "PID_KD", "ATT_ISMC_K1", "ATT_PID_KP", "ATT_PID_KD"})


@dataclass(frozen=True)
class ParamRelation:
    """A condition on several parameters together: ``holds(values)`` (values by name) must be
    true; ``why`` says what breaks when it is not (one line)."""

    names: tuple[str, ...]
    holds: Callable[[Mapping[str, float]], bool]
    why: str


def _reaching(w: str, q: str) -> ParamRelation:
    # ds/dt = -W s - Q sat(s / lam): with W = Q = 0 nothing drives the sliding variable s to 0
    return ParamRelation((w, q), lambda v: v[w] + v[q] > 0.0,
                         f"{w} and {q} are both 0: nothing drives the sliding variable to 0")


def _routh(kp: str, ki: str, kd: str) -> ParamRelation:
    # the PID on a double integrator has the characteristic polynomial s^3 + kd s^2 + kp s + ki,
    # Hurwitz iff kd kp > ki (Routh)
    return ParamRelation((kp, ki, kd), lambda v: v[kd] * v[kp] > v[ki],
                         f"{kd} * {kp} must exceed {ki} (else the PID loop is unstable)")


# Conditions among the built-in parameters, checked on every change of one of their names.
BUILTIN_RELATIONS: tuple[ParamRelation, ...] = (
    _reaching("ISMC_W", "ISMC_Q"), _reaching("ATT_ISMC_W", "ATT_ISMC_Q"),
    _routh("PID_KP", "PID_KI", "PID_KD"), _routh("ATT_PID_KP", "ATT_PID_KI", "ATT_PID_KD"),
)

_BUILTIN_LAWS = {  # name -> (description, its own parameters)
    "ismc": ("integral sliding mode, the paper's law (Section 3)",
             ("ISMC_K1", "ISMC_K2", "ISMC_W", "ISMC_Q", "ISMC_LAMBDA",
              "ATT_ISMC_K1", "ATT_ISMC_K2", "ATT_ISMC_W", "ATT_ISMC_Q", "ATT_ISMC_LAM")),
    "smc": ("sliding mode without the integral term (ISMC's gains but k2)",
            ("ISMC_K1", "ISMC_W", "ISMC_Q", "ISMC_LAMBDA", "ATT_ISMC_K1", "ATT_ISMC_W", "ATT_ISMC_Q", "ATT_ISMC_LAM")),
    "pid": ("PID on the commanded acceleration (inertia-scaled), the paper's gains",
            ("PID_KP", "PID_KI", "PID_KD", "ATT_PID_KP", "ATT_PID_KI", "ATT_PID_KD")),
    "pid-matched": ("PID with the ISMC's equivalent linear gains inside its boundary layer (from ISMC_*)",
                    ("ISMC_K1", "ISMC_K2", "ISMC_W", "ISMC_Q", "ISMC_LAMBDA",
                     "ATT_ISMC_K1", "ATT_ISMC_K2", "ATT_ISMC_W", "ATT_ISMC_Q", "ATT_ISMC_LAM")),
}


@functools.lru_cache(maxsize=1)
def _builtin_specs() -> tuple[ParamSpec, ...]:
    """The built-in rows with their defaults (those of ``ControlConfig()``), without UAM_CTRL."""
    default = ControlConfig()
    return tuple(ParamSpec(name, path, typ, typ(_get(default, path)), lo, hi, desc, unit, name in _POSITIVE_GAINS)
                 for name, path, typ, lo, hi, unit, desc in _BUILTIN_ROWS)


def value_problem(spec: ParamSpec, value: float) -> str | None:
    """Why ``value`` is physically meaningless for ``spec`` on its own (None when it is not): a gain
    the law needs > 0 that is not. Range, type and finiteness are the callers' range checks."""
    if spec.positive and not value > 0.0:
        return f"{spec.name} must be > 0 (the law needs it), got {value:g}"
    return None


def relation_problem(values: Mapping[str, float], changed: Iterable[str]) -> str | None:
    """Why ``values`` (by name) break a :data:`BUILTIN_RELATIONS` condition that involves one of the
    ``changed`` names (None when none is broken); conditions whose names are not all in ``values``
    are skipped."""
    changed = set(changed)
    for rel in BUILTIN_RELATIONS:
        if changed.intersection(rel.names) and all(n in values for n in rel.names) and not rel.holds(values):
            return rel.why
    return None


def _builtin_gains(cfg: ControlConfig, axes: str) -> tuple[IsmcGains, PidGains]:
    """(ISMC/SMC gains, PID gains) of the axis group ``axes`` (``AXES``)."""
    if axes == "attitude":
        return cfg.att_ismc, cfg.att_pid
    if axes == "joint":
        return joint_gains(cfg)
    return cfg.ismc, cfg.pid  # position; full: the paper's gains on every coordinate


def _builtin_law(cfg: ControlConfig, axes: str, n: int, integral_limit: float) -> ControlLaw:
    from uam_sitl.control.laws import make_law

    return make_law(cfg.controller, *_builtin_gains(cfg, axes), n, integral_limit)


def _builtin_retune(law, cfg: ControlConfig, axes: str) -> None:
    from uam_sitl.control.laws import law_gains

    law.set_gains(law_gains(cfg.controller, *_builtin_gains(cfg, axes)))


# --- checking a plug-in ---------------------------------------------------------------------------------

def _check_law(law, n: int, what: str) -> None:
    if not isinstance(law, ControlLaw):
        missing = [m for m in ("reset", "accel", "set_params", "integral_limit", "last_clipped")
                   if not hasattr(law, m)]
        raise TypeError(f"{what} returned {type(law).__name__}, not a ControlLaw (missing {', '.join(missing)})")
    z = np.zeros(n)
    law.reset()
    v = np.asarray(law.accel(z, z, z, 0.01), dtype=float)
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{what}: accel of zero error gave {v!r}, not {n} finite numbers")
    law.reset()


def check_plugin(plugin: ControllerPlugin) -> None:
    """Raise if ``plugin``'s factories do not build, with its declared defaults, a ``ControlLaw`` for
    every axis group that answers a zero error with finite numbers."""
    values = MappingProxyType({p.name: float(p.default) for p in plugin.params})
    for axes, n in FLIGHT_AXES.items():
        law = plugin.flight_law(axes, n, values, 1.0)
        _check_law(law, n, f"flight_law({axes!r}, {n})")
        law.set_params(values)
    law = plugin.joint_law(JOINT_CHANNELS, values, 1.0)
    _check_law(law, JOINT_CHANNELS, f"joint_law({JOINT_CHANNELS})")
    law.set_params(values)


def _one_line(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"


# --- the registry -----------------------------------------------------------------------------------------

class Registry:
    """The built-in controllers and the plug-ins given (``(ControllerPlugin, source)`` pairs; a bad
    one is skipped and described in ``problems``). Immutable once built; no I/O."""

    def __init__(self, plugins: Iterable[tuple[ControllerPlugin, str]] = (), problems: Iterable[str] = ()):
        self.problems: tuple[str, ...]
        problems = list(problems)
        builtin_specs = _builtin_specs()
        spec_by_name = {s.name: s for s in builtin_specs}
        entries = [ControllerEntry(name, i, _BUILTIN_LAWS[name][0],
                                   tuple(spec_by_name[p] for p in _BUILTIN_LAWS[name][1]), "built-in")
                   for i, name in enumerate(BUILTIN_CONTROLLERS)]
        taken_params = {"UAM_CTRL", *spec_by_name}
        for plugin, source in sorted(plugins, key=lambda ps: (str(getattr(ps[0], "name", "")), ps[1])):
            try:
                if not isinstance(plugin, ControllerPlugin):
                    raise TypeError(f"not a ControllerPlugin: {plugin!r}")
                if plugin.name in {e.name for e in entries} or plugin.name == "all":
                    raise ValueError(f"controller name {plugin.name!r} is already taken")
                clash = [p.name for p in plugin.params if p.name in taken_params]
                if clash:
                    raise ValueError(f"parameter name(s) already taken: {', '.join(clash)}")
                check_plugin(plugin)
            except Exception as exc:  # noqa: BLE001 - foreign code: any failure skips the plug-in
                problems.append(f"{getattr(plugin, 'name', '?')} ({source}): {_one_line(exc)}")
                continue
            specs = tuple(ParamSpec(p.name, None, float, float(p.default), float(p.min), float(p.max),
                                    p.description, p.unit) for p in plugin.params)
            taken_params.update(s.name for s in specs)
            entries.append(ControllerEntry(plugin.name, len(entries), plugin.description, specs, source, plugin))
        self.entries: tuple[ControllerEntry, ...] = tuple(entries)
        self.problems = tuple(problems)
        self._by_name = {e.name: e for e in self.entries}
        labels = ", ".join(f"{e.index} {e.name.upper()}" for e in self.entries)
        uam_ctrl = ParamSpec("UAM_CTRL", "controller", int, 0, 0, len(self.entries) - 1,
                             f"Controller: {labels}", "")
        self._params = (uam_ctrl, *builtin_specs, *(s for e in self.entries if not e.builtin for s in e.params))
        self._param_by_name = {s.name: s for s in self._params}

    @classmethod
    def from_entry_points(cls, group: str = ENTRY_POINT_GROUP) -> "Registry":
        """The built-ins and every plug-in of the entry-point ``group`` that loads."""
        plugins, problems = [], []
        try:
            found = importlib.metadata.entry_points(group=group)
        except Exception as exc:  # noqa: BLE001 - broken metadata on sys.path must not stop a process
            return cls((), [f"entry points of {group}: {_one_line(exc)}"])
        for ep in found:
            dist = getattr(ep, "dist", None)
            source = ep.value + (f" from {dist.name} {dist.version}" if dist is not None else "")
            try:
                obj = ep.load()
                if not isinstance(obj, ControllerPlugin) and callable(obj):
                    obj = obj()
            except Exception as exc:  # noqa: BLE001 - an import error skips the plug-in
                problems.append(f"{ep.name} ({source}): {_one_line(exc)}")
                continue
            plugins.append((obj, source))
        return cls(plugins, problems)

    # --- questions ---------------------------------------------------------------------------------------
    def names(self) -> tuple[str, ...]:
        """Every controller's name, in ``UAM_CTRL`` order."""
        return tuple(e.name for e in self.entries)

    def entry(self, name: str) -> ControllerEntry:
        try:
            return self._by_name[name]
        except KeyError:
            raise ValueError(f"unknown controller {name!r} ({', '.join(self.names())})") from None

    def index(self, name: str) -> int:
        """The ``UAM_CTRL`` value of ``name``."""
        return self.entry(name).index

    def parameters(self) -> tuple[ParamSpec, ...]:
        """The MAVLink control parameters (module docstring), in the order the autopilot lists them."""
        return self._params

    def param_spec(self, name: str) -> ParamSpec:
        """KeyError for an unknown name."""
        try:
            return self._param_by_name[name]
        except KeyError:
            raise KeyError(f"unknown control parameter {name!r}") from None

    def law_param_values(self, cfg: ControlConfig, name: str | None = None) -> Mapping[str, float]:
        """{parameter: value} of plug-in ``name``'s parameters (default: ``cfg.controller``'s) in
        ``cfg``: ``cfg.law_params`` over the declared defaults. ValueError for a value in
        ``law_params`` that no plug-in declares or that is outside its range."""
        entry = self.entry(cfg.controller if name is None else name)
        given = dict(cfg.law_params)
        for pname, v in given.items():
            spec = self._param_by_name.get(pname)
            if spec is None or spec.path is not None:
                raise ValueError(f"law_params: {pname} is no plug-in's parameter")
            if not spec.min <= v <= spec.max:
                raise ValueError(f"law_params: {pname} = {v:g} outside [{spec.min:g}, {spec.max:g}]")
        return MappingProxyType({s.name: given.get(s.name, s.default) for s in entry.params})

    def param_values(self, cfg: ControlConfig) -> dict[str, float]:
        """The current value of every parameter of :meth:`parameters` in ``cfg``."""
        given = dict(cfg.law_params)
        out = {}
        for s in self._params:
            if s.name == "UAM_CTRL":
                out[s.name] = self.index(cfg.controller)
            elif s.path is None:
                out[s.name] = given.get(s.name, s.default)
            else:
                out[s.name] = s.type(_get(cfg, s.path))
        return out

    def config_with_params(self, cfg: ControlConfig, values: dict) -> ControlConfig:
        """A copy of ``cfg`` with the parameters ``{name: value}`` applied.

        Raises KeyError for an unknown name and ValueError for a value that is not finite, out of
        [min, max], not an integer where the parameter is one, a gain the law needs > 0 that is not
        (:func:`value_problem`) or a result that breaks a :data:`BUILTIN_RELATIONS` condition among
        the names given; ``cfg`` is never changed.
        """
        out = cfg
        for name, value in values.items():
            spec = self.param_spec(name)
            v = float(value)
            if not math.isfinite(v):
                raise ValueError(f"{name}: value must be finite, got {value!r}")
            if v < spec.min or v > spec.max:
                raise ValueError(f"{name}: {v} outside [{spec.min}, {spec.max}]")
            if spec.type is int:
                if v != int(v):
                    raise ValueError(f"{name}: integer expected, got {value!r}")
                v = int(v)
            why = value_problem(spec, v)
            if why is not None:
                raise ValueError(why)
            if spec.name == "UAM_CTRL":
                out = dataclasses.replace(out, controller=self.entries[v].name)
            elif spec.path is None:
                out = dataclasses.replace(out, law_params={**dict(out.law_params), name: v})
            else:
                out = _replace_path(out, spec.path.split("."), v)
        why = relation_problem(self.param_values(out), values)
        if why is not None:
            raise ValueError(why)
        return out

    # --- laws ----------------------------------------------------------------------------------------------
    def make_law(self, cfg: ControlConfig, axes: str, n: int, integral_limit: float) -> ControlLaw:
        """The law of ``cfg.controller`` for the axis group ``axes`` (``AXES``) over ``n`` channels."""
        if axes not in AXES:
            raise ValueError(f"axes must be one of {', '.join(AXES)}, got {axes!r}")
        entry = self.entry(cfg.controller)
        if entry.builtin:
            return _builtin_law(cfg, axes, n, integral_limit)
        values = self.law_param_values(cfg)
        if axes == "joint":
            return entry.plugin.joint_law(n, values, integral_limit)
        return entry.plugin.flight_law(axes, n, values, integral_limit)

    def retune(self, law: ControlLaw, cfg: ControlConfig, axes: str) -> None:
        """Give ``law`` (built by :meth:`make_law` for ``cfg.controller`` and ``axes``) the gains of
        ``cfg``, keeping its state."""
        if self.entry(cfg.controller).builtin:
            _builtin_retune(law, cfg, axes)
        else:
            law.set_params(self.law_param_values(cfg))


# --- the process's registry ---------------------------------------------------------------------------------

_lock = threading.Lock()
_default: Registry | None = None


def default_registry() -> Registry:
    """This process's registry (built-ins and installed plug-ins), looked up on the first call; each
    skipped plug-in is logged once, in one line."""
    global _default
    with _lock:
        if _default is None:
            reg = Registry.from_entry_points()
            for problem in reg.problems:
                log.warning("controller plug-in skipped: %s", problem)
            _default = reg
        return _default


def _builtin_only(cfg: ControlConfig) -> bool:
    return cfg.controller in BUILTIN_CONTROLLERS


def is_controller(name: str) -> bool:
    """Whether ``name`` is a controller (a built-in name is known without looking up plug-ins)."""
    return name in BUILTIN_CONTROLLERS or name in default_registry().names()


def controller_names() -> tuple[str, ...]:
    return default_registry().names()


def index_of(name: str) -> int:
    """``UAM_CTRL`` of controller ``name`` (ValueError when unknown)."""
    if name in BUILTIN_CONTROLLERS:
        return BUILTIN_CONTROLLERS.index(name)
    return default_registry().index(name)


def parameters() -> tuple[ParamSpec, ...]:
    return default_registry().parameters()


def param_values(cfg: ControlConfig) -> dict[str, float]:
    return default_registry().param_values(cfg)


def config_with_params(cfg: ControlConfig, values: dict) -> ControlConfig:
    return default_registry().config_with_params(cfg, values)


def make_law(cfg: ControlConfig, axes: str, n: int, integral_limit: float = math.inf) -> ControlLaw:
    """``Registry.make_law`` of the process's registry (a built-in needs no plug-in lookup)."""
    if _builtin_only(cfg) and axes in AXES:
        return _builtin_law(cfg, axes, n, integral_limit)
    return default_registry().make_law(cfg, axes, n, integral_limit)


def retune(law: ControlLaw, cfg: ControlConfig, axes: str) -> None:
    """``Registry.retune`` of the process's registry."""
    if _builtin_only(cfg):
        _builtin_retune(law, cfg, axes)
    else:
        default_registry().retune(law, cfg, axes)

"""What a control law is to the controllers, and how a plug-in declares one.

The flight cascade (``cascade.FlightController``) applies one law per axis group: the position loop
on [x, y, z] and the attitude loop on [phi, theta, psi]; the fully actuated experiment
(``cascade.FullyActuatedController``) one law on all eight generalised coordinates; the joint
controller (``joint.JointController``) one law on [q1, q2]. Each law is a :class:`ControlLaw`: from
the tracking error of its n channels (state and reference, e = ref - actual, model frame) and its
parameters it gives the commanded acceleration v of each channel; the caller turns v into forces
with its internal model (computed torque, tau = D v + C + G), so a law need not know the vehicle.

A plug-in is a :class:`ControllerPlugin`: a name, its parameters (:class:`Param`, exposed over
MAVLink by the autopilot) and two factories, one for the flight law and one for the joint law. It
is found through the entry-point group ``uam_sitl.controllers`` (``uam_sitl.control.registry``).
The built-in ISMC, SMC and PID (``laws.py``) are laws of this protocol too.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Protocol, runtime_checkable

import numpy as np

# Axis groups a flight law is built for, with their channel count n.
FLIGHT_AXES = {"position": 3, "attitude": 3, "full": 8}
JOINT_CHANNELS = 2

_PARAM_NAME = re.compile(r"^[A-Z][A-Z0-9_]{0,15}$")
_CONTROLLER_NAME = re.compile(r"^[a-z][a-z0-9_]{0,15}$")


@runtime_checkable
class ControlLaw(Protocol):
    """A law over n independent channels (one instance per axis group; it holds its own state).

    Attributes the callers read or write: ``integral_limit`` (bound on the law's integral state,
    in channel units x s; a law without one may ignore it) and ``last_clipped`` ((n,) bool: which
    channels' last output was cut, by ``limit`` or by the caller, e.g. the joint torque limit; a law
    with integral state should not integrate further into a clipped output).
    """

    integral_limit: float
    last_clipped: np.ndarray

    def reset(self) -> None:
        """Forget the integral state and the memory of the last output."""

    def accel(self, e, de, dd_ref, dt: float, limit=None, freeze=None) -> np.ndarray:
        """Commanded acceleration v (n,) of each channel.

        e, de: error and its rate (ref - actual; m, rad and per second); dd_ref: the reference's
        acceleration (feed-forward); dt: time since the last call (s). limit: None, a scalar or an
        (n,) bound on |v|, to be respected (clip and remember in ``last_clipped``). freeze: None or
        (n,) bool from the caller (a saturation further down the chain): those channels should not
        integrate an error of the sign of their own output.
        """

    def set_params(self, params: Any) -> None:
        """New parameters in flight, keeping the integral state. ``params`` is what the factory got:
        for a plug-in the mapping {parameter name: value}; for the built-ins their gains."""


@dataclass(frozen=True)
class Param:
    """One parameter of a plug-in law, exposed over MAVLink as a REAL32 parameter.

    name: MAVLink id, 1-16 characters of A-Z, 0-9, _ (start with the law's own prefix so that
    names do not clash); default, min, max: in ``unit``; description: one line.
    """

    name: str
    default: float
    min: float
    max: float
    unit: str = ""
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _PARAM_NAME.match(self.name):
            raise ValueError(f"parameter name {self.name!r}: 1-16 characters A-Z, 0-9, _, starting with a letter")
        for field_name in ("default", "min", "max"):
            v = getattr(self, field_name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"parameter {self.name}: {field_name} must be a finite number, got {v!r}")
        if not self.min <= self.default <= self.max:
            raise ValueError(f"parameter {self.name}: default {self.default} outside [{self.min}, {self.max}]")


FlightLawFactory = Callable[[str, int, Mapping[str, float], float], ControlLaw]
JointLawFactory = Callable[[int, Mapping[str, float], float], ControlLaw]


@dataclass(frozen=True)
class ControllerPlugin:
    """A controller from outside the package, as its entry point gives it.

    name: what ``--controller`` takes (1-16 characters a-z, 0-9, _); params: its parameters;
    flight_law(axes, n, params, integral_limit) -> ControlLaw for ``axes`` in ``FLIGHT_AXES``
    ("position", "attitude", "full"); joint_law(n, params, integral_limit) -> ControlLaw for the
    arm's joints. ``params`` is a read-only mapping {name: value} of every declared parameter.
    description: one line for ``uam-sitl controllers``.
    """

    name: str
    params: tuple[Param, ...]
    flight_law: FlightLawFactory
    joint_law: JointLawFactory
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _CONTROLLER_NAME.match(self.name):
            raise ValueError(f"controller name {self.name!r}: 1-16 characters a-z, 0-9, _, starting with a letter")
        object.__setattr__(self, "params", tuple(self.params))
        for p in self.params:
            if not isinstance(p, Param):
                raise ValueError(f"controller {self.name}: params must be Param objects, got {p!r}")
        names = [p.name for p in self.params]
        if len(set(names)) != len(names):
            raise ValueError(f"controller {self.name}: duplicate parameter names")
        if not (callable(self.flight_law) and callable(self.joint_law)):
            raise ValueError(f"controller {self.name}: flight_law and joint_law must be callables")

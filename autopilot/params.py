"""The parameter store: definitions, checked sets, and persistence in the instance's state directory.

Definitions are the controller registry's ``uam_sitl.control.registry.parameters()`` (controller
choice, the built-in gains, every installed plug-in's parameters) plus the autopilot's own (:data:`AUTOPILOT_PARAMETERS`, PX4 names and meanings where PX4 has
them). Each parameter is INT32 or REAL32 (MAVLink MAV_PARAM_TYPE) with a range.

``set`` refuses unknown names, read-only parameters, wrong types (a fraction for an INT32), NaN/inf and
out-of-range values: it then returns the value in force and the reason, and nothing changes.
Accepted values are written to ``params.json`` (only values that differ from the defaults) atomically
(temporary file + ``os.replace``) on every accepted set; ``load()`` reads it at start. A corrupt file
is logged and kept aside as ``params.json.bad``, and the defaults are used.

Where the file lives: ``--state-dir DIR``, by default ``$XDG_STATE_HOME/uam-sitl/instance-I/``
(``~/.local/state/uam-sitl/instance-I/params.json`` when XDG_STATE_HOME is unset), see
:func:`default_state_dir`.
"""

from __future__ import annotations

import json
import logging
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

from uam_sitl.contracts.mav import mavlink

from uam_sitl.control import registry

log = logging.getLogger(__name__)

PARAM_INT32 = mavlink.MAV_PARAM_TYPE_INT32
PARAM_REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
PARAMS_FILE = "params.json"
FILE_VERSION = 1
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1


@dataclass(frozen=True)
class ParamDef:
    """One parameter: id (<= 16 chars), MAV_PARAM_TYPE (INT32/REAL32), default, [min, max], read-only."""

    name: str
    param_type: int
    default: float
    min: float
    max: float
    description: str = ""
    readonly: bool = False

    def __post_init__(self) -> None:
        if not 0 < len(self.name) <= 16:
            raise ValueError(f"parameter id {self.name!r} must have 1..16 characters")
        if self.param_type not in (PARAM_INT32, PARAM_REAL32):
            raise ValueError(f"{self.name}: type must be INT32 or REAL32")
        if not self.min <= self.default <= self.max:
            raise ValueError(f"{self.name}: default {self.default} outside [{self.min}, {self.max}]")


def _int(name, default, lo, hi, desc, readonly=False) -> ParamDef:
    return ParamDef(name, PARAM_INT32, int(default), lo, hi, desc, readonly)


def _real(name, default, lo, hi, desc) -> ParamDef:
    return ParamDef(name, PARAM_REAL32, float(default), lo, hi, desc)


# The autopilot's own parameters (PX4 names; NAV_DLL_ACT uses PX4's numbering 0 none, 1 hold, 2 RTL, 3 land).
AUTOPILOT_PARAMETERS: tuple[ParamDef, ...] = (
    _int("MAV_SYS_ID", 1, 1, 254, "MAVLink system id (instance + 1; read-only)", readonly=True),
    _real("MIS_TAKEOFF_ALT", 2.5, 0.3, 100.0, "Takeoff altitude above home (m) when a takeoff gives none"),
    _real("COM_OF_LOSS_T", 1.0, 0.1, 60.0, "Offboard setpoint loss timeout (s, sim time) -> hold"),
    _real("COM_DL_LOSS_T", 10.0, 1.0, 300.0, "GCS heartbeat loss timeout (s, wall time) -> NAV_DLL_ACT"),
    _int("NAV_DLL_ACT", 0, 0, 3, "GCS link loss action: 0 none, 1 hold, 2 return (RTL), 3 land (PX4 numbering)"),
    _real("COM_DISARM_LAND", 2.0, -1.0, 20.0, "Auto-disarm this long (s, sim time) after landing; < 0 never"),
    _real("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, "Auto-disarm (s, sim time) after arming without takeoff; <= 0 never"),
    _real("RTL_RETURN_ALT", 3.0, 0.5, 100.0, "RTL return altitude above home (m)"),
    _real("NAV_ACC_RAD", 2.0, 0.05, 200.0, "Default waypoint acceptance radius (m) when an item gives 0"),
    _int("GF_ACTION", 2, 0, 5, "Geofence breach action: 0 none, 1 warning, 2 hold, 3 return, 4 terminate "
         "(flown as land), 5 land (PX4 numbering)"),
    _real("ARM_Q1_MIN", -math.pi / 2, -math.pi, math.pi, "Joint 1 angle at DO_SET_ACTUATOR -1 (rad)"),
    _real("ARM_Q1_MAX", math.pi / 2, -math.pi, math.pi, "Joint 1 angle at DO_SET_ACTUATOR +1 (rad)"),
    _real("ARM_Q2_MIN", -math.pi / 2, -math.pi, math.pi, "Joint 2 angle at DO_SET_ACTUATOR -1 (rad)"),
    _real("ARM_Q2_MAX", math.pi / 2, -math.pi, math.pi, "Joint 2 angle at DO_SET_ACTUATOR +1 (rad)"),
    # the failure detector (autopilot/commander/failure_detector.py): a crash -> "crash detected", disarm
    _real("FD_FAIL_R", 60.0, 0.0, 180.0, "Roll beyond this (deg) for FD_FAIL_R_TTRI is a crash; 0 check off"),
    _real("FD_FAIL_P", 60.0, 0.0, 180.0, "Pitch beyond this (deg) for FD_FAIL_P_TTRI is a crash; 0 check off"),
    _real("FD_FAIL_R_TTRI", 0.3, 0.02, 5.0, "Roll failure trigger time (s, sim time)"),
    _real("FD_FAIL_P_TTRI", 0.3, 0.02, 5.0, "Pitch failure trigger time (s, sim time)"),
    _real("UAM_FD_IMP_SPD", 3.0, 0.0, 50.0, "Velocity lost within one step (m/s) that is an impact (crash); 0 off"),
)


def _joint_range_check(name: str, value: float, values: dict) -> str | None:
    """ARM_Qn_MIN must stay below ARM_Qn_MAX (DO_SET_ACTUATOR maps -1..1 onto [min, max])."""
    for j in ("1", "2"):
        lo, hi = f"ARM_Q{j}_MIN", f"ARM_Q{j}_MAX"
        if name == lo and hi in values and not value < values[hi]:
            return f"{lo} must be below {hi} ({values[hi]:g})"
        if name == hi and lo in values and not value > values[lo]:
            return f"{hi} must be above {lo} ({values[lo]:g})"
    return None


def control_param_defs() -> tuple[ParamDef, ...]:
    """The registry's control parameters as ParamDefs (int fields -> INT32, float -> REAL32)."""
    out = []
    for spec in registry.parameters():
        ptype = PARAM_INT32 if spec.type is int else PARAM_REAL32
        out.append(ParamDef(spec.name, ptype, spec.type(spec.default), spec.min, spec.max, spec.description))
    return tuple(out)


def default_definitions(sysid: int = 1) -> tuple[ParamDef, ...]:
    """Control parameters + the autopilot's own, with MAV_SYS_ID set to ``sysid``."""
    own = tuple(ParamDef(d.name, d.param_type, sysid, d.min, d.max, d.description, d.readonly)
                if d.name == "MAV_SYS_ID" else d for d in AUTOPILOT_PARAMETERS)
    return control_param_defs() + own


def default_state_dir(instance: int, env: dict | None = None) -> Path:
    """``$XDG_STATE_HOME/uam-sitl/instance-I`` (``~/.local/state/...`` without XDG_STATE_HOME)."""
    env = os.environ if env is None else env
    base = env.get("XDG_STATE_HOME") or os.path.join(os.path.expanduser("~"), ".local", "state")
    return Path(base) / "uam-sitl" / f"instance-{instance}"


def float32(value: float) -> float:
    """``value`` rounded to IEEE float32, as PARAM_VALUE carries REAL32 parameters."""
    import struct

    return struct.unpack("<f", struct.pack("<f", value))[0]


class ParamStore:
    """Parameter values by name, in definition order (index = position in PARAM_VALUE lists).

    ``path``: the JSON file (``<state dir>/params.json``) or None for no persistence. No I/O in the
    constructor: call :meth:`load` to read the file.
    """

    def __init__(self, definitions: Iterable[ParamDef] | None = None, path: str | os.PathLike | None = None):
        defs = tuple(default_definitions() if definitions is None else definitions)
        names = [d.name for d in defs]
        if len(set(names)) != len(names):
            raise ValueError("duplicate parameter names")
        self._defs = {d.name: d for d in defs}
        self._order = names
        self._values: dict[str, float] = {d.name: self._canonical(d, d.default) for d in defs}
        self.path = Path(path) if path is not None else None
        self.counters = {"set_accepted": 0, "set_refused": 0, "save_errors": 0, "load_errors": 0}
        self._listeners: list[Callable[[str, float], None]] = []
        self._validators: list[Callable[[str, float, dict], str | None]] = [_joint_range_check]

    @classmethod
    def for_instance(cls, instance: int, state_dir: str | os.PathLike | None = None) -> "ParamStore":
        """The autopilot's store of ``instance`` (MAV_SYS_ID = instance + 1) with its file in
        ``state_dir`` (default :func:`default_state_dir`). Call :meth:`load` afterwards."""
        sdir = Path(state_dir) if state_dir is not None else default_state_dir(instance)
        return cls(default_definitions(instance + 1), sdir / PARAMS_FILE)

    # --- read ---------------------------------------------------------------------------------------
    @property
    def count(self) -> int:
        return len(self._order)

    def names(self) -> list[str]:
        return list(self._order)

    def __contains__(self, name: str) -> bool:
        return name in self._defs

    def definition(self, name: str) -> ParamDef:
        return self._defs[name]

    def get(self, name: str) -> float:
        """Value of ``name`` (int for INT32, float for REAL32); KeyError when unknown."""
        return self._values[name]

    def param_type(self, name: str) -> int:
        return self._defs[name].param_type

    def index(self, name: str) -> int:
        return self._order.index(name)

    def name_at(self, index: int) -> str:
        """Parameter id at ``index`` (IndexError when out of range)."""
        if not 0 <= index < len(self._order):
            raise IndexError(f"parameter index {index} outside 0..{len(self._order) - 1}")
        return self._order[index]

    def values(self) -> dict[str, float]:
        return dict(self._values)

    def is_default(self, name: str) -> bool:
        """Whether ``name`` holds its default value (as stored, i.e. float32-rounded for REAL32)."""
        d = self._defs[name]
        return self._values[name] == self._canonical(d, d.default)

    def add_validator(self, fn: Callable[[str, float, dict], str | None]) -> None:
        """Also refuse a set when ``fn(name, value, current_values)`` returns a reason (cross-checks)."""
        self._validators.append(fn)

    def add_listener(self, fn: Callable[[str, float], None]) -> None:
        """Call ``fn(name, value)`` after every accepted change."""
        self._listeners.append(fn)

    # --- write --------------------------------------------------------------------------------------
    @staticmethod
    def _canonical(d: ParamDef, value: float) -> float:
        return int(value) if d.param_type == PARAM_INT32 else float32(float(value))

    def check(self, name: str, value, *, cross: bool = True) -> str | None:
        """Why ``value`` cannot be set for ``name`` (None when it can); ``cross``: with the cross-checks."""
        d = self._defs.get(name)
        if d is None:
            return f"unknown parameter {name!r}"
        if d.readonly:
            return f"{name} is read-only"
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"{name}: not a number: {value!r}"
        v = float(value)
        if not math.isfinite(v):
            return f"{name}: value must be finite, got {value!r}"
        if d.param_type == PARAM_INT32 and v != int(v):
            return f"{name} is an integer, got {value!r}"
        tol = 1e-6 * max(1.0, abs(d.max), abs(d.min)) if d.param_type == PARAM_REAL32 else 0.0
        if v < d.min - tol or v > d.max + tol:
            return f"{name}: {v:g} outside [{d.min:g}, {d.max:g}]"
        for fn in self._validators if cross else ():
            why = fn(name, v, self._values)
            if why is not None:
                return why
        return None

    def set(self, name: str, value) -> tuple[bool, float | None, str | None]:
        """Set ``name``; returns (accepted, value now in force, reason when refused).

        The value in force is None only for an unknown name."""
        reason = self.check(name, value)
        if reason is not None:
            self.counters["set_refused"] += 1
            log.warning("parameter set refused: %s", reason)
            return False, self._values.get(name), reason
        d = self._defs[name]
        v = float(value)
        v = min(max(v, d.min), d.max)
        new = self._canonical(d, v)
        changed = new != self._values[name]
        self._values[name] = new
        self.counters["set_accepted"] += 1
        if changed:
            self.save()
            for fn in list(self._listeners):
                fn(name, new)
        return True, new, None

    def set_many(self, values: dict) -> None:
        """Apply ``{name: value}`` without saving or listeners (used by load); bad entries are logged
        and skipped, and entries that fail a cross-check against the others fall back to defaults."""
        applied = []
        for name, value in values.items():
            reason = self.check(name, value, cross=False)
            if reason is not None:
                self.counters["load_errors"] += 1
                log.warning("%s: ignoring stored value: %s", self.path, reason)
                continue
            self._values[name] = self._canonical(self._defs[name], value)
            applied.append(name)
        for name in applied:
            others = {n: v for n, v in self._values.items() if n != name}
            for fn in self._validators:
                why = fn(name, self._values[name], others)
                if why is not None:
                    self.counters["load_errors"] += 1
                    log.warning("%s: ignoring stored value: %s", self.path, why)
                    d = self._defs[name]
                    self._values[name] = self._canonical(d, d.default)
                    break

    # --- persistence ----------------------------------------------------------------------------------
    def load(self) -> bool:
        """Read the parameter file if there is one; True when values were loaded.

        A file that is not valid JSON of this schema is renamed ``params.json.bad`` and the defaults
        stay; unknown names or bad values in it are skipped one by one (logged, counted)."""
        if self.path is None or not self.path.exists():
            return False
        try:
            data = json.loads(self.path.read_text())
            if not isinstance(data, dict) or data.get("version") != FILE_VERSION or not isinstance(
                    data.get("values"), dict):
                raise ValueError("not a uam-sitl parameter file of version %d" % FILE_VERSION)
        except (OSError, ValueError) as exc:  # JSONDecodeError is a ValueError
            self.counters["load_errors"] += 1
            bad = self.path.with_name(self.path.name + ".bad")
            log.error("parameter file %s is unusable (%s): defaults used, file kept as %s", self.path, exc, bad)
            try:
                os.replace(self.path, bad)
            except OSError as exc2:
                log.error("could not move %s aside: %s", self.path, exc2)
            return False
        self.set_many(data["values"])
        log.info("loaded %d parameter(s) from %s", len(data["values"]), self.path)
        return True

    def save(self) -> bool:
        """Write the values that differ from their defaults, atomically. False (logged) on error."""
        if self.path is None:
            return False
        changed = {n: v for n, v in self._values.items() if not self._defs[n].readonly and not self.is_default(n)}
        text = json.dumps({"version": FILE_VERSION, "values": changed}, indent=1, sort_keys=True)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=".params.", dir=self.path.parent)
            try:
                with os.fdopen(fd, "w") as fh:
                    fh.write(text)
                    fh.flush()
                    os.fsync(fh.fileno())
                os.replace(tmp, self.path)
            except BaseException:
                if os.path.exists(tmp):
                    os.unlink(tmp)
                raise
        except OSError as exc:
            self.counters["save_errors"] += 1
            log.error("could not write parameter file %s: %s", self.path, exc)
            return False
        return True

"""The parameter store: definitions, checked sets, and persistence in the instance's state directory.

Definitions are the controller registry's ``uam_sitl.control.registry.parameters()`` (controller
choice, the built-in gains, every installed plug-in's parameters) plus the autopilot's own (:data:`AUTOPILOT_PARAMETERS`, PX4 names and meanings where PX4 has
them). Each parameter is INT32 or REAL32 (MAVLink MAV_PARAM_TYPE) with a range.

``set`` refuses unknown names, read-only parameters, wrong types (a fraction for an INT32), NaN/inf,
out-of-range values and physically meaningless ones (a gain the law needs > 0 that is not, a
condition among related parameters broken: the registry's ``ParamSpec.positive`` and
``BUILTIN_RELATIONS``, and ``ARM_Qn_MIN`` < ``ARM_Qn_MAX`` here): it then returns the value in force
and the reason, and nothing changes.

Accepted values are written to ``params.json`` (only values that differ from the defaults) atomically
(temporary file + fsync + ``os.replace``). Without a writer each accepted change is written at once;
with :meth:`ParamStore.start_writer` (the autopilot process) a thread writes them coalesced, at most
once per ``SAVE_INTERVAL_WALL_S`` of wall time, and :meth:`ParamStore.close` writes what is pending,
so a flood of PARAM_SETs never waits for the disk in the lockstep loop.

``load()`` reads the file at start. A file that cannot be decoded (not a regular file, larger than
``MAX_FILE_BYTES``, not UTF-8, not JSON, nested too deep, not this schema, a value that is not a
number) is one error line: it is moved aside as ``params.json.bad`` (``.bad-1``, ``.bad-2``, ... when that exists) and
the defaults are used (:attr:`ParamStore.load_error`). Unknown names and refused values in a file
that decodes are skipped one by one (:attr:`ParamStore.load_skipped`); the values that differ from
the defaults after loading are :attr:`ParamStore.carried_over` (a reused state directory says so).

Where the file lives: ``--state-dir DIR``, by default ``$XDG_STATE_HOME/uam-sitl/instance-I/``
(``~/.local/state/uam-sitl/instance-I/params.json`` when XDG_STATE_HOME is unset), see
:func:`default_state_dir`.
"""

from __future__ import annotations

import json
import logging
import math
import os
import stat
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

from uam_sitl.contracts.logutil import LimitedLog
from uam_sitl.contracts.mav import mavlink

from uam_sitl.control import registry

log = logging.getLogger(__name__)
_save_errors = LimitedLog(log, first=5, every=100, level=logging.ERROR)  # a full disk retries every write

PARAM_INT32 = mavlink.MAV_PARAM_TYPE_INT32
PARAM_REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
PARAMS_FILE = "params.json"
FILE_VERSION = 1
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1
MAX_FILE_BYTES = 64 * 1024  # a file of every parameter changed is ~2 kB: a larger one is not ours
SAVE_INTERVAL_WALL_S = 0.5  # with a writer: at most one write (and fsync) per this much wall time
MAX_ASIDE_FILES = 100  # params.json.bad, .bad-1 .. .bad-99; the last is reused beyond


@dataclass(frozen=True)
class ParamDef:
    """One parameter: id (<= 16 chars), MAV_PARAM_TYPE (INT32/REAL32), default, [min, max], read-only,
    positive (a value <= 0 is refused: the control law needs it > 0)."""

    name: str
    param_type: int
    default: float
    min: float
    max: float
    description: str = ""
    readonly: bool = False
    positive: bool = False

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
    # 6 m/s: what the plant itself counts as a crash (PlantConfig.crash_impact_speed_mps); a harder
    # touchdown the vehicle survives is not reported as one
    _real("UAM_FD_IMP_SPD", 6.0, 0.0, 50.0, "Velocity lost within one step (m/s) that is an impact (crash); 0 off"),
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
        out.append(ParamDef(spec.name, ptype, spec.type(spec.default), spec.min, spec.max, spec.description,
                            positive=spec.positive))
    return tuple(out)


def _control_relations_check(name: str, value: float, values: dict) -> str | None:
    """The registry's conditions among related control parameters, with ``name`` set to ``value``."""
    return registry.relation_problem({**values, name: value}, (name,))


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
        self.counters = {"set_accepted": 0, "set_refused": 0, "save_errors": 0, "load_errors": 0, "saves": 0}
        self._listeners: list[Callable[[str, float], None]] = []
        self._validators: list[Callable[[str, float, dict], str | None]] = [_joint_range_check,
                                                                            _control_relations_check]
        self._lock = threading.Lock()  # values vs the writer thread's snapshot
        self._writer: _Writer | None = None
        self.load_error: str | None = None  # why the file was moved aside (one line), None when it was not
        self.load_skipped: list[str] = []  # why entries of a decoded file were skipped
        self.carried_over: dict[str, float] = {}  # non-default values read from the file
        # grows with every change of a value (set, set_many, load): what depends on values caches on it
        self.revision = 0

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
        if d.positive and not v > 0.0:
            return f"{name} must be > 0 (the law needs it), got {v:g}"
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
        with self._lock:
            self._values[name] = new
        self.counters["set_accepted"] += 1
        if changed:
            self.revision += 1
            if self._writer is not None:
                self._writer.request()
            else:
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
                self.load_skipped.append(reason)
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
                    self.load_skipped.append(why)
                    log.warning("%s: ignoring stored value: %s", self.path, why)
                    d = self._defs[name]
                    self._values[name] = self._canonical(d, d.default)
                    break
        self.revision += 1

    # --- persistence ----------------------------------------------------------------------------------
    def load(self) -> bool:
        """Read the parameter file if there is one; True when values were loaded.

        A file that does not decode (module docstring) is moved aside, :attr:`load_error` says why
        in one line, and the defaults stay; unknown names or refused values in a file that decodes
        are skipped one by one (logged, counted, :attr:`load_skipped`)."""
        if self.path is None or not self.path.exists():
            return False
        try:
            data = decode_file(self.path)
        except ValueError as exc:
            self.counters["load_errors"] += 1
            self.load_error = f"{self.path.name} unusable ({exc}): defaults used, moved to {self._move_aside()}"
            log.error("parameter file %s", self.load_error)
            return False
        self.set_many(data)
        self.carried_over = {n: self._values[n] for n in self._order
                             if not self._defs[n].readonly and not self.is_default(n)}
        log.info("loaded %d parameter(s) from %s", len(data), self.path)
        return True

    def _move_aside(self) -> str:
        """Rename the file to the first free ``params.json.bad[-n]``; the new name (or why not)."""
        names = [self.path.name + ".bad"] + [f"{self.path.name}.bad-{n}" for n in range(1, MAX_ASIDE_FILES)]
        target = next((self.path.with_name(n) for n in names if not self.path.with_name(n).exists()),
                      self.path.with_name(names[-1]))
        try:
            os.replace(self.path, target)
        except OSError as exc:
            log.error("could not move %s aside: %s", self.path, exc)
            return f"not moved: {exc.strerror or exc}"
        return target.name

    def save(self) -> bool:
        """Write the values that differ from their defaults, atomically. False (logged) on error."""
        if self.path is None:
            return False
        with self._lock:
            changed = {n: v for n, v in self._values.items()
                       if not self._defs[n].readonly and not self.is_default(n)}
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
            _save_errors.so_far(self.counters["save_errors"], "could not write parameter file %s: %s", self.path, exc)
            return False
        self.counters["saves"] += 1
        return True

    def start_writer(self, interval_s: float = SAVE_INTERVAL_WALL_S) -> None:
        """From now on accepted changes are written by a thread, coalesced, at most once per
        ``interval_s`` (wall); :meth:`close` writes what is pending. No-op without a file."""
        if self.path is not None and self._writer is None:
            self._writer = _Writer(self.save, interval_s)
            self._writer.start()

    def close(self, timeout_s: float = 5.0) -> None:
        """Write pending changes now and stop the writer thread (changes are then written at once)."""
        writer, self._writer = self._writer, None
        if writer is None:
            return
        if not writer.close(timeout_s):
            log.error("parameter writer did not finish within %.1f s; writing here", timeout_s)
            self.save()
        elif writer.pending:
            self.save()  # its last write failed: one more try


def decode_file(path: Path) -> dict:
    """``{name: number}`` of a parameter file; ValueError with a one-line reason when it does not
    decode: not a regular file, larger than ``MAX_FILE_BYTES``, unreadable, not UTF-8, not JSON, nested too deep, not
    this schema, or a value that is not a number."""
    try:
        # O_NONBLOCK: a FIFO put in its place must not block the start; only a regular file is read
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
        with os.fdopen(fd, "rb") as fh:
            if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
                raise ValueError("not a regular file")
            raw = fh.read(MAX_FILE_BYTES + 1)  # never more than the limit, whatever the file's size
    except OSError as exc:
        raise ValueError(f"cannot read: {exc.strerror or exc}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ValueError(f"larger than {MAX_FILE_BYTES} bytes")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"not UTF-8 (byte {exc.start})") from None
    try:
        data = json.loads(text)
    except RecursionError:
        raise ValueError("nested too deeply") from None
    except ValueError as exc:  # JSONDecodeError
        raise ValueError(f"not JSON: {' '.join(str(exc).split())}") from None
    if not isinstance(data, dict) or data.get("version") != FILE_VERSION or not isinstance(data.get("values"), dict):
        raise ValueError(f"not a uam-sitl parameter file of version {FILE_VERSION}")
    values = data["values"]
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"value of {name[:20]!r} is a {type(value).__name__}, not a number")
    return values


class _Writer:
    """Calls ``write()`` from a daemon thread after :meth:`request`, at most once per ``interval_s``
    of wall time (requests meanwhile coalesce into the next write; a failed write, ``write()``
    False, is retried after the interval); :meth:`close` writes what is pending without waiting."""

    def __init__(self, write: Callable[[], bool], interval_s: float) -> None:
        self._write = write
        self._interval_s = float(interval_s)
        self._cond = threading.Condition()
        self._dirty = False
        self._closing = False
        self._thread = threading.Thread(target=self._run, name="param-writer", daemon=True)

    def start(self) -> None:
        self._thread.start()

    @property
    def pending(self) -> bool:
        """A change not written yet (after close: the last write failed)."""
        return self._dirty

    def request(self) -> None:
        with self._cond:
            self._dirty = True
            self._cond.notify()

    def _run(self) -> None:
        last = -math.inf
        while True:
            with self._cond:
                while not self._dirty and not self._closing:
                    self._cond.wait()
                if not self._dirty:
                    return  # closing with nothing pending
                wait = last + self._interval_s - time.monotonic()
                if wait > 0 and not self._closing:
                    self._cond.wait(wait)  # more requests coalesce; close() cuts the wait short
                    continue
                self._dirty = False
            if not self._write():
                with self._cond:
                    self._dirty = True  # retried after the interval (a full disk may empty)
                if self._closing:
                    return  # close() then writes once more from its caller
            last = time.monotonic()

    def close(self, timeout_s: float) -> bool:
        """Write what is pending and stop; False when the thread did not finish in ``timeout_s``."""
        with self._cond:
            self._closing = True
            self._cond.notify()
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

"""Live 3-D view and recording of flights with Rerun (the optional extra ``view``: ``pip install -e '.[view]'``).

A pure *listener*: it turns the MAVLink telemetry a ground station receives into Rerun entities on the
sim-time timeline ``sim_time`` (from the messages' ``time_boot_ms``/``time_usec``). It sends nothing to
the lockstep path: ``uam-gcs paper --view/--record`` hands it the messages the ground station's link
already receives (:class:`FlightLogger` is one more listener of ``ground_station.link.VehicleLink``);
``uam-sitl up --view/--record`` runs a :class:`TelemetryWatcher` that joins each autopilot's GCS link
as a second ground station would (docs/INTERFACES.md, "Ports": its own UDP port, HEARTBEATs to the
autopilot's GCS-link port 18570 + i; it changes no stream rate).

Entities, for a vehicle (or flight) named ``N`` (``uam_<S>`` for system id S, ``case<C>_<ctrl>`` in
``uam-gcs paper``). Frames: ``world`` is world NED (x north, y east, z down, metres), declared as
Rerun's FRD view coordinates; ``world/N`` carries the vehicle's pose (translation NED, rotation
body FRD -> NED), so its children are in body FRD:

- ``world/N``: Transform3D (LOCAL_POSITION_NED + ATTITUDE_QUATERNION)
- ``world/N/body``: the airframe (static): a box and the rotor arms (model ``d``)
- ``world/N/arm``: the arm's links in body FRD, :func:`arm_points_body` (joint 1, joint 2, link-2
  centre of mass; model ``l1`` and ``b``; NAMED_VALUE_FLOAT q1, q2)
- ``world/N_target``, ``world/N_reference``: the raw position target (POSITION_TARGET_LOCAL_NED) and
  the shaped reference (:class:`LiveShaper`) as points in world NED
- ``N/position/{x,y,z}``, ``N/attitude/{roll,pitch,yaw}``, ``N/target/{x,y,z,yaw}``,
  ``N/reference/{x,y,z,yaw}``, ``N/joints/{q1,q2,q1_ref,q2_ref}``, ``N/error/{x,y,z,yaw,q1,q2}``
  (measured minus reference), ``N/motors/{m1..m4}`` (0..1, SERVO_OUTPUT_RAW) as Scalars; ``N/status``
  the STATUSTEXTs as a TextLog. Units: metres, radians, motor command 0..1.

rerun is imported only here and only when a view or recording is asked for (:func:`require_rerun`);
the rest of the project runs without it.
"""

from __future__ import annotations

import logging
import math
import os
import select
import shutil
import socket
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uam_sitl.contracts import frames
from uam_sitl.contracts.mav import GCS_SYSID, PWM_MAX_US, PWM_MIN_US, mavlink
from uam_sitl.contracts.signing import new_signing_mavlink
from uam_sitl.control.shaping import min_jerk
from uam_sitl.model.params import preset
from uam_sitl.model.rotors import RotorConfig, rotor_positions

log = logging.getLogger("gcs.view")

VIEW_EXTRA_HINT = "--view needs the view extra: pip install -e '.[view]'"
APPLICATION_ID = "uam-sitl"
TIMELINE = "sim_time"  # Rerun duration timeline: the vehicle's sim time since its boot
VIEW_COMPID = mavlink.MAV_COMP_ID_USER1  # the watcher's MAVLink component (system GCS_SYSID)
HEARTBEAT_PERIOD_WALL_S = 1.0  # the watcher's HEARTBEAT: keeps it a live peer of the autopilot's link
SHAPE_PARAM = "UAM_SHAPE_T"  # the autopilot's minimum-jerk time (s) of the shaped reference


class ViewUnavailable(RuntimeError):
    """No view to be had: rerun-sdk is not installed (the message is :data:`VIEW_EXTRA_HINT`) or its
    viewer cannot be started; the message says which."""


def require_rerun():
    """The ``rerun`` module, or :class:`ViewUnavailable` when the view extra is not installed."""
    try:
        import rerun
    except ImportError as exc:
        raise ViewUnavailable(VIEW_EXTRA_HINT) from exc
    return rerun


# --- geometry (pure) -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Geometry:
    """What the view draws, in metres: l1 link-1 length (joint 1 to joint 2), b joint 2 to the link-2
    centre of mass, d body centre to each rotor axis (``uam_sitl.model.params``)."""

    l1: float
    b: float
    d: float

    @classmethod
    def from_preset(cls, name: str = "physical") -> "Geometry":
        p = preset(name)
        return cls(l1=p.l1, b=p.b, d=p.d)


def arm_points_body(q1: float, q2: float, l1: float, b: float) -> np.ndarray:
    """(3, 3) joint 1, joint 2 and the link-2 centre of mass in body FRD (m).

    The arm hangs below the body origin in the body x-z plane, joints about body y (docs/MODEL.md,
    "Frames"): in the model's FLU r2 = [l1 sin q1 + b sin(q1+q2), 0, -l1 cos q1 - b cos(q1+q2)];
    FRD flips y and z, so q1 = q2 = 0 hangs straight down (+z) and q1 > 0 swings it forward (+x)."""
    a1, a12 = q1, q1 + q2
    joint2 = np.array([l1 * math.sin(a1), 0.0, l1 * math.cos(a1)])
    end = joint2 + np.array([b * math.sin(a12), 0.0, b * math.cos(a12)])
    return np.vstack([np.zeros(3), joint2, end])


def arm_points_ned(position_ned, euler_ned, q1: float, q2: float, l1: float, b: float) -> np.ndarray:
    """(3, 3) the arm's points of :func:`arm_points_body` in world NED (m), for the vehicle at
    ``position_ned`` (m) with attitude ``euler_ned`` = [roll, pitch, yaw] (rad, NED/FRD, ZYX)."""
    r = frames.rotation_zyx(*(float(a) for a in euler_ned))  # body FRD -> world NED
    return np.asarray(position_ned, dtype=float) + arm_points_body(q1, q2, l1, b) @ r.T


def rotor_points_body(d: float) -> np.ndarray:
    """(4, 3) rotor hubs in body FRD (m), PX4 order: ``uam_sitl.model.rotors.rotor_positions`` (FLU)
    at arm length ``d``, mirrored."""
    flu = rotor_positions(RotorConfig(d=d))
    return np.column_stack([flu[:, 0], -flu[:, 1], np.zeros(len(flu))])


def motor_commands(msg) -> list[float]:
    """The four motor commands (0..1) of a SERVO_OUTPUT_RAW (PWM us, PX4 order)."""
    raw = (msg.servo1_raw, msg.servo2_raw, msg.servo3_raw, msg.servo4_raw)
    return [(float(v) - PWM_MIN_US) / (PWM_MAX_US - PWM_MIN_US) for v in raw]


class LiveShaper:
    """The vehicle's shaped reference of one channel, recomputed from the raw targets as they arrive.

    A minimum-jerk move over ``shaping_s`` from where the reference is when the target changes (the
    rest-to-rest move of ``uam_sitl.control.shaping.min_jerk``, as ``ground_station.recorder`` recomputes
    it; the paper's steps are further apart than UAM_SHAPE_T, so each move starts at rest). The switch
    time is the stamp of the first target message showing the new value (at most one stream period
    late). Constructor does no I/O."""

    def __init__(self) -> None:
        self.level: float | None = None  # where the running move started
        self.target: float | None = None
        self.start_us = 0

    def set_target(self, time_us: int, target: float, shaping_s: float, initial: float) -> None:
        """The raw target at sim time ``time_us``; ``initial``: the measured value, used for the first one."""
        if self.target is None:
            self.level, self.target, self.start_us = initial, target, time_us
        elif target != self.target:
            self.level = self.sample(time_us, shaping_s)
            self.target, self.start_us = target, time_us

    def sample(self, time_us: int, shaping_s: float) -> float | None:
        """The reference at sim time ``time_us`` (None before the first target)."""
        if self.target is None:
            return None
        return min_jerk(self.level, self.target, shaping_s, (time_us - self.start_us) * 1e-6)[0]


def _name(raw) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]


# --- logging ---------------------------------------------------------------------------------------------
FLUSH_WALL_S = 0.25  # buffered samples go out at least this often (wall time): the live view's lag


class FlightLogger:
    """One vehicle's telemetry -> Rerun entities (module docstring). A listener: call it with every
    MAVLink message of the vehicle, in arrival order. ``rec``: a ``rerun.RecordingStream``; ``name``:
    the entity name ``N``. The constructor does no I/O; the static entities go out with the first message.

    A message costs a few list appends: samples are buffered per entity and sent as columns
    (``send_columns``) every :data:`FLUSH_WALL_S` and by :meth:`flush`; logging each sample on its own
    costs ~0.1 ms, too slow for a ground station that keeps up with ``--speed max``."""

    def __init__(self, rec, name: str, geometry: Geometry | None = None) -> None:
        self.rec = rec
        self.name = name
        self.geometry = geometry or Geometry.from_preset()
        self.shaping_s: float | None = None  # UAM_SHAPE_T, from the PARAM_VALUE the link sees
        self.time_us: int | None = None  # newest sim time seen
        self.quaternion_xyzw = (0.0, 0.0, 0.0, 1.0)  # newest attitude, body FRD -> NED
        self.euler: tuple | None = None
        self.position: tuple | None = None
        self.joints: dict[str, tuple[int, float]] = {}  # q1, q2, q1_sp, q2_sp -> (time_us, rad)
        self.shapers = {k: LiveShaper() for k in ("x", "y", "z", "yaw")}
        self.counters = {"messages": 0, "samples": 0, "flushes": 0}
        self._buffers: dict[tuple[str, str], tuple[list, list]] = {}  # (kind, path) -> (times us, values)
        self._next_flush_wall = 0.0
        self._static_done = False
        self._rr = require_rerun()

    # --- buffering ------------------------------------------------------------------------------------
    def _put(self, kind: str, path: str, time_us: int, value) -> None:
        times, values = self._buffers.setdefault((kind, path), ([], []))
        times.append(time_us)
        values.append(value)
        self.counters["samples"] += 1
        if self.time_us is None or time_us > self.time_us:
            self.time_us = time_us

    def _scalar(self, path: str, time_us: int, value: float) -> None:
        self._put("scalar", f"{self.name}/{path}", time_us, float(value))

    def flush(self) -> None:
        """Send every buffered sample to the recording."""
        rr = self._rr
        for (kind, path), (times, values) in self._buffers.items():
            if not times:
                continue
            index = [rr.TimeColumn(TIMELINE, duration=np.asarray(times, dtype="timedelta64[us]"))]
            n = len(times)
            if kind == "scalar":
                columns = rr.Scalars.columns(scalars=np.asarray(values, dtype=float))
            elif kind == "pose":
                arr = np.asarray(values, dtype=float)
                columns = rr.Transform3D.columns(translation=arr[:, :3], quaternion=arr[:, 3:])
            elif kind == "point":
                columns = rr.Points3D.columns(positions=np.asarray(values, dtype=float)).partition([1] * n)
            else:  # "strip": one line strip per sample
                columns = rr.LineStrips3D.columns(strips=np.asarray(values, dtype=float)).partition([1] * n)
            self.rec.send_columns(path, indexes=index, columns=columns)
            times.clear()
            values.clear()
        self.counters["flushes"] += 1

    def _log_static(self) -> None:
        rr, g, n = self._rr, self.geometry, self.name
        self.rec.log("world", rr.ViewCoordinates.FRD, static=True)  # world NED: x forward = north, z down
        self.rec.log(f"world/{n}/body", rr.Boxes3D(half_sizes=[[0.08, 0.08, 0.03]], colors=[[90, 90, 90]]),
                     static=True)
        self.rec.log(f"world/{n}/rotors", rr.LineStrips3D([[[0.0, 0.0, 0.0], list(p)] for p in rotor_points_body(g.d)],
                                                          colors=[[60, 60, 60]]), static=True)
        self.rec.log(f"world/{n}/arm", rr.LineStrips3D.from_fields(colors=[[30, 110, 220]], radii=[0.008]),
                     static=True)
        self.rec.log(f"world/{n}_target", rr.Points3D.from_fields(colors=[[220, 60, 60]], radii=[0.012]), static=True)
        self.rec.log(f"world/{n}_reference", rr.Points3D.from_fields(colors=[[40, 160, 40]], radii=[0.012]),
                     static=True)
        self._static_done = True

    def __call__(self, msg) -> None:
        self.counters["messages"] += 1
        if not self._static_done:
            self._log_static()
        handler = getattr(self, f"_on_{msg.get_type().lower()}", None)
        if handler is not None:
            handler(msg)
        now = time.monotonic()
        if now >= self._next_flush_wall:
            self.flush()
            self._next_flush_wall = now + FLUSH_WALL_S

    # --- one handler per message type --------------------------------------------------------------
    def _on_attitude_quaternion(self, msg) -> None:
        self.quaternion_xyzw = (msg.q2, msg.q3, msg.q4, msg.q1)  # MAVLink [w, x, y, z]

    def _on_attitude(self, msg) -> None:
        t = msg.time_boot_ms * 1000
        self.euler = (msg.roll, msg.pitch, msg.yaw)
        for axis, v in zip(("roll", "pitch", "yaw"), self.euler):
            self._scalar(f"attitude/{axis}", t, v)

    def _on_local_position_ned(self, msg) -> None:
        t = msg.time_boot_ms * 1000
        self.position = (msg.x, msg.y, msg.z)
        self._put("pose", f"world/{self.name}", t, self.position + tuple(self.quaternion_xyzw))
        for axis, v in zip("xyz", self.position):
            self._scalar(f"position/{axis}", t, v)
        if self.shaping_s is None:
            return
        ref = {k: s.sample(t, self.shaping_s) for k, s in self.shapers.items()}
        if any(v is None for v in ref.values()):
            return
        self._put("point", f"world/{self.name}_reference", t, (ref["x"], ref["y"], ref["z"]))
        measured = dict(zip("xyz", self.position))
        if self.euler is not None:
            measured["yaw"] = self.euler[2]
        for k, v in ref.items():
            self._scalar(f"reference/{k}", t, v)
            if k in measured:
                err = measured[k] - v
                self._scalar(f"error/{k}", t, frames.wrap_pi(err) if k == "yaw" else err)

    def _on_position_target_local_ned(self, msg) -> None:
        t = msg.time_boot_ms * 1000
        target = {"x": msg.x, "y": msg.y, "z": msg.z, "yaw": msg.yaw}
        self._put("point", f"world/{self.name}_target", t, (msg.x, msg.y, msg.z))
        for k, v in target.items():
            self._scalar(f"target/{k}", t, v)
        if self.shaping_s is not None:
            measured = dict(zip("xyz", self.position or (msg.x, msg.y, msg.z)))
            measured["yaw"] = self.euler[2] if self.euler is not None else msg.yaw
            for k, v in target.items():
                self.shapers[k].set_target(t, float(v), self.shaping_s, float(measured[k]))

    def _on_named_value_float(self, msg) -> None:
        name = _name(msg.name)
        if name not in ("q1", "q2", "q1_sp", "q2_sp"):
            return
        t = msg.time_boot_ms * 1000
        self.joints[name] = (t, float(msg.value))
        self._scalar(f"joints/{name.replace('_sp', '_ref')}", t, msg.value)
        if name == "q2" and self.joints.get("q1", (None,))[0] == t:
            g = self.geometry
            self._put("strip", f"world/{self.name}/arm", t, arm_points_body(self.joints["q1"][1], msg.value, g.l1, g.b))
        if name.endswith("_sp"):
            measured = self.joints.get(name[:2])
            if measured is not None and measured[0] == t:
                self._scalar(f"error/{name[:2]}", t, measured[1] - msg.value)

    def _on_servo_output_raw(self, msg) -> None:
        if msg.port != 0:
            return
        t = int(msg.time_usec)  # sim time mod 2^32 us: unwrapped next to the newest time seen
        if self.time_us is not None:
            t += ((self.time_us - t + (1 << 31)) >> 32) << 32
        for i, u in enumerate(motor_commands(msg), start=1):
            self._scalar(f"motors/m{i}", t, u)

    def _on_param_value(self, msg) -> None:
        if _name(msg.param_id) == SHAPE_PARAM and self.shaping_s is None:
            self.shaping_s = float(msg.param_value)

    def _on_statustext(self, msg) -> None:
        if self.time_us is None:
            return
        self.rec.set_time(TIMELINE, duration=np.timedelta64(int(self.time_us), "us"))
        self.rec.log(f"{self.name}/status", self._rr.TextLog(_name(msg.text)))


def blueprint(names):
    """The view's layout for the vehicles (or flights) ``names``: the 3-D scene in world NED beside
    time series of position and reference, joints, tracking errors and motor commands."""
    rrb = require_rerun().blueprint

    def series(title: str, parts: tuple[str, ...]):
        return rrb.TimeSeriesView(name=title, origin="/", contents=[f"+ /{n}/{p}" for n in names for p in parts])

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="3-D, world NED", origin="/world"),
            rrb.Vertical(
                series("position and shaped reference (m, NED)",
                       ("position/**", "reference/x", "reference/y", "reference/z")),
                series("joints and references (rad)", ("joints/**",)),
                series("tracking errors (m, rad)", ("error/**",)),
                series("motor commands (0..1)", ("motors/**",)),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=True,
    )


def open_recording(view: bool, record: str | Path | None, names=(), recording_id: str | None = None):
    """A ``rerun.RecordingStream`` that streams to a spawned Rerun viewer (``view``) and/or writes the
    file ``record`` (.rrd, opened by ``rerun FILE.rrd``), laid out by :func:`blueprint` for the
    entity names ``names``. Raises :class:`ViewUnavailable` without the extra."""
    rr = require_rerun()
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
    sinks = []
    if view:
        if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise ViewUnavailable("--view needs a display (DISPLAY or WAYLAND_DISPLAY is not set): "
                                  "use --record FILE.rrd and open it with: rerun FILE.rrd")
        # the viewer binary of the rerun-sdk wheel: on PATH, or beside this interpreter (a venv not activated)
        beside = Path(sys.executable).with_name("rerun")
        try:
            rr.spawn(connect=False, recording=rec, executable_path=None if shutil.which("rerun") or not
                     beside.is_file() else str(beside))
        except RuntimeError as exc:
            raise ViewUnavailable(f"--view: cannot start the Rerun viewer: {str(exc).splitlines()[0]}") from exc
        sinks.append(rr.GrpcSink())
    if record is not None:
        Path(record).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(record)))
    rec.set_sinks(*sinks, default_blueprint=blueprint(tuple(names)) if names else None)
    return rec


def close_recording(rec, timeout_s: float = 10.0) -> None:
    """Flush and close ``rec`` (a file sink is complete afterwards). A viewer that went away is
    reported, not raised: the flight's own outputs do not depend on it."""
    try:
        rec.flush(timeout_sec=timeout_s)
    except RuntimeError as exc:
        log.warning("view: could not send everything to the Rerun viewer: %s", exc)
    rec.disconnect()


# --- uam-sitl up: a second ground station that only listens -------------------------------------------------
class TelemetryWatcher:
    """Joins the GCS link of each vehicle as a second ground station and logs its telemetry.

    ``vehicles``: ``{sysid: (host, port)}`` of each autopilot's GCS-link socket (18570 + i). The watcher
    binds its own UDP port (``bind``, default an OS-chosen port on 127.0.0.1), sends a HEARTBEAT (type
    GENERIC: it is not a GCS, so it does not keep the autopilot's GCS-loss failsafe quiet) every second,
    which makes it a peer that gets the link's telemetry, and reads UAM_SHAPE_T once. It never changes a
    stream rate (those are per link and would change a user's GCS streams too). ``signing_key``: sign
    with it (a signed stack ignores a watcher without the key). No I/O in the constructor."""

    def __init__(self, rec, vehicles: dict[int, tuple[str, int]], geometry: Geometry | None = None,
                 bind: tuple[str, int] = ("127.0.0.1", 0), signing_key=None) -> None:
        self.rec = rec
        self.signing_key = signing_key
        self.vehicles = dict(vehicles)
        self.bind = bind
        self.loggers = {s: FlightLogger(rec, f"uam_{s}", geometry) for s in self.vehicles}
        self.counters = {"datagrams": 0, "messages": 0, "other": 0}
        self._sock: socket.socket | None = None
        self._mav = None
        self._parsers: dict[tuple, object] = {}
        self._thread: threading.Thread | None = None
        self._stop: threading.Event | None = None

    def open(self) -> "TelemetryWatcher":
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(self.bind)
        sock.setblocking(False)
        self._sock = sock
        self._mav = new_signing_mavlink(GCS_SYSID, VIEW_COMPID, self.signing_key)
        log.info("view: listening on udp %s:%d for systems %s", *sock.getsockname(), sorted(self.vehicles))
        return self

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def _send(self, msg, addr) -> None:
        try:
            self._sock.sendto(msg.pack(self._mav), addr)
        except OSError as exc:  # a vehicle not up yet: the next heartbeat tries again
            log.debug("view: send to %s failed: %s", addr, exc)

    def _hello(self) -> None:
        hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                               mavlink.MAV_STATE_ACTIVE, 3)
        for sysid, addr in self.vehicles.items():
            self._send(hb, addr)
            if self.loggers[sysid].shaping_s is None:
                self._send(mavlink.MAVLink_param_request_read_message(sysid, 1, SHAPE_PARAM.encode(), -1), addr)

    def _receive(self) -> None:
        while True:
            try:
                data, addr = self._sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable of a vehicle not up yet
                continue
            self.counters["datagrams"] += 1
            parser = self._parsers.get(addr)
            if parser is None:
                parser = self._parsers[addr] = new_signing_mavlink(GCS_SYSID, VIEW_COMPID, self.signing_key)
            for msg in parser.parse_buffer(data) or []:
                logger = self.loggers.get(msg.get_srcSystem())
                if logger is None or msg.get_type() == "BAD_DATA":
                    self.counters["other"] += 1
                    continue
                self.counters["messages"] += 1
                logger(msg)

    def start(self) -> "TelemetryWatcher":
        """Open the socket and listen on a daemon thread of its own until :meth:`stop`."""
        self.open()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self.run, args=(self._stop,), name="view", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        """End the thread of :meth:`start`, send what is buffered and close the socket."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout_s)
            self._thread = None
        for logger in self.loggers.values():
            logger.flush()
        self.close()

    def run(self, stop) -> None:
        """Listen until ``stop.is_set()`` (a ``threading.Event``-like object), at most 0.2 s late."""
        next_hello = 0.0
        while not stop.is_set():
            now = time.monotonic()
            if now >= next_hello:
                self._hello()
                next_hello = now + HEARTBEAT_PERIOD_WALL_S
            ready, _, _ = select.select([self._sock], [], [], min(0.2, max(0.0, next_hello - now)))
            if ready:
                self._receive()


# --- reading a recording back (tests, scripts) --------------------------------------------------------------
def read_recording(path: str | Path) -> dict[str, dict[str, tuple[np.ndarray, list]]]:
    """The temporal data of an .rrd file with Rerun's own reader: ``{entity path: {component column:
    (sim_time in us as int64, values in time order)}}``. Rows without ``sim_time`` are left out."""
    require_rerun()
    import pyarrow as pa
    from rerun.chunk import RrdReader

    out: dict[str, dict[str, tuple[list, list]]] = {}
    for chunk in RrdReader(str(path)).stream():
        if chunk.is_static or TIMELINE not in chunk.timeline_names:
            continue
        batch = chunk.to_record_batch()
        t_ns = batch.column(TIMELINE).cast(pa.int64()).to_numpy(zero_copy_only=False)
        entity = out.setdefault(chunk.entity_path, {})
        for name in batch.schema.names:
            if name in (TIMELINE, "log_time") or name.startswith("rerun.controls"):
                continue
            times, values = entity.setdefault(name, ([], []))
            times.extend(int(t) // 1000 for t in t_ns)
            values.extend(batch.column(name).to_pylist())
    result = {}
    for entity, columns in out.items():
        result[entity] = {}
        for name, (times, values) in columns.items():
            order = np.argsort(np.asarray(times, dtype=np.int64), kind="stable")
            result[entity][name] = (np.asarray(times, dtype=np.int64)[order], [values[i] for i in order])
    return result

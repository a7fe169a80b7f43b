"""Shared pieces of the system tests (tests/integration/test_system_*.py).

The stacks are started the way ``uam-sitl up`` starts them: :class:`uam_sitl.orchestration.launcher.Stack` through the
reusable fixtures of :mod:`uam_sitl.testing` (``sitl_stack``, ``mavlink_link``, ``zenoh_session``), on
free ports, stopped at teardown even when a test fails.

What the tests observe, on the wire:

- :class:`MavlinkTap`: a transparent TCP proxy between the autopilot and the plant (the autopilot is
  started with ``--sim-port`` pointing at the tap); it forwards every byte at once and decodes a copy,
  recording HIL_SENSOR, HIL_ACTUATOR_CONTROLS and ODOMETRY of every step.
- :class:`ZenohTap`: a Zenoh session subscribed to the onboard bus keys, recording the sim time stamp
  of every sample and its arrival (wall) time.
- the processes' logs (``<run_dir>/<name>.log``): the counters they log at exit.
- MAVLink telemetry, through :class:`ground_station.link.VehicleLink` (the ground station's own client).
"""

from __future__ import annotations

import ast
import contextlib
import re
import select
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from uam_sitl.contracts.codec import ArmSetpoint, ArmState, ArmTorque, CodecError, VehicleState
from uam_sitl.contracts.mav import PX4_MODES, new_mavlink
from uam_sitl.plant.plant import PlantConfig
from uam_sitl.testing import mavlink_link, sitl_stack, zenoh_session

HERE = Path(__file__).resolve().parent


@pytest.hookimpl(tryfirst=True)  # before ``-m`` deselects
def pytest_collection_modifyitems(items) -> None:
    """Every test of this folder is an integration test (``-m "not integration"`` leaves it out), also
    one in a module that forgot its ``pytestmark``."""
    for item in items:
        if HERE in Path(str(item.fspath)).resolve().parents:
            item.add_marker(pytest.mark.integration)


STEP_US = PlantConfig().step_us  # the plant's default step, us ([sim] step_us; the stacks here use defaults)
SIGTERM_BOUND_S = 5.0  # every process ends within this of SIGTERM (INTERFACES.md)


# --- TCP tap between autopilot and plant --------------------------------------------------------------

@dataclass
class Connection:
    """What one autopilot connection carried, in order of arrival."""

    index: int
    sensor_us: list = field(default_factory=list)  # HIL_SENSOR.time_usec, plant -> autopilot
    actuator: list = field(default_factory=list)  # (time_usec, controls[0:4], flags), autopilot -> plant
    odometry: list = field(default_factory=list)  # (time_usec, x, y, z, q(4), vx, vy, vz, p, q, r)
    bad_frames: int = 0


class MavlinkTap:
    """Transparent TCP proxy: the autopilot connects to ``port``, the tap connects to the plant on
    ``upstream_port`` and forwards both ways. Each connection is recorded as a :class:`Connection`.
    No I/O in the constructor: :meth:`start` binds and starts the thread, :meth:`stop` ends it."""

    def __init__(self, upstream_port: int, host: str = "127.0.0.1") -> None:
        self.host = host
        self.upstream_port = upstream_port
        self.port: int | None = None
        self.connections: list[Connection] = []
        self._listen: socket.socket | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.lock = threading.Lock()

    def start(self) -> "MavlinkTap":
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((self.host, 0))
        s.listen(4)
        self._listen = s
        self.port = s.getsockname()[1]
        self._thread = threading.Thread(target=self._serve, name="mavlink-tap", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
        if self._listen is not None:
            self._listen.close()

    def __enter__(self) -> "MavlinkTap":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _serve(self) -> None:
        while not self._stop.is_set():
            r, _, _ = select.select([self._listen], [], [], 0.1)
            if not r:
                continue
            client, _ = self._listen.accept()
            try:
                upstream = socket.create_connection((self.host, self.upstream_port), timeout=1.0)
            except OSError:
                client.close()  # plant not up (yet / any more): the autopilot retries
                continue
            for s in (client, upstream):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                s.settimeout(None)
            with self.lock:
                conn = Connection(len(self.connections))
                self.connections.append(conn)
            self._pump(client, upstream, conn)

    def _pump(self, client: socket.socket, upstream: socket.socket, conn: Connection) -> None:
        """Forward until either side closes; decode a copy of each direction after forwarding it."""
        down = new_mavlink(0, 0)  # plant -> autopilot
        up = new_mavlink(0, 0)  # autopilot -> plant
        try:
            while not self._stop.is_set():
                r, _, _ = select.select([client, upstream], [], [], 0.1)
                for s in r:
                    data = s.recv(65536)
                    if not data:
                        return
                    (upstream if s is client else client).sendall(data)
                    self._record(conn, up if s is client else down, data)
        except OSError:
            return
        finally:
            client.close()
            upstream.close()

    def _record(self, conn: Connection, parser, data: bytes) -> None:
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - a decode problem of the copy never disturbs the link
            conn.bad_frames += 1
            return
        with self.lock:
            for m in msgs:
                t = m.get_type()
                if t == "HIL_SENSOR":
                    conn.sensor_us.append(int(m.time_usec))
                elif t == "HIL_ACTUATOR_CONTROLS":
                    conn.actuator.append((int(m.time_usec), tuple(m.controls[:4]), int(m.flags)))
                elif t == "ODOMETRY":
                    conn.odometry.append((int(m.time_usec), m.x, m.y, m.z, tuple(m.q), m.vx, m.vy, m.vz,
                                          m.rollspeed, m.pitchspeed, m.yawspeed))
                elif t == "BAD_DATA":
                    conn.bad_frames += 1


def lockstep_segment(conn: Connection) -> tuple[list, list]:
    """(HIL_SENSOR times, HIL_ACTUATOR_CONTROLS times) from the first actuator message on."""
    if not conn.actuator:
        return [], []
    first = conn.actuator[0][0]
    sensors = [t for t in conn.sensor_us if t >= first]
    return sensors, [a[0] for a in conn.actuator]


def flight_start_index(conn: Connection) -> int:
    """Index in ``conn.actuator`` of the first step with a motor command above zero (the arming tick)."""
    for i, (_, controls, _) in enumerate(conn.actuator):
        if any(c > 0 for c in controls):
            return i
    raise AssertionError("the motors never turned on: the vehicle did not arm")


def flight_series(conn: Connection, steps: int) -> list:
    """``steps`` steps from the arming tick on: (actuator controls, odometry of the same step), with
    time relative to the arming tick. Two flights of the same mission must give equal lists."""
    with_odo = {o[0]: o[1:] for o in conn.odometry}
    i0 = flight_start_index(conn)
    t0 = conn.actuator[i0][0]
    out = []
    for t, controls, _ in conn.actuator[i0:i0 + steps]:
        out.append((t - t0, controls, with_odo.get(t)))
    return out


# --- Zenoh tap --------------------------------------------------------------------------------------------

_DECODERS = {"arm/state": ArmState, "arm/torque": ArmTorque, "arm/setpoint": ArmSetpoint,
             "vehicle/state": VehicleState}


class ZenohTap:
    """Records every sample of ``keys`` (wildcards allowed) as (key, sim time_us, wall arrival, value).
    No I/O in the constructor; :meth:`open` subscribes, :meth:`close` closes the session."""

    def __init__(self, router: str, keys, config_file: str | None = None) -> None:
        self.router = router
        self.keys = list(keys)
        self.config_file = config_file  # the stack's tools credentials (Stack.zenoh_config_file())
        self.samples: list[tuple[str, int, float, object]] = []
        self.bad = 0
        self.lock = threading.Lock()
        self._session = None

    def open(self) -> "ZenohTap":
        from uam_sitl.contracts.bus import open_session

        self._session = open_session(self.router, config_file=self.config_file)
        for key in self.keys:
            self._session.declare_subscriber(key, self._on_sample)
        return self

    def close(self) -> None:
        if self._session is not None:
            self._session.close()
            self._session = None

    def __enter__(self) -> "ZenohTap":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def _on_sample(self, sample) -> None:
        now = time.perf_counter()
        key = str(sample.key_expr)
        kind = "/".join(key.split("/")[-2:])
        try:
            value = _DECODERS[kind].decode(bytes(sample.payload.to_bytes()))
        except (KeyError, CodecError, ValueError):
            with self.lock:
                self.bad += 1
            return
        with self.lock:
            self.samples.append((key, value.time_us, now, value))

    def times(self, key: str) -> list[int]:
        with self.lock:
            return [t for k, t, _, _ in self.samples if k == key]

    def arrivals(self, key: str) -> dict[int, float]:
        """sim time -> first wall arrival of ``key``."""
        out: dict[int, float] = {}
        with self.lock:
            for k, t, w, _ in self.samples:
                if k == key:
                    out.setdefault(t, w)
        return out

    def wait_for(self, predicate, timeout_s: float, what: str):
        """Poll ``predicate(self)`` until true; AssertionError naming ``what`` after ``timeout_s`` wall."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate(self):
                return
            time.sleep(0.02)
        raise AssertionError(f"not seen within {timeout_s} s: {what}")


# --- MAVLink helpers -------------------------------------------------------------------------------------

def vehicle_link(stack, instance: int = 0, which: str = "api"):
    """An open :class:`ground_station.link.VehicleLink` on instance ``instance``'s ``api`` port (one per
    vehicle) or the shared ``gcs`` port; the caller closes it (``with``)."""
    from ground_station.config import GcsConfig
    from ground_station.link import VehicleLink

    ep = stack.endpoints(instance)
    port = ep.api_port if which == "api" else ep.gcs_port
    return VehicleLink("127.0.0.1", port, ep.sysid, GcsConfig(heartbeat_timeout_s=30, health_timeout_s=30)).open()


def start_paper_mission(link, targets=None, duration_us: int | None = None) -> None:
    """Upload the paper's mission (or one built the same way from ``targets``, NED), select
    AUTO.MISSION and arm: the mission starts on the arming tick, as ``uam-gcs paper`` does it, without
    waiting for the flight."""
    from ground_station.paper import build_mission, mission_messages, read_joint_limits
    from uam_sitl.scenario.sequence import DURATION_US, paper_targets

    link.wait_heartbeat()
    link.wait_healthy()
    items = build_mission(targets or paper_targets(), read_joint_limits(link),
                          acceptance_radius_m=link.config.acceptance_radius_m,
                          duration_us=duration_us or DURATION_US)
    link.upload_mission(mission_messages(items, link.sysid))
    link.set_mode("AUTO.MISSION", *PX4_MODES["AUTO.MISSION"])
    link.arm(True)


# --- logs -----------------------------------------------------------------------------------------------

_COUNTERS = re.compile(r"counters[^{\n]*(\{[^{}]*\})")
_COUNTERS_KV = re.compile(r"counters: ((?:[\w.]+=-?\d+ ?)+)$", re.M)


def logged_counters(path) -> dict:
    """The counters a process logged at exit: the last ``counters {...}`` dicts (plant, arm controller)
    or ``counters: name=value ...`` line (autopilot, which leaves out zeros)."""
    text = open(path, errors="replace").read()
    merged: dict = {}
    for blob in _COUNTERS.findall(text)[-3:]:  # a process may log several counter dicts at exit
        try:
            merged.update(ast.literal_eval(blob))
        except (ValueError, SyntaxError):
            continue
    kv = _COUNTERS_KV.findall(text)
    if kv:
        merged.update({k: int(v) for k, v in (item.split("=") for item in kv[-1].split())})
    return merged


def late_counters(counters: dict) -> dict:
    """The counters that say a reply or an input came late."""
    return {k: v for k, v in counters.items() if "late" in k or "timeout" in k}


@pytest.fixture
def zenoh_tap():
    """Factory fixture: ``zenoh_tap(stack, keys)`` -> an open :class:`ZenohTap`; closed at teardown."""
    taps = []

    def make(stack, keys):
        tap = ZenohTap(stack.zenoh_endpoint, keys, stack.zenoh_config_file()).open()
        taps.append(tap)
        return tap

    yield make
    for tap in taps:
        tap.close()


__all__ = ["MavlinkTap", "ZenohTap", "STEP_US", "SIGTERM_BOUND_S", "fly_recorded", "start_paper_mission", "vehicle_link"]


# --- one recorded flight, shared by the lockstep and determinism tests -----------------------------------

@dataclass
class RecordedFlight:
    """A paper-mission flight observed on every wire, after the stack was stopped."""

    speed: str
    conn: Connection  # the autopilot <-> plant TCP stream (the connection that flew)
    zenoh: ZenohTap  # arm state / torque samples of instance 0
    counters: dict  # process name -> counters it logged at exit
    exit_codes: dict  # process name -> exit code after SIGTERM
    stop_wall_s: float  # how long stop() took
    run_dir: object
    endpoints: object


def steps_since_arming(conn: Connection) -> int:
    try:
        return len(conn.actuator) - flight_start_index(conn)
    except AssertionError:
        return 0


def busiest(tap: MavlinkTap) -> Connection:
    with tap.lock:
        conns = list(tap.connections)
    if not conns:
        raise AssertionError("the autopilot never connected through the tap")
    return max(conns, key=lambda c: len(c.actuator))


def fly_recorded(run_dir, *, speed: str, steps: int, timeout_s: float, attacker=None, **options) -> RecordedFlight:
    """Start a stack (autopilot 0 behind a :class:`MavlinkTap`), fly the paper's mission for ``steps``
    steps after the arming tick, stop the stack and return what was seen. ``attacker(stack)``: a
    context manager entered once the stack is ready and left before it stops (a hostile peer that
    runs through the flight). Everything started here is stopped here, also on failure."""
    from uam_sitl.contracts.instance import endpoints
    from uam_sitl.orchestration.launcher import Stack
    from uam_sitl.testing import free_port_offset, stack_options

    offset, zport = free_port_offset(1)
    tap = MavlinkTap(endpoints(0, port_offset=offset).sim_port).start()
    stack = Stack(stack_options(instances=1, speed=speed, run_dir=str(run_dir), port_offset=offset,
                                zenoh_port=zport, extra_args=(("autopilot", ("--sim-port", str(tap.port))),),
                                **options))
    ztap = None
    try:
        stack.start()
        stack.wait_ready(60)
        ep = stack.endpoints(0)
        ztap = ZenohTap(stack.zenoh_endpoint, [ep.key_arm_state, ep.key_arm_torque], stack.zenoh_config_file()).open()
        with (attacker(stack) if attacker is not None else contextlib.nullcontext()), vehicle_link(stack) as link:
            start_paper_mission(link)
            deadline = time.monotonic() + timeout_s
            while steps_since_arming(busiest(tap)) < steps:
                if time.monotonic() > deadline:
                    raise AssertionError(f"only {steps_since_arming(busiest(tap))} of {steps} steps flown "
                                         f"within {timeout_s} s wall")
                if not stack.alive():
                    raise AssertionError("; ".join(stack.describe_death(c) for c in stack.poll_dead()))
                link.next_messages(0.05)  # keep reading: the link's socket never backs up
    finally:
        if ztap is not None:
            ztap.close()
        t0 = time.monotonic()
        codes = stack.stop()
        stop_wall = time.monotonic() - t0
        tap.stop()
    counters = {c.name: logged_counters(c.log_path) for c in stack.children.values()}
    return RecordedFlight(speed, busiest(tap), ztap, counters, codes, stop_wall, run_dir, ep)


@pytest.fixture(scope="session")
def paper_flight_max(tmp_path_factory) -> RecordedFlight:
    """The paper's 50 s mission at --speed max, recorded on every wire (one per test session)."""
    return fly_recorded(tmp_path_factory.mktemp("flight-max"), speed="max",
                        steps=50_000_000 // STEP_US + 5, timeout_s=120)

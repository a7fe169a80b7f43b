"""``uam-sim`` as a real subprocess on loopback: a scripted pymavlink "autopilot" over TCP (and, for the
arm bus, a Zenoh router and a scripted arm controller started here).

Every test bounds its time (pytest-timeout plus explicit timeouts on every wait) and stops the
processes it started in a ``finally``/fixture, also when it fails.
"""

from __future__ import annotations

import ast
import contextlib
import math
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from uam_sitl.contracts import bus, codec, instance
from uam_sitl.contracts.mav import mavutil
from uam_sitl.model.rotors import RotorConfig, command_from_thrust
from uam_sitl.plant.plant import PlantConfig
from uam_sitl.testing import free_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(90)]

STEP_US = 10_000
READY_LINE = "PX4 simulator API listening"
START_TIMEOUT_S = 40.0  # first start may compile/load the numba kernels
SIGTERM_BOUND_S = 5.0


def hover_command() -> float:
    """Motor command (0..1) whose four rotors together carry the vehicle's weight."""
    cfg = PlantConfig()
    weight = cfg.uam_params.total_mass * cfg.uam_params.g
    return float(command_from_thrust(RotorConfig(), weight / 4.0))


def read_counters(log_path: Path) -> dict:
    """The counters dict ``uam-sim`` logs at exit."""
    found = re.findall(r"counters (\{[^{}]*\})", log_path.read_text())
    assert found, f"no counters in {log_path}:\n{log_path.read_text()[-2000:]}"
    return ast.literal_eval(found[-1])


class SimProcess:
    """A ``uam-sim`` subprocess on a free TCP port, logging to ``log_path``."""

    def __init__(self, tmp_path: Path, *args: str, zenoh: str | None = None) -> None:
        self.port = free_port("tcp")
        self.log_path = tmp_path / f"sim-{self.port}.log"
        cmd = [sys.executable, "-m", "uam_sitl.sim.main", "--sim-port", str(self.port),
               "--log-file", str(self.log_path), "--log-level", "INFO", *args]
        cmd += ["--zenoh", zenoh] if zenoh else ["--no-zenoh"]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    def wait_ready(self) -> None:
        end = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise AssertionError(f"uam-sim exited with {self.proc.returncode}: {self.proc.stderr.read()}")
            if self.log_path.exists() and READY_LINE in self.log_path.read_text():
                return
            time.sleep(0.05)
        raise AssertionError(f"uam-sim not listening after {START_TIMEOUT_S} s")

    def terminate(self) -> int:
        """SIGTERM, then wait (bounded); returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(timeout=SIGTERM_BOUND_S)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5)
        if self.proc.stderr:
            self.proc.stderr.close()


@pytest.fixture
def start_sim(tmp_path):
    started = []

    def start(*args: str, zenoh: str | None = None) -> SimProcess:
        sim = SimProcess(tmp_path, *args, zenoh=zenoh)
        started.append(sim)
        sim.wait_ready()
        return sim

    yield start
    for sim in started:
        try:
            if sim.proc.poll() is None:
                sim.terminate()
        except subprocess.TimeoutExpired:
            pass
        finally:
            sim.kill()


class ScriptedAutopilot:
    """The autopilot's side of the PX4 simulator API, scripted: a pymavlink TCP connection."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=1, source_component=1)
        self.last_odometry = None

    def sensor(self, timeout: float = 5.0):
        """The next HIL_SENSOR (or None after ``timeout`` s); keeps the ODOMETRY seen before it."""
        end = time.monotonic() + timeout
        while True:
            m = self.conn.recv_match(type=["HIL_SENSOR", "ODOMETRY"], blocking=True,
                                     timeout=max(0.0, end - time.monotonic()))
            if m is None or m.get_type() == "HIL_SENSOR":
                return m
            self.last_odometry = m

    def reply(self, t_us: int, motors=(0.0, 0.0, 0.0, 0.0), flags: int = 1) -> None:
        self.conn.mav.hil_actuator_controls_send(t_us, list(motors) + [0.0] * (16 - len(motors)), 0, flags)

    def sync(self, quiet_s: float = 0.3):
        """Answer the first HIL_SENSOR, then read the free-run backlog until the plant goes quiet: it
        then waits in lockstep for the answer to the last HIL_SENSOR, which is returned."""
        first = self.sensor(timeout=20.0)
        assert first is not None, "no HIL_SENSOR from the plant"
        self.reply(first.time_usec)
        last = self.sensor()
        assert last is not None
        while True:
            m = self.sensor(timeout=quiet_s)
            if m is None:
                return last
            last = m

    def close(self) -> None:
        self.conn.close()


@contextlib.contextmanager
def autopilot(port: int):
    ap = ScriptedAutopilot(port)
    try:
        yield ap
    finally:
        ap.close()


def test_hover_lockstep_one_step_per_actuator_message(start_sim):
    sim = start_sim("--speed", "max", "--lockstep-timeout", "2")
    u = min(1.0, hover_command() * 1.05)  # 10 % more thrust than the weight: a slow climb
    n = 150
    with autopilot(sim.port) as ap:
        t = ap.sync().time_usec
        t0 = t
        for _ in range(n):
            ap.reply(t, (u, u, u, u))
            m = ap.sensor()
            assert m is not None, f"no HIL_SENSOR after the reply to t={t}"
            assert m.time_usec == t + STEP_US  # exactly one step per actuator message
            t = m.time_usec
        odo = ap.last_odometry
        assert odo.time_usec == t  # a step's ODOMETRY comes before its HIL_SENSOR
        assert t - t0 == n * STEP_US
        assert odo.z < -0.05 and odo.vz < 0.0  # NED: it lifted off and climbs
        assert abs(odo.x) < 1e-3 and abs(odo.y) < 1e-3  # straight up
    assert sim.terminate() == 0
    c = read_counters(sim.log_path)
    assert c["late_replies"] == 0 and c["lockstep_starts"] == 1


def test_free_run_before_the_first_reply(start_sim):
    sim = start_sim("--speed", "max")
    with autopilot(sim.port) as ap:
        times = []
        for _ in range(20):
            m = ap.sensor()
            assert m is not None
            times.append(m.time_usec)
        # no reply was sent: the plant steps on its own, one step per HIL_SENSOR
        assert [b - a for a, b in zip(times, times[1:])] == [STEP_US] * 19
    assert sim.terminate() == 0
    c = read_counters(sim.log_path)
    assert c["lockstep_starts"] == 0 and c["late_replies"] == 0


def test_late_reply_is_counted_and_the_plant_goes_on(start_sim):
    sim = start_sim("--speed", "max", "--lockstep-timeout", "0.5")
    with autopilot(sim.port) as ap:
        t = ap.sync(quiet_s=0.2).time_usec
        ap.reply(t, (0.5, 0.5, 0.5, 0.5))
        t = ap.sensor().time_usec
        # no reply now: after the bound the plant steps anyway, holding the last command
        late = [ap.sensor(timeout=5.0) for _ in range(3)]
        assert all(m is not None for m in late)
        assert [m.time_usec for m in late] == [t + STEP_US, t + 2 * STEP_US, t + 3 * STEP_US]
        # replying again resumes lockstep at once
        t = late[-1].time_usec
        ap.reply(t, (0.5, 0.5, 0.5, 0.5))
        assert ap.sensor().time_usec == t + STEP_US
    assert sim.terminate() == 0
    c = read_counters(sim.log_path)
    assert c["late_replies"] >= 3
    assert "no HIL_ACTUATOR_CONTROLS" in sim.log_path.read_text()


def test_garbled_bytes_and_nan_actuators_survive(start_sim):
    sim = start_sim("--speed", "max", "--lockstep-timeout", "2")
    with autopilot(sim.port) as ap:
        t = ap.sync().time_usec
        bad_crc = bytearray(ap.conn.mav.heartbeat_encode(6, 12, 0, 0, 0).pack(ap.conn.mav))
        bad_crc[-1] ^= 0xFF
        ap.conn.write(b"\x00\x11 not mavlink at all \xaa" * 50 + bytes(bad_crc))
        ap.reply(t, (math.nan, 0.5, 0.5, 0.5))  # rejected, answers the step
        m = ap.sensor()
        assert m.time_usec == t + STEP_US
        ap.reply(m.time_usec, (math.inf, -math.inf, 0.5, 0.5))
        m = ap.sensor()
        ap.reply(m.time_usec, (7.0, -3.0, 0.5, 0.5))  # clamped to 0..1
        m = ap.sensor()
        ap.reply(m.time_usec, (0.0, 0.0, 0.0, 0.0))
        assert ap.sensor().time_usec == m.time_usec + STEP_US  # still stepping, still in lockstep
    assert sim.proc.poll() is None
    assert sim.terminate() == 0
    c = read_counters(sim.log_path)
    assert c["bad_actuator"] == 2
    assert c["clamped_actuator"] == 1
    assert c["bad_frames"] >= 1
    assert c["late_replies"] == 0


def test_disconnect_then_reconnect(start_sim):
    sim = start_sim("--speed", "max", "--lockstep-timeout", "2")
    with autopilot(sim.port) as ap:
        ap.sync()
    # the plant free-runs again and takes a new connection
    with autopilot(sim.port) as ap2:
        t = ap2.sync().time_usec
        ap2.reply(t)
        assert ap2.sensor().time_usec == t + STEP_US
    assert sim.terminate() == 0
    c = read_counters(sim.log_path)
    assert c["connections"] == 2 and c["disconnects"] == 2 and c["lockstep_starts"] == 2
    text = sim.log_path.read_text()
    assert "autopilot connected" in text and "disconnected" in text and "lockstep ended" in text


def test_sigterm_exits_cleanly_and_logs_counters(start_sim):
    sim = start_sim("--speed", "1")
    with autopilot(sim.port) as ap:
        assert ap.sensor() is not None
        rc = sim.terminate()  # raises TimeoutExpired if it takes more than SIGTERM_BOUND_S
    assert rc == 0
    text = sim.log_path.read_text()
    assert "received SIGTERM" in text and "uam-sim stopped" in text
    assert read_counters(sim.log_path)["steps"] > 0


@pytest.mark.parametrize("content, expected", [
    ("[sim]\nspeed = 'fast'\n", "speed"),
    ("[sim]\nno_such_key = 1\n", "no_such_key"),
    ("[sim\nbroken toml", "config file"),
    ("[sim]\nmodel = 'quantum'\n", "quantum"),
])
def test_bad_config_file_fails_naming_it(tmp_path, content, expected):
    path = tmp_path / "bad_sim.toml"
    path.write_text(content)
    r = subprocess.run([sys.executable, "-m", "uam_sitl.sim.main", "--config", str(path), "--no-zenoh",
                        "--sim-port", str(free_port("tcp"))], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert str(path) in r.stderr and expected in r.stderr


@pytest.mark.parametrize("args, expected", [
    (["--speed", "0"], "--speed"),
    (["--lockstep-timeout", "-1"], "--lockstep-timeout"),
    (["--config", "/nonexistent/uam.toml"], "/nonexistent/uam.toml"),
    (["--model", "nope"], "--model"),
])
def test_bad_option_fails_naming_it(args, expected):
    r = subprocess.run([sys.executable, "-m", "uam_sitl.sim.main", "--no-zenoh",
                        "--sim-port", str(free_port("tcp")), *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert expected in r.stderr


# --- the arm bus ------------------------------------------------------------------------------------------

class ScriptedArm:
    """A scripted arm controller: answers each ``uam/S/arm/state`` with a torque stamped like it."""

    def __init__(self, session, ep: instance.Endpoints, tau=(0.05, -0.03)) -> None:
        self.states: list[codec.ArmState] = []
        self.answer = True
        self.tau = tau
        self.lock = threading.Lock()
        self.pub = session.declare_publisher(ep.key_arm_torque)
        self.sub = session.declare_subscriber(ep.key_arm_state, self._on_state)
        self.token = session.liveliness().declare_token(ep.key_alive("arm"))

    def _on_state(self, sample) -> None:
        st = codec.ArmState.decode(sample.payload.to_bytes())
        with self.lock:
            self.states.append(st)
        if self.answer:
            self.pub.put(codec.ArmTorque(st.time_us, *self.tau).encode())

    def close(self) -> None:
        for e in (self.token, self.sub, self.pub):
            e.undeclare()


def test_arm_bus_lockstep_torque_and_garbled_payload(start_sim):
    endpoint = f"tcp/127.0.0.1:{free_port('tcp')}"
    ep = instance.endpoints(0, zenoh_router=endpoint)
    router = bus.open_session(endpoint, mode="router")
    peer = None
    arm = None
    try:
        peer = bus.open_session(endpoint)
        arm = ScriptedArm(peer, ep)
        sim = start_sim("--speed", "max", "--lockstep-timeout", "2", zenoh=endpoint)
        end = time.monotonic() + 20
        while time.monotonic() < end and len(arm.states) < 5:
            time.sleep(0.05)
        assert len(arm.states) >= 5, "no arm state from the plant"
        peer.put(ep.key_arm_torque, b"UA\x02\x63 garbled torque")  # wrong schema version / length
        with autopilot(sim.port) as ap:
            t = ap.sync().time_usec
            for _ in range(30):
                ap.reply(t)
                t = ap.sensor().time_usec
        with arm.lock:
            states = list(arm.states)
        by_time = {s.time_us: s for s in states}
        assert t - STEP_US in by_time
        last = by_time[t - STEP_US]
        # the torque answering step k is applied over step k: reported with the state of step k+1
        assert (last.tau1, last.tau2) == pytest.approx(arm.tau)
        times = [s.time_us for s in states]
        assert all(b > a for a, b in zip(times, times[1:]))
        assert sim.terminate() == 0
        c = read_counters(sim.log_path)
        assert c["bad_torque"] == 1
        assert c["late_torque"] == 0 and c["late_replies"] == 0
        assert c["torque_in_lockstep"] >= 30  # each lockstep step waited for and got the torque of t_k
        assert c["arm_appeared"] == 1
    finally:
        if arm is not None:
            arm.close()
        if peer is not None:
            peer.close()
        router.close()


def test_arm_absent_no_wait_then_silent_arm_is_late(start_sim):
    endpoint = f"tcp/127.0.0.1:{free_port('tcp')}"
    ep = instance.endpoints(0, zenoh_router=endpoint)
    router = bus.open_session(endpoint, mode="router")
    peer = None
    arm = None
    try:
        sim = start_sim("--speed", "max", "--lockstep-timeout", "1.0", zenoh=endpoint)
        peer = bus.open_session(endpoint)
        with autopilot(sim.port) as ap:
            # no arm controller on the bus: lockstep on the MAVLink reply alone, torque held at 0
            t = ap.sync(quiet_s=0.4).time_usec
            for _ in range(20):
                ap.reply(t)
                m = ap.sensor()
                assert m.time_usec == t + STEP_US
                t = m.time_usec
            # an arm controller that is alive but never answers: each step waits out the bound, counted
            arm = ScriptedArm(peer, ep)
            arm.answer = False
            end = time.monotonic() + 20
            while time.monotonic() < end and len(arm.states) < 3:
                ap.reply(t)
                t = ap.sensor().time_usec
            assert len(arm.states) >= 3
            for _ in range(3):
                ap.reply(t)
                m = ap.sensor()
                assert m.time_usec == t + STEP_US  # the plant went on without the torque
                t = m.time_usec
        assert sim.terminate() == 0
        c = read_counters(sim.log_path)
        assert c["late_replies"] == 0
        assert c["late_torque"] >= 3
        assert c["torque_in_lockstep"] == 0
        assert "no arm torque" in sim.log_path.read_text()
    finally:
        if arm is not None:
            arm.close()
        if peer is not None:
            peer.close()
        router.close()

"""Stamps are checked, not trusted, and lockstep has a bounded trust (issue 13, parts 2 and 5;
docs/SECURITY.md), played as an attacker on loopback against real processes.

1. A hostile Zenoh session answers every arm state with torques stamped in the far future, one step
   ahead, in the past and with NaN, floods future-stamped NaN and real setpoints and future vehicle
   states: the paper's flight is bit for bit the undisturbed one (the determinism test's recorded
   flight), and the plant, the arm controller and the autopilot counted what they refused.
2. On one stack at ``--speed 1``, flying: a second connection to the plant port is refused while the
   autopilot is connected; a fake ``alive/arm`` token does not hide an arm controller that was killed
   (the arm-loss failsafe fires, the plant stops waiting for it, a joint command is refused with a
   STATUSTEXT); an autopilot replaced by a peer that answers once at 0.75 throttle and goes silent ends
   with the motors off within about 1 s of wall time.
3. ``uam-sitl up`` stops the whole stack with exit code 1 when a process is killed (``--on-death keep``:
   tests/integration/test_launcher.py).

The attacker opens its sessions with the tests' own helper (``uam_sitl.testing.zenoh_session_for``) and
the credentials of the roles whose keys it forges (the arm's, the autopilot's): the bus's access control
already turns away everyone else (tests/integration/test_security_zenoh.py). Every test bounds its wall time and cleans up.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import signal
import socket
import threading
import time

import pytest

from uam_sitl.contracts import codec
from ground_station.link import LinkError
from uam_sitl.contracts.mav import mavlink, new_mavlink
from uam_sitl.testing import free_port_offset, running_stack, zenoh_session_for

from .conftest import STEP_US, flight_series, fly_recorded, logged_counters, start_paper_mission, vehicle_link
from .test_launcher import START_TIMEOUT_S, Launcher, _pid_running
from .test_sim_process import ScriptedAutopilot

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

FULL_STEPS = 50_000_000 // STEP_US
FAR_FUTURE = 2**64 - 1
AHEAD_US = 1000 * STEP_US  # "from the future", far beyond any lag of the attacker's own callback
REACTION_S = 10.0


class HostileBus:
    """A Zenoh peer that, for every ``every``-th arm state t of instance 0, puts torques stamped
    2^64-1, t + AHEAD_US and t - 100 steps (in range: +1, -1 N m) and one of NaN stamped t, a
    future-stamped NaN setpoint and a future real one, and future vehicle states; it starts with 64
    future-stamped NaN setpoints (each of these once froze or emptied an input of the stack)."""

    def __init__(self, stack, instance: int = 0, every: int = 2) -> None:
        self.stack = stack
        self.ep = stack.endpoints(instance)
        self.every = every
        self.seen = 0
        self.puts = 0
        self._stack = contextlib.ExitStack()
        self._pubs = {}
        self._lock = threading.Lock()

    def __enter__(self) -> "HostileBus":
        ep = self.ep
        # the bus's access control lets only the arm role put torques and only the autopilot role
        # setpoints and vehicle states: this attacker holds those roles' credentials (a member gone
        # rogue), which is what the stamp checks must withstand
        arm = self._stack.enter_context(zenoh_session_for(self.stack, role="arm"))
        autopilot = self._stack.enter_context(zenoh_session_for(self.stack, role="autopilot"))
        self._pubs[ep.key_arm_torque] = arm.declare_publisher(ep.key_arm_torque)
        for key in (ep.key_arm_setpoint, ep.key_vehicle_state):
            self._pubs[key] = autopilot.declare_publisher(key)
        session = arm
        for i in range(64):
            self._put(ep.key_arm_setpoint, codec.ArmSetpoint(FAR_FUTURE - i, math.nan, math.nan).encode())
        session.declare_subscriber(ep.key_arm_state, self._on_arm_state)
        return self

    def __exit__(self, *exc) -> None:
        self._stack.close()

    def _put(self, key: str, data: bytes) -> None:
        self._pubs[key].put(data)
        self.puts += 1

    def _on_arm_state(self, sample) -> None:
        try:
            t = codec.ArmState.decode(sample.payload.to_bytes()).time_us
        except codec.CodecError:
            return
        with self._lock:
            self.seen += 1
            if self.seen % self.every:
                return
            ep = self.ep
            for stamp in (FAR_FUTURE, t + AHEAD_US, max(0, t - 100 * STEP_US)):
                self._put(ep.key_arm_torque, codec.ArmTorque(stamp, 1.0, -1.0).encode())
            self._put(ep.key_arm_torque, codec.ArmTorque(t, math.nan, math.nan).encode())
            self._put(ep.key_arm_setpoint, codec.ArmSetpoint(FAR_FUTURE - self.seen, math.nan, math.nan).encode())
            self._put(ep.key_arm_setpoint, codec.ArmSetpoint(t + AHEAD_US, 1.0, -1.0).encode())
            for stamp in (t + AHEAD_US, FAR_FUTURE):
                self._put(ep.key_vehicle_state, codec.VehicleState(stamp, (1.0, 1.0, 5.0, 0.5, 0.5, 0.5),
                                                                  (1.0,) * 6, (1.0,) * 6).encode())


def test_future_past_and_nan_stamped_inputs_change_nothing(paper_flight_max, tmp_path):
    attackers = []

    def attacker(stack):
        bus = HostileBus(stack)
        attackers.append(bus)
        return bus

    attacked = fly_recorded(tmp_path, speed="max", steps=FULL_STEPS + 5, timeout_s=180, attacker=attacker)
    assert attackers[0].seen > FULL_STEPS and attackers[0].puts > 3 * FULL_STEPS
    a = flight_series(paper_flight_max.conn, FULL_STEPS)
    b = flight_series(attacked.conn, FULL_STEPS)
    assert len(a) == len(b) == FULL_STEPS
    # the arm moved as the mission commanded (its joint commands were applied), in both flights alike
    arm_states = [v for k, _, _, v in attacked.zenoh.samples if k == attacked.endpoints.key_arm_state]
    assert max(abs(st.q1) for st in arm_states) > 0.4
    first = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), None)
    assert first is None, f"the attacked flight parts at step {first}: {a[first]} != {b[first]}"
    sim, arm = attacked.counters["sim-1"], attacked.counters["arm-1"]
    assert sim["torque_future"] > FULL_STEPS // 2 and sim["torque_past"] > 0 and sim["bad_torque"] > 0, sim
    assert sim["late_torque"] == 0 and sim["arm_not_answering"] == 0, sim
    assert arm["future_inputs"] > FULL_STEPS and arm["garbled_vehicle_state"] == 0, arm


# --- one flying stack at --speed 1 ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def flying(tmp_path_factory):
    """(stack, link): one vehicle at --speed 1, armed and flying the paper's mission."""
    with running_stack(speed="1", run_dir=str(tmp_path_factory.mktemp("security-lockstep"))) as stack:
        with vehicle_link(stack) as link:
            start_paper_mission(link)
            link.wait_for(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -0.3, 30,
                          "the vehicle climbing above 0.3 m")
            yield stack, link


def _statustext(link, text: str, timeout_s: float = REACTION_S):
    return link.wait_for(lambda m: m.get_type() == "STATUSTEXT" and text in m.text, timeout_s,
                         f"STATUSTEXT containing {text!r}")


def _wait_log(path, pattern: str, timeout_s: float, start: int = 0) -> re.Match:
    rx = re.compile(pattern)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = rx.search(open(path, errors="replace").read()[start:])
        if m:
            return m
        time.sleep(0.05)
    raise AssertionError(f"{path}: no line matching {pattern!r} within {timeout_s} s")


def test_a_second_connection_to_the_plant_port_is_refused(flying):
    stack, link = flying
    other = socket.create_connection(("127.0.0.1", stack.endpoints(0).sim_port), timeout=5)
    try:
        other.settimeout(REACTION_S)
        mav = new_mavlink(1, 1)
        other.sendall(mav.hil_actuator_controls_encode(0, [1.0] * 16, 0, 1).pack(mav))
        data = b""
        deadline = time.monotonic() + REACTION_S
        while time.monotonic() < deadline:
            try:
                chunk = other.recv(65536)
            except ConnectionResetError:  # closed unread: what it sent was never taken
                break
            if not chunk:
                break
            data += chunk
        assert not data, "the plant sent its step messages to a second client"
    finally:
        other.close()
    _wait_log(stack.children["sim-1"].log_path, r"rejected a second autopilot connection", 5)
    assert link.armed()  # the autopilot still flies the vehicle


def test_a_fake_alive_token_does_not_hide_a_killed_arm_controller(flying):
    stack, link = flying
    ep = stack.endpoints(0)
    sim_log = stack.children["sim-1"].log_path
    sim_start = os.path.getsize(sim_log)
    with zenoh_session_for(stack, role="arm") as z:  # the arm role's credentials: ACL allows the token
        token = z.liveliness().declare_token(ep.key_alive("arm"))
        try:
            time.sleep(0.5)
            t_kill = time.monotonic()
            stack.send_signal("arm-1", signal.SIGKILL)
            _statustext(link, "arm controller lost", 5.0)
            reaction = time.monotonic() - t_kill
            # the plant stopped waiting 0.5 s per step for it: the token alone does not hold the lockstep
            _wait_log(sim_log, r"not waiting for its torque", 5.0, sim_start)
            # and the autopilot judged it by the torques the plant applied, not by the token
            _wait_log(stack.children["autopilot-1"].log_path, r"arm controller NOT answering in lockstep", 5.0)
            assert reaction < 5.0
            with pytest.raises(LinkError, match="DENIED"):  # a joint command is refused, and the GCS told why
                link.command(mavlink.MAV_CMD_DO_SET_ACTUATOR, 0.5, 0.5)
            _statustext(link, "arm targets frozen")
            a = _sim_ms(link)
            time.sleep(1.0)
            assert _sim_ms(link) - a > 500, "the plant still waits for the dead arm controller"
        finally:
            token.undeclare()
    stack.restart("arm-1")
    _statustext(link, "arm controller alive", 20.0)


def _sim_ms(link) -> int:
    while link.next_messages(0.0):
        pass
    return link.wait_for(lambda m: m.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED"), REACTION_S,
                         "timestamped telemetry").time_boot_ms


def test_a_silent_lockstep_peer_ends_with_the_motors_off(flying):
    stack, link = flying
    sim_log = stack.children["sim-1"].log_path
    sim_start = os.path.getsize(sim_log)
    stack.send_signal("autopilot-1", signal.SIGKILL)
    sim_start += _wait_log(sim_log, r"autopilot \S+ disconnected", REACTION_S, sim_start).end()
    peer = ScriptedAutopilot(stack.endpoints(0).sim_port)  # takes the free plant port
    try:
        first = peer.sensor(timeout=REACTION_S)
        assert first is not None
        peer.reply(first.time_usec, (0.75, 0.75, 0.75, 0.75))  # one reply with the lockstep flag ...
        t_reply = time.monotonic()
        m = _wait_log(sim_log, r"no usable HIL_ACTUATOR_CONTROLS for ([\d.]+) s of wall time", 5.0, sim_start)
        stopped_after = time.monotonic() - t_reply
        assert 1.0 <= float(m.group(1)) < 1.6, m.group(0)  # ... then silent: motors off after 1 s wall
        assert stopped_after < 3.0
    finally:
        peer.close()
    _wait_log(sim_log, r"autopilot \S+ disconnected", REACTION_S, sim_start)  # the peer: motors off, free run
    stack.restart("autopilot-1")
    link.wait_heartbeat()


# --- the launcher ----------------------------------------------------------------------------------------

@pytest.mark.timeout(180)
def test_up_stops_the_stack_with_exit_code_1_when_a_process_is_killed(tmp_path):
    offset, zport = free_port_offset(1)
    launcher = Launcher(["--speed", "max", "--port-offset", str(offset), "--zenoh-port", str(zport),
                         "--run-dir", str(tmp_path)])
    try:
        launcher.wait_line(r"^READY", START_TIMEOUT_S)
        pids = launcher.child_pids()
        os.kill(pids["autopilot-1"], signal.SIGKILL)
        line = launcher.wait_line(r"process died: autopilot-1", 20)
        assert f"(pid {pids['autopilot-1']}) exit code -9 (SIGKILL)" in line
        launcher.wait_line(r"stopping the stack: autopilot-1 died", 10)
        assert launcher.proc.wait(timeout=30) == 1
        assert not [name for name, pid in pids.items() if _pid_running(pid)]
        for name in pids:
            if name != "autopilot-1":
                assert "stopped" in (tmp_path / f"{name}.log").read_text().strip().splitlines()[-1], name
    finally:
        launcher.kill_all()

"""``uam-sitl up`` and the ``Stack`` class on loopback: everything starts, endpoints are printed, each
vehicle's HEARTBEAT arrives with its own sysid, SIGTERM stops every child with complete logs, a dead
child is reported with its exit code and log tail.

The launcher runs in its own process group, killed in ``finally`` whatever happens, so a failing test
leaves nothing running; the ``Stack`` tests stop their stack in ``finally`` / ``with``.
"""

from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

from uam_sitl.orchestration.launcher import Stack, StackError
from uam_sitl.testing import (
    free_port_offset,
    mavlink_connection,
    mavlink_link,
    running_stack,
    sitl_stack,
    stack_options,
    wait_heartbeat,
    zenoh_session,
    zenoh_session_for,
)

pytestmark = pytest.mark.integration
START_TIMEOUT_S = 90.0


class Launcher:
    """``python -m uam_sitl.orchestration.cli up ...`` (= ``uam-sitl up``) with its merged output read by a thread."""

    def __init__(self, args: list[str]) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "uam_sitl.orchestration.cli", "up", *args], stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
                                     start_new_session=True)
        self.lines: list[str] = []
        self._q: queue.Queue = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))
            self._q.put(line)
        self._q.put(None)

    def wait_line(self, pattern: str, timeout: float) -> str:
        """The first new output line matching ``pattern``; AssertionError with the output after ``timeout``."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while True:
            try:
                line = self._q.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                line = ""
            if line is None or time.monotonic() > deadline:
                raise AssertionError(f"no line matching {pattern!r}; output:\n" + "\n".join(self.lines[-60:]))
            if rx.search(line):
                return line

    def child_pids(self) -> dict[str, int]:
        for line in self.lines:
            m = re.search(r"stack started in \S+: (.*)$", line)
            if m:
                return {name: int(pid) for name, pid in re.findall(r"([\w-]+)\[(\d+)\]", m.group(1))}
        return {}

    def kill_all(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        for pid in self.child_pids().values():
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass


def _pid_running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is not running: its parent has not reaped it yet
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.timeout(180)
def test_up_starts_two_vehicles_prints_endpoints_and_stops_on_sigterm(tmp_path):
    offset, zport = free_port_offset(2)
    run_dir = tmp_path / "run"
    launcher = Launcher(["--instances", "2", "--speed", "1", "--port-offset", str(offset), "--zenoh-port", str(zport),
                         "--run-dir", str(run_dir)])
    try:
        launcher.wait_line(r"^READY", START_TIMEOUT_S)
        out = "\n".join(launcher.lines)
        # the endpoint table: one row per instance with its sysid, sim, GCS and API ports and keys
        for i in range(2):
            row = next(line for line in launcher.lines if re.match(rf"^{i}\s+{i + 1}\s", line))
            assert f"127.0.0.1:{4560 + i + offset}" in row
            assert f"{14540 + i + offset} ({14580 + i + offset})" in row
            assert f"uam/{i + 1}/" in row
        assert f"tcp/127.0.0.1:{zport}" in out
        pids = launcher.child_pids()
        assert set(pids) == {"router", "sim-1", "autopilot-1", "arm-1", "sim-2", "autopilot-2", "arm-2"}
        # each vehicle speaks MAVLink with its own system id on its own API port
        stack = Stack(stack_options(instances=2, port_offset=offset, zenoh_port=zport))  # addresses only
        for i in range(2):
            with mavlink_connection(stack, i, timeout=30) as link:
                hb = link.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
                assert hb is not None and hb.get_srcSystem() == i + 1
        launcher.proc.send_signal(signal.SIGTERM)
        rc = launcher.proc.wait(timeout=15)
        assert rc == 0
        launcher.wait_line(r"stack stopped \(SIGTERM\)", 5)
        assert "SIGKILL" not in "\n".join(launcher.lines)  # every child ended within 5 s of SIGTERM
        assert not [name for name, pid in pids.items() if _pid_running(pid)]
        for name in pids:  # each log is complete: the SIGTERM it got, and its last line says it stopped
            text = (run_dir / f"{name}.log").read_text()
            assert "SIGTERM" in text, f"{name}.log:\n{text[-2000:]}"
            assert "stopped" in text.strip().splitlines()[-1], f"{name}.log:\n{text[-2000:]}"
        assert (run_dir / "state-1").is_dir() and (run_dir / "state-2").is_dir()
    finally:
        launcher.kill_all()


@pytest.mark.timeout(180)
def test_up_reports_a_killed_child_with_exit_code_and_log_tail(tmp_path):
    offset, zport = free_port_offset(1)
    launcher = Launcher(["--speed", "max", "--port-offset", str(offset), "--zenoh-port", str(zport),
                         "--run-dir", str(tmp_path), "--on-death", "keep"])
    try:
        launcher.wait_line(r"^READY", START_TIMEOUT_S)
        pids = launcher.child_pids()
        os.kill(pids["arm-1"], signal.SIGKILL)
        line = launcher.wait_line(r"process died: arm-1", 20)
        assert f"(pid {pids['arm-1']}) exit code -9" in line
        launcher.wait_line(r"arm controller 1 up", 5)  # the tail of arm-1.log follows
        assert launcher.proc.poll() is None  # the launcher and the other processes go on
        assert _pid_running(pids["sim-1"]) and _pid_running(pids["autopilot-1"])
        launcher.proc.send_signal(signal.SIGINT)
        assert launcher.proc.wait(timeout=15) == 0
    finally:
        launcher.kill_all()


@pytest.mark.timeout(60)
def test_stack_start_failure_names_the_process_and_stops_the_rest(tmp_path):
    stack = Stack(stack_options(processes=("arm",), run_dir=str(tmp_path),
                                extra_args=(("arm", ("--no-such-option",)),)))
    try:
        stack.start()
        with pytest.raises(StackError, match=r"arm-1 \(pid \d+\) exit code 2[\s\S]*--no-such-option"):
            stack.wait_ready(30)
    finally:
        codes = stack.stop()
    assert codes["arm-1"] == 2 and codes["router"] == 0
    assert not stack.alive()


@pytest.mark.timeout(120)
def test_running_stack_fixture_gives_heartbeat_and_zenoh_traffic(tmp_path):
    with running_stack(speed="max", run_dir=str(tmp_path)) as stack:
        ep = stack.endpoints(0)
        with mavlink_connection(stack, 0) as link:
            hb = wait_heartbeat(link, ep.sysid, 10)
            assert (hb.type, hb.autopilot) == (2, 12)  # QUADROTOR, PX4
        got = threading.Event()
        with zenoh_session_for(stack) as z:
            sub = z.declare_subscriber(ep.key_arm_state, lambda s: got.set())
            assert got.wait(20), "no arm state from the plant"
            sub.undeclare()
        pids = [c.pid for c in stack.children.values()]
    assert not [p for p in pids if _pid_running(p)]


@pytest.mark.timeout(150)
def test_pytest_fixtures_two_vehicles_link_and_session(sitl_stack, mavlink_link, zenoh_session):
    stack = sitl_stack(instances=2, speed="max")
    seen = {}
    z = zenoh_session(stack)
    events = [threading.Event(), threading.Event()]
    subs = [z.declare_subscriber(stack.endpoints(i).key_arm_state, lambda s, i=i: events[i].set()) for i in range(2)]
    for i in range(2):
        link = mavlink_link(stack, i)
        hb = wait_heartbeat(link, i + 1, 10)
        seen[i] = hb.get_srcSystem()
        assert events[i].wait(20), f"no arm state from vehicle {i + 1}"
    for sub in subs:
        sub.undeclare()
    assert seen == {0: 1, 1: 2}
    assert stack.alive()


@pytest.mark.timeout(60)
def test_router_command_fails_clearly_when_its_port_is_taken():
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        proc = subprocess.run([sys.executable, "-m", "uam_sitl.orchestration.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"],
                              capture_output=True, text=True, timeout=50)
    assert proc.returncode == 1
    assert f"cannot open a Zenoh router on tcp/127.0.0.1:{port}" in proc.stderr


@pytest.mark.timeout(60)
def test_up_bad_config_fails_naming_file_and_key_before_starting_anything(tmp_path):
    for text, key in (("[launcher]\ninstancez = 2\n", "instancez"), ("[launcher]\ninstances = 0\n", "instances")):
        bad = tmp_path / "bad-launcher.toml"
        bad.write_text(text)
        proc = subprocess.run([sys.executable, "-m", "uam_sitl.orchestration.cli", "up", "--config", str(bad),
                               "--run-dir", str(tmp_path / "run")], capture_output=True, text=True, timeout=50)
        assert proc.returncode == 2, proc.stderr
        assert key in proc.stderr
        assert "bad-launcher.toml" in proc.stderr
        assert not (tmp_path / "run").exists()  # nothing was started


def test_free_port_offset_skips_blocks_held_by_live_processes(tmp_path, monkeypatch):
    import socket

    from uam_sitl.orchestration import ports

    monkeypatch.setattr(ports, "RESERVATION_DIR", str(tmp_path))
    monkeypatch.setattr(ports, "_handed_out", set())
    def block_free(slot):  # the same test as free_port_offset's, the block's Zenoh port included
        offset = slot * ports.OFFSET_STEP
        tcp, udp = ports.stack_ports(2, offset)
        return all(ports._port_free(p, socket.SOCK_STREAM) for p in tcp + [ports.ZENOH_BASE + offset]) and \
            all(ports._port_free(p, socket.SOCK_DGRAM) for p in udp)

    free = [slot for slot in ports.OFFSET_SLOTS if block_free(slot)][:2]  # not in use by a test beside us
    slots = free + [slot for slot in ports.OFFSET_SLOTS if slot not in free]
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, timeout=30)
    dead_pid = int(dead.stdout)
    # every block but two held by a live process (our parent); one of the two by a dead one
    for slot in slots[2:]:
        (tmp_path / str(slot)).write_text(str(os.getppid()))
    (tmp_path / str(slots[1])).write_text(str(dead_pid))
    got = {ports.free_port_offset(2)[0] for _ in range(2)}
    assert got == {slots[0] * ports.OFFSET_STEP, slots[1] * ports.OFFSET_STEP}
    assert (tmp_path / str(slots[1])).read_text() == str(os.getpid())  # the dead owner's claim taken over
    offset = slots[0] * ports.OFFSET_STEP
    tcp, udp = ports.stack_ports(2, offset)
    assert len(set(tcp + udp)) == len(tcp + udp) == 2 + 1 + 3 * 2
    with socket.socket() as s:  # its ports really are free: a stack could bind them
        s.bind(("127.0.0.1", tcp[0]))

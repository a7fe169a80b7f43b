"""Stacks started by forking the warmed-up template (``StackOptions(fork_server=True)``, the default
on Linux): real processes on loopback, each with its own pid, log and exit code, reported and stopped
like exec'd ones (``fork_server=False``, checked beside them)."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from uam_sitl.orchestration import forkserver
from uam_sitl.orchestration.launcher import Stack, StackOptions
from uam_sitl.testing import free_port_offset

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120),
              pytest.mark.skipif(not forkserver.available(), reason="the forkserver start method is POSIX-only")]


def _stack(tmp_path, fork_server: bool = True, **kw) -> Stack:
    offset, zenoh_port = free_port_offset(1)
    return Stack(StackOptions(instances=1, speed="max", run_dir=str(tmp_path / "run"), port_offset=offset,
                              zenoh_port=zenoh_port, fork_server=fork_server, **kw))


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.mark.parametrize("fork_server", [True, False], ids=["forked", "exec"])
def test_stack_comes_up_logs_into_its_files_and_stops_with_exit_code_0(tmp_path, fork_server):
    stack = _stack(tmp_path, fork_server)
    try:
        stack.start()
        stack.wait_ready(60)
        pids = {c.name: c.pid for c in stack.children.values()}
        assert set(pids) == {"router", "sim-1", "autopilot-1", "arm-1"}
        assert len(set(pids.values())) == 4 and os.getpid() not in pids.values()
        assert all(c.running() for c in stack.children.values())
        names = {c.name: Path(f"/proc/{c.pid}/comm").read_text().strip() for c in stack.children.values()}
        if fork_server:  # named after their programs (the command line is the template's)
            assert names == {"router": "uam-router", "sim-1": "uam-sim-1", "autopilot-1": "uam-autopilot-1",
                             "arm-1": "uam-arm-1"}
        # each program's own start-up lines reach its own log (stdout/stderr redirected in the fork)
        deadline = time.monotonic() + 10
        while "PX4 simulator API listening" not in (tmp_path / "run" / "sim-1.log").read_text():
            assert time.monotonic() < deadline, "sim log has no start-up line"
            time.sleep(0.05)
        assert "autopilot sysid 1" in (tmp_path / "run" / "autopilot-1.log").read_text()
        assert "arm controller 1 up" in (tmp_path / "run" / "arm-1.log").read_text()
    finally:
        codes = stack.stop()
    assert codes == {"router": 0, "sim-1": 0, "autopilot-1": 0, "arm-1": 0}
    assert all(_gone(pid) for pid in pids.values())


def test_the_router_is_forked_once_the_template_has_forked(tmp_path, monkeypatch):
    """The first stack's router is a fresh interpreter, listening while the template loads; once the
    template has forked a process, the next stack's router is forked from it too, and both stacks
    come up and stop cleanly."""
    monkeypatch.setattr(forkserver, "_forked", False)  # as in a fresh starter
    first, second = _stack(tmp_path / "a"), _stack(tmp_path / "b")
    try:
        first.start()
        assert isinstance(first.children["router"].popen, subprocess.Popen)
        assert isinstance(first.children["sim-1"].popen, forkserver.ForkedProcess) and forkserver.loaded()
        first.wait_ready(60)
        second.start()
        assert isinstance(second.children["router"].popen, forkserver.ForkedProcess)
        assert Path(f"/proc/{second.children['router'].pid}/comm").read_text().strip() == "uam-router"
        second.wait_ready(60)
    finally:
        codes = [second.stop(), first.stop()]
    assert codes == [{"router": 0, "sim-1": 0, "autopilot-1": 0, "arm-1": 0}] * 2


def test_a_killed_forked_process_is_reported_with_its_exit_code_and_log(tmp_path):
    stack = _stack(tmp_path)
    try:
        stack.start()
        stack.wait_ready(60)
        stack.send_signal("arm-1", signal.SIGKILL)
        deadline = time.monotonic() + 10
        dead = []
        while not dead and time.monotonic() < deadline:
            dead = stack.poll_dead()
            time.sleep(0.02)
        assert [c.name for c in dead] == ["arm-1"]
        text = stack.describe_death(dead[0])
        assert "exit code -9" in text and "arm controller 1 up" in text
        assert stack.poll_dead() == []  # reported once
    finally:
        codes = stack.stop()
    assert codes["arm-1"] == -signal.SIGKILL and codes["sim-1"] == 0


def test_a_forked_process_with_a_bad_option_exits_2_with_the_usage_error_in_its_log(tmp_path):
    stack = _stack(tmp_path, extra_args=(("sim", ("--no-such-option",)),))
    try:
        stack.start()
        sim = stack.children["sim-1"]
        deadline = time.monotonic() + 20
        while sim.running() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert sim.returncode == 2  # as `python -m uam_sitl.sim.main --no-such-option`
        assert "--no-such-option" in sim.log_path.read_text()
    finally:
        stack.stop()


STARTER = """
import sys, time
from uam_sitl.orchestration.launcher import Stack, StackOptions
from uam_sitl.orchestration.forkserver import server_pid
if __name__ == "__main__":
    offset, zenoh_port = int(sys.argv[2]), int(sys.argv[3])
    stack = Stack(StackOptions(instances=1, speed="max", run_dir=sys.argv[1], port_offset=offset,
                               zenoh_port=zenoh_port, fork_server=True))
    stack.start()
    stack.wait_ready(60)
    print(server_pid(), *(c.pid for c in stack.children.values()), flush=True)
    time.sleep(600)
"""


def test_a_killed_starter_takes_the_template_and_every_forked_process_with_it(tmp_path):
    """SIGKILL leaves no chance to stop a stack: the template sees its starter's pipe close and ends,
    and each forked process gets SIGTERM from the kernel when the template goes (PR_SET_PDEATHSIG)."""
    import subprocess
    import sys

    script = tmp_path / "starter.py"
    script.write_text(STARTER)
    offset, zenoh_port = free_port_offset(1)
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path / "run"), str(offset), str(zenoh_port)],
                            stdout=subprocess.PIPE, text=True)
    pids: list[int] = []
    try:
        pids = [int(p) for p in proc.stdout.readline().split()]
        assert len(pids) == 5 and all(not _gone(p) for p in pids), pids
        proc.kill()
        proc.wait(10)
        deadline = time.monotonic() + 20
        while not all(_gone(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert all(_gone(p) for p in pids), [p for p in pids if not _gone(p)]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for p in pids:  # never leave one behind, even when the test failed
            if not _gone(p):
                os.kill(p, signal.SIGKILL)

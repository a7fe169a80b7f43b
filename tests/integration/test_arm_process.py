"""The ``uam-arm`` process on loopback: a router and the arm controller started by ``Stack``, the test
playing the plant over Zenoh. Every process is stopped at the end, pass or fail."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest

from uam_sitl.contracts.codec import ArmState, ArmTorque
from uam_sitl.orchestration.launcher import Stack
from uam_sitl.testing import stack_options, zenoh_session_for

pytestmark = pytest.mark.integration
STEP = 10_000


def _state(t_us: int, q1: float = 0.0) -> bytes:
    return ArmState(t_us, q1, 0.0, 0.0, 0.0, 0.0, 0.0).encode()


@pytest.mark.timeout(90)
def test_arm_process_answers_every_state_and_stops_on_sigterm(tmp_path):
    torques: list[ArmTorque] = []
    cond = threading.Condition()

    def on_torque(sample):
        with cond:
            torques.append(ArmTorque.decode(sample.payload.to_bytes()))
            cond.notify_all()

    def wait_for(pred, timeout=10.0):
        deadline = time.monotonic() + timeout
        with cond:
            while not pred():
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                cond.wait(left)
        return True

    n = 200
    with Stack(stack_options(processes=("arm",), run_dir=str(tmp_path), instances=2)) as stack:
        ep = stack.endpoints(1)  # the second vehicle: keys uam/2/...
        with zenoh_session_for(stack, role="plant") as z:  # this test plays the plant
            sub = z.declare_subscriber(ep.key_arm_torque, on_torque)
            other = z.declare_subscriber(stack.endpoints(0).key_arm_torque, lambda s: torques.append(None))
            pub = z.declare_publisher(ep.key_arm_state)
            deadline = time.monotonic() + 20
            while not pub.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.01)
            # until the controller's torque publisher reaches us, repeat the state of t=0
            while time.monotonic() < deadline:
                pub.put(_state(0))
                if wait_for(lambda: len(torques) > 0, 0.1):
                    break
            assert torques, "no torque from uam-arm"
            # an arm controller says it is here (liveliness token) once a plant listens to its torques
            # and the plant's states reach it: instance 2's now, instance 1's never (it heard no plant)
            alive: set = set()
            until = time.monotonic() + 10
            while ep.key_alive("arm") not in alive and time.monotonic() < until:
                alive = {str(r.ok.key_expr) for r in z.liveliness().get("uam/*/alive/arm", timeout=1.0) if r.ok}
            assert alive == {ep.key_alive("arm")}
            pub.put(b"garbage")
            with cond:
                torques.clear()
            for k in range(1, n + 1):
                pub.put(_state(k * STEP, q1=0.01))
            assert wait_for(lambda: sum(1 for t in torques if t is None or t.time_us > 0) >= n, 30.0)
            time.sleep(0.2)  # nothing more may come: one torque per state
            sub.undeclare()
            other.undeclare()
        codes = stack.stop()
    assert None not in torques, "instance 1's torque key got an answer: cross-talk"
    answered = [t for t in torques if t.time_us > 0]  # late answers to the t=0 probes left out
    assert [t.time_us for t in answered] == [k * STEP for k in range(1, n + 1)]
    assert all(abs(t.tau1) > 0 for t in answered)  # the law pulls joint 1 back to its target 0
    assert codes == {"router": 0, "arm-1": 0, "arm-2": 0}  # SIGTERM, not the SIGKILL after 5 s
    log = (tmp_path / "arm-2.log").read_text()
    assert "received SIGTERM" in log and "arm controller 2 stopped (SIGTERM)" in log
    assert "'garbled_arm_state': 1" in log
    assert "'arm_states': 0" in (tmp_path / "arm-1.log").read_text()


@pytest.mark.timeout(60)
def test_arm_process_bad_config_fails_naming_the_file(tmp_path):
    bad = tmp_path / "arm-bad.toml"
    bad.write_text("[arm]\nq1_max = \"high\"\n")
    proc = subprocess.run([sys.executable, "-m", "arm_controller.main", "--config", str(bad)],
                          capture_output=True, text=True, timeout=50)
    assert proc.returncode == 2
    assert "arm-bad.toml" in proc.stderr and "q1_max" in proc.stderr

"""A second ``uam-sitl up`` on the addresses of a running stack: one line naming the address and the
option that moves it, exit code 2, within 2 s, and nothing of it reaches the running stack (no
process starts: the running plant sees only its own arm controller's torques, one per arm state, and
its bus holds only its own three liveliness tokens)."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from tests.integration.conftest import ZenohTap
from uam_sitl.testing import sitl_stack  # noqa: F401 - fixture

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]
FAIL_WITHIN_S = 2.0


def _up(args: list[str], run_dir) -> tuple[subprocess.CompletedProcess, float]:
    started = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "uam_sitl.orchestration.cli", "up", *args, "--run-dir", str(run_dir)],
                          capture_output=True, text=True, timeout=30, stdin=subprocess.DEVNULL)
    return proc, time.monotonic() - started


def _alive_tokens(tap: ZenohTap) -> list[str]:
    replies = tap._session.liveliness().get("uam/*/alive/*", timeout=2.0)
    return sorted(str(r.ok.key_expr) for r in replies if r.ok is not None)


def test_second_up_on_the_same_addresses_fails_at_once_and_touches_nothing(sitl_stack, tmp_path):
    stack = sitl_stack(instances=1, speed="1")
    o = stack.options
    ep = stack.endpoints(0)
    with ZenohTap(stack.zenoh_endpoint, [ep.key_arm_torque, ep.key_arm_state], stack.zenoh_config_file()).open() as tap:
        tap.wait_for(lambda t: len(t.times(ep.key_arm_torque)) >= 20, 20, "torques of the running stack")
        tokens_before = _alive_tokens(tap)
        assert tokens_before == sorted(ep.key_alive(k) for k in ("sim", "autopilot", "arm"))

        cases = [  # (arguments, the line it must print)
            (["--port-offset", str(o.port_offset), "--zenoh-port", str(o.zenoh_port)],
             f"uam-sitl up: TCP 127.0.0.1:{o.zenoh_port} (Zenoh router) is in use: pass --zenoh-port P"),
            (["--port-offset", str(o.port_offset), "--zenoh-port", str(o.zenoh_port + 1)],
             f"uam-sitl up: TCP 127.0.0.1:{ep.sim_port} (plant of instance 0) is in use: pass --port-offset N "
             f"(or --zenoh-port P for the router)"),
        ]
        for n, (args, line) in enumerate(cases):
            run_dir = tmp_path / f"second-{n}"
            proc, wall_s = _up(args, run_dir)
            assert proc.returncode == 2, proc.stderr
            assert wall_s < FAIL_WITHIN_S, f"took {wall_s:.2f} s: {proc.stderr}"
            lines = proc.stderr.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith(line), proc.stderr
            assert not run_dir.exists()  # nothing was started, not even a log folder

        time.sleep(1.0)  # anything the second launch sent would have arrived by now
        assert _alive_tokens(tap) == tokens_before
        torques = tap.times(ep.key_arm_torque)
        states = set(tap.times(ep.key_arm_state))
    # one torque per arm state, each answering a state of this plant: no second arm controller
    assert len(torques) == len(set(torques)), "a torque stamp arrived twice: a foreign arm controller"
    assert set(torques) <= states | {min(torques)}  # the tap may have joined between a state and its torque
    assert stack.alive()

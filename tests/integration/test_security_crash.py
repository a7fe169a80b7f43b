"""Issue 13 part 4, as an attacker on the same machine: crash the vehicle and see that nothing dies.

One stack (real processes on loopback), in order:
1. A forced disarm at 2.5 m (COMPONENT_ARM_DISARM, param2 = 21196): the vehicle falls and crashes;
   every process runs on, the telemetry (LOCAL_POSITION_NED, the plant's arm state) stays finite, the
   vehicle rests on the ground, disarmed, and the plant logs the crash.
2. Attitude gains near their lower bound (in range) and a reposition flip it: STATUSTEXT CRITICAL
   "crash detected" and a disarm; the plant keeps stepping (sim time advances), every process runs.
   The failure detector's trigger times are short: the plant ends a pitch flip at 89 deg (a crash,
   its Euler angles' gimbal lock), about 0.1 s after 60 deg, before PX4's default 0.3 s.
"""

from __future__ import annotations

import math
import time

import pytest

from uam_sitl.contracts.mav import mavlink
from uam_sitl.testing import running_stack

from .conftest import ZenohTap, vehicle_link

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

M = mavlink
NAN = math.nan
FLIGHT_S = 90.0  # wall bound of a takeoff or a fall, generous for a loaded machine
FORCE_DISARM = 21196.0  # COMPONENT_ARM_DISARM param2: disarm in the air too (PX4's magic number)


@pytest.fixture(scope="module")
def stack_link(tmp_path_factory):
    with running_stack(speed="1", run_dir=str(tmp_path_factory.mktemp("crash"))) as stack:
        ep = stack.endpoints(0)
        with ZenohTap(stack.zenoh_endpoint, [ep.key_arm_state], stack.zenoh_config_file()) as ztap:
            with vehicle_link(stack) as link:
                link.wait_heartbeat()
                link.wait_healthy()
                yield stack, link, ztap


def _finite_position(m) -> bool:
    return all(math.isfinite(v) for v in (m.x, m.y, m.z, m.vx, m.vy, m.vz))


def _take_off(link) -> None:
    link.wait_heartbeat_state(armed=False, timeout_s=FLIGHT_S, what="disarmed")
    link.arm(True)
    link.command(M.MAV_CMD_NAV_TAKEOFF, *([NAN] * 7), name="TAKEOFF")  # NaN: MIS_TAKEOFF_ALT, 2.5 m
    link.wait_for(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -2.3, FLIGHT_S, "2.3 m reached")


def _resting(link, what: str):
    """LOCAL_POSITION_NED of the vehicle on the ground and still; every one seen on the way finite."""
    def rest(m):
        if m.get_type() != "LOCAL_POSITION_NED":
            return False
        assert _finite_position(m), f"non-finite LOCAL_POSITION_NED {m}"
        return abs(m.z) < 0.05 and abs(m.vz) < 0.01 and math.hypot(m.vx, m.vy) < 0.01
    return link.wait_for(rest, FLIGHT_S, what)


def _all_alive(stack) -> None:
    dead = stack.poll_dead()
    assert not dead and stack.alive(), "\n".join(stack.describe_death(c) for c in dead)


def _arm_states_finite_and_advancing(ztap, key: str) -> None:
    before = max(ztap.times(key), default=0)
    ztap.wait_for(lambda z: max(z.times(key), default=0) > before + 500_000, 30, "arm states 0.5 s of sim time on")
    with ztap.lock:
        values = [v for k, _, _, v in ztap.samples if k == key]
    assert ztap.bad == 0
    assert all(math.isfinite(x) for v in values for x in (v.q1, v.q2, v.dq1, v.dq2, v.tau1, v.tau2))


def test_a_forced_disarm_at_2_5_m_leaves_everything_running_and_the_vehicle_at_rest(stack_link):
    stack, link, ztap = stack_link
    _take_off(link)
    link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, FORCE_DISARM, name="forced DISARM")
    link.wait_heartbeat_state(armed=False, timeout_s=10, what="disarmed in the air")
    _resting(link, "the fallen vehicle resting on the ground")
    time.sleep(1.0)
    _all_alive(stack)
    assert not link.armed()
    _arm_states_finite_and_advancing(ztap, stack.endpoints(0).key_arm_state)
    sim_log = stack.children["sim-1"].log_path.read_text()
    assert "CRASH" in sim_log and "ground impact" in sim_log


def test_a_flip_says_crash_detected_disarms_and_the_plant_steps_on(stack_link):
    stack, link, ztap = stack_link
    _take_off(link)
    for name in ("ATT_ISMC_K1", "ATT_ISMC_K2", "ATT_ISMC_W"):
        link.set_param(name, 0.001, M.MAV_PARAM_TYPE_REAL32)  # in range, near the lower bound
    for name in ("FD_FAIL_R_TTRI", "FD_FAIL_P_TTRI"):
        link.set_param(name, 0.05, M.MAV_PARAM_TYPE_REAL32)
    # 2 m up and ~20 m north of home (47.397742, 8.545594, 488 m): the tilt towards it flips the vehicle
    link.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, 47.3979, 8.5456, 490.0, name="DO_REPOSITION")
    text = link.wait_for(lambda m: m.get_type() == "STATUSTEXT" and "crash detected" in m.text, FLIGHT_S,
                         "STATUSTEXT crash detected")
    assert text.severity == M.MAV_SEVERITY_CRITICAL
    link.wait_heartbeat_state(armed=False, timeout_s=10, what="disarmed after the crash")
    first = _resting(link, "the crashed vehicle resting on the ground").time_boot_ms
    later = link.wait_for(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms > first + 2000,
                          30, "sim time 2 s on")
    assert _finite_position(later)
    _all_alive(stack)
    _arm_states_finite_and_advancing(ztap, stack.endpoints(0).key_arm_state)
    for name, value in (("ATT_ISMC_K1", 8.0), ("ATT_ISMC_K2", 0.3), ("ATT_ISMC_W", 25.0),
                        ("FD_FAIL_R_TTRI", 0.3), ("FD_FAIL_P_TTRI", 0.3)):
        link.set_param(name, value, M.MAV_PARAM_TYPE_REAL32)

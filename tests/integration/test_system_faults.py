"""Faults in flight (issue 6, item 5), on one stack at ``--speed 1`` flying the paper's mission.

In order (one module stack; each test leaves the vehicle as the next one expects):
1. SIGKILL the arm controller: the plant and the autopilot go on (no hang: sim time advances), the
   autopilot holds (AUTO.LOITER) with a STATUSTEXT naming the arm controller; a restarted arm controller
   is seen alive and answers the arm states again.
2. A GCS that stops sending HEARTBEATs: after COM_DL_LOSS_T wall seconds, NAV_DLL_ACT (land) with a
   STATUSTEXT.
3. SIGKILL the plant: the autopilot keeps its HEARTBEAT, says the plant link is lost, disarms; a
   restarted plant is reconnected and sim time runs again.
4. SIGKILL the autopilot: the plant does not hang (it free-runs on, arm states keep coming and the arm
   controller keeps answering them); a restarted autopilot is heard again and drives lockstep again.
5. SIGTERM: every process ends within 5 s with exit code 0 and the last line of its log written.
"""

from __future__ import annotations

import signal
import time

import pytest

from uam_sitl.contracts.mav import PX4_MODES, mavlink, px4_custom_mode
from uam_sitl.testing import running_stack

from .conftest import SIGTERM_BOUND_S, ZenohTap, start_paper_mission, vehicle_link

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

REACTION_S = 10.0  # generous wall bound for a reaction that takes milliseconds (liveliness, TCP close)


@pytest.fixture(scope="module")
def flying(tmp_path_factory):
    """(stack, link, zenoh tap): one vehicle at --speed 1, armed and flying the paper's mission."""
    with running_stack(speed="1", run_dir=str(tmp_path_factory.mktemp("faults"))) as stack:
        ep = stack.endpoints(0)
        with ZenohTap(stack.zenoh_endpoint, [ep.key_arm_state, ep.key_arm_torque], stack.zenoh_config_file()) as ztap:
            with vehicle_link(stack) as link:
                start_paper_mission(link)
                link.wait_for(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -0.3, 30,
                              "the vehicle climbing above 0.3 m")
                yield stack, link, ztap


def drain(link) -> None:
    while link.next_messages(0.0):
        pass


def sim_now_ms(link) -> int:
    """The vehicle's clock (ms) from its newest telemetry."""
    drain(link)
    return link.wait_for(lambda m: m.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED"), REACTION_S,
                         "timestamped telemetry").time_boot_ms


def statustext(link, text: str):
    return link.wait_for(lambda m: m.get_type() == "STATUSTEXT" and text in m.text, REACTION_S,
                         f"STATUSTEXT containing {text!r}")


def heartbeat_mode(link, mode: str, timeout_s: float = REACTION_S):
    return link.wait_heartbeat_state(custom_mode=px4_custom_mode(*PX4_MODES[mode]), timeout_s=timeout_s, what=mode)


def sim_time_advances(link, wall_s: float = 1.0) -> int:
    """Sim ms the vehicle's clock moved over ``wall_s`` of wall time (telemetry time stamps)."""
    a = sim_now_ms(link)
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        link.next_messages(0.05)
    return sim_now_ms(link) - a


def arm_state_advances(ztap, key: str, wall_s: float = 1.0) -> tuple[int, int]:
    """(newest arm-state time before, after ``wall_s``) as the plant publishes them (us)."""
    before = max(ztap.times(key), default=0)
    time.sleep(wall_s)
    return before, max(ztap.times(key), default=0)


def test_arm_controller_killed_in_flight_holds_and_resumes(flying):
    stack, link, ztap = flying
    ep = stack.endpoints(0)
    stack.send_signal("arm-1", signal.SIGKILL)
    statustext(link, "arm controller lost")
    heartbeat_mode(link, "AUTO.LOITER")
    assert link.armed()
    assert sim_time_advances(link) > 500, "the stack hung after the arm controller died"
    t_kill = max(ztap.times(ep.key_arm_state))

    stack.restart("arm-1")
    statustext(link, "arm controller alive")
    ztap.wait_for(lambda z: any(t > t_kill for t in z.times(ep.key_arm_torque)), REACTION_S,
                  "torques from the restarted arm controller")
    # the restarted controller answers every new state with the torque of the same step
    newer = sorted(t for t in ztap.times(ep.key_arm_torque) if t > t_kill)
    assert set(newer) <= set(ztap.times(ep.key_arm_state))


def test_gcs_heartbeat_loss_triggers_nav_dll_act(flying):
    stack, link, _ = flying
    assert link.armed(), "the vehicle must be flying for the link-loss action"
    link.set_param("COM_DL_LOSS_T", 1.0, mavlink.MAV_PARAM_TYPE_REAL32)
    link.set_param("NAV_DLL_ACT", 3, mavlink.MAV_PARAM_TYPE_INT32)  # 3 = land (PX4 numbering)
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    end = time.monotonic() + 2.0
    while time.monotonic() < end:  # a GCS heard at 5 Hz ...
        link.send(hb)
        link.next_messages(0.2)
    # ... then silent: the vehicle lands after COM_DL_LOSS_T (wall) and says why
    text = statustext(link, "GCS link lost")
    assert "AUTO.LAND" in text.text
    heartbeat_mode(link, "AUTO.LAND")


def test_plant_killed_the_autopilot_keeps_talking_and_reconnects(flying):
    stack, link, _ = flying
    stack.send_signal("sim-1", signal.SIGKILL)
    statustext(link, "plant link lost")
    link.wait_heartbeat_state(armed=False, timeout_s=REACTION_S, what="disarmed after the plant link loss")
    # the autopilot never hangs: its HEARTBEAT keeps coming (wall time) without a plant
    beats = 0
    end = time.monotonic() + 2.5
    while time.monotonic() < end:
        beats += sum(1 for m in link.next_messages(0.1) if m.get_type() == "HEARTBEAT")
    assert beats >= 2

    stack.restart("sim-1")
    statustext(link, "plant link up")
    assert sim_time_advances(link) > 500, "sim time does not run after the plant restarted"


def test_autopilot_killed_the_plant_free_runs_and_lockstep_resumes(flying):
    stack, link, ztap = flying
    ep = stack.endpoints(0)
    stack.send_signal("autopilot-1", signal.SIGKILL)
    time.sleep(0.2)
    before, after = arm_state_advances(ztap, ep.key_arm_state, 1.5)
    assert after > before, "the plant stopped stepping when the autopilot died"
    answered = set(ztap.times(ep.key_arm_torque))
    assert any(t > before for t in answered), "the arm controller stopped answering"

    stack.restart("autopilot-1")
    link.wait_heartbeat()
    assert sim_time_advances(link) > 500, "no telemetry time from the restarted autopilot"
    log = (stack.run_dir / "sim-1.log").read_text()
    assert log.count("autopilot connected") >= 2, "the plant never saw the autopilot reconnect"


def test_sigterm_ends_every_process_within_5_s_with_complete_logs(flying):
    stack, _, _ = flying
    children = list(stack.children.values())
    vehicles = [c for c in children if c.kind != "router"]
    t0 = time.monotonic()
    for c in vehicles:
        c.popen.send_signal(signal.SIGTERM)
    codes = {}
    for c in vehicles:
        try:
            codes[c.name] = c.popen.wait(timeout=max(0.1, t0 + SIGTERM_BOUND_S - time.monotonic()))
        except Exception:  # noqa: BLE001 - reported below; the fixture's stop() kills it
            codes[c.name] = None
    router = stack.children["router"]
    router.popen.send_signal(signal.SIGTERM)
    try:
        codes["router"] = router.popen.wait(timeout=SIGTERM_BOUND_S)
    except Exception:  # noqa: BLE001
        codes["router"] = None
    assert codes == {c.name: 0 for c in children}, f"exit codes after SIGTERM (None: still running): {codes}"
    for c in children:
        lines = [l for l in c.log_path.read_text(errors="replace").splitlines() if l.strip()]
        assert any("SIGTERM" in l for l in lines), f"{c.name}: the log does not show the SIGTERM"
        assert "stopped" in lines[-1] or "closed" in lines[-1], f"{c.name}: last log line {lines[-1]!r}"

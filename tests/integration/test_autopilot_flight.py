"""Flying the autopilot over MAVLink, and its failsafes, against real processes (uam-sim + uam-autopilot).

Waits are bounded generously (the machine is shared); what is asserted is behaviour, never speed.
"""

from __future__ import annotations

import math
import threading
import time

import pytest

from uam_sitl.contracts.mav import decode_param_value as decode_value

from .autopilot_support import HEALTH_BITS, PREARM_BIT, AutopilotStack, M, zenoh_router

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

OFFBOARD = 6
TAKEOFF_ALT = 2.5  # MIS_TAKEOFF_ALT default


def _armed(hb) -> bool:
    return bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def _ready(c) -> None:
    assert c.wait_heartbeat(60) is not None, "no HEARTBEAT"
    assert c.wait_sensors_healthy(HEALTH_BITS | PREARM_BIT, 60) is not None, "never healthy/armable"


def _rel_alt(c, cond, timeout):
    return c.wait("GLOBAL_POSITION_INT", timeout, lambda g: cond(g.relative_alt / 1000.0))


@pytest.fixture
def flying_stack(tmp_path):
    with AutopilotStack(tmp_path, speed="2") as st:
        with st.client("api") as c:
            _ready(c)
            yield st, c


def test_arm_takeoff_actuator_land_autodisarm(flying_stack):
    st, c = flying_stack
    ack = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert c.wait_heartbeat(5, _armed) is not None
    ack = c.command(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))  # NaN altitude -> MIS_TAKEOFF_ALT
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    hb = c.wait_heartbeat(5, lambda h: ((h.custom_mode >> 16) & 0xFF, (h.custom_mode >> 24) & 0xFF) == (4, 2))
    assert hb is not None, "AUTO.TAKEOFF not shown"
    assert _rel_alt(c, lambda a: a > 0.9 * TAKEOFF_ALT, 90) is not None, "never reached the takeoff altitude"
    assert c.wait("EXTENDED_SYS_STATE", 10, lambda e: e.landed_state == M.MAV_LANDED_STATE_IN_AIR) is not None

    # joint 1 to +0.5 of its range (ARM_Q1_MIN/MAX = -pi/2..pi/2 -> pi/4), joint 2 left as it is (NaN)
    ack = c.command(M.MAV_CMD_DO_SET_ACTUATOR, 0.5, math.nan)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    sp = c.wait("NAMED_VALUE_FLOAT", 10, lambda n: n.name == "q1_sp" and abs(n.value - math.pi / 4) < 0.02)
    assert sp is not None, "q1_sp never went to pi/4"

    ack = c.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert c.wait("EXTENDED_SYS_STATE", 120, lambda e: e.landed_state == M.MAV_LANDED_STATE_ON_GROUND) is not None
    assert c.wait_heartbeat(60, lambda h: not _armed(h)) is not None, "no auto-disarm after landing"


def test_offboard_needs_a_stream_and_falls_back_to_hold(flying_stack):
    st, c = flying_stack
    ack = c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD, 0)
    assert ack is not None and ack.result != M.MAV_RESULT_ACCEPTED, "OFFBOARD accepted without setpoints"

    stop = threading.Event()

    def stream():  # MAVSDK-style: position setpoint at 20 Hz, type mask 2552
        while not stop.is_set():
            c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 2552, 0.0, 0.0, -1.5,
                                                     0, 0, 0, 0, 0, 0, 0.0, 0)
            time.sleep(0.05)

    th = threading.Thread(target=stream, daemon=True)
    th.start()
    try:
        time.sleep(1.5)
        ack = c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, OFFBOARD, 0)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert c.wait_heartbeat(5, lambda h: (h.custom_mode >> 16) & 0xFF == OFFBOARD) is not None
        ack = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        pos = c.wait("LOCAL_POSITION_NED", 90, lambda p: abs(p.z + 1.5) < 0.1 and abs(p.x) < 0.2 and abs(p.y) < 0.2)
        assert pos is not None, "offboard position setpoint not reached"
        tgt = c.wait("POSITION_TARGET_LOCAL_NED", 5)
        assert tgt is not None and abs(tgt.z + 1.5) < 1e-3
    finally:
        stop.set()
        th.join(2)
    mark = c.mark()
    hb = c.wait_heartbeat(30, lambda h: (h.custom_mode >> 16) & 0xFF != OFFBOARD)
    assert hb is not None, "setpoint loss did not leave OFFBOARD"
    assert _armed(hb)
    assert c.since(mark, "STATUSTEXT", lambda s: "offboard" in s.text.lower()) or \
        c.wait("STATUSTEXT", 5, lambda s: "offboard" in s.text.lower()) is not None
    ack = c.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED


def test_gcs_heartbeat_loss_is_reported(flying_stack):
    st, c = flying_stack
    v = c.set_param("COM_DL_LOSS_T", 1.0, M.MAV_PARAM_TYPE_REAL32)
    assert v is not None and v.param_value == pytest.approx(1.0)
    c.heartbeat()
    mark = c.mark()
    # no more heartbeats from us: after 1 s of wall time the vehicle says so
    text = c.wait("STATUSTEXT", 10, lambda s: "GCS link lost" in s.text)
    assert text is not None, [s.text for s in c.since(mark, "STATUSTEXT")]
    c.heartbeat()
    assert c.wait("STATUSTEXT", 10, lambda s: "GCS link regained" in s.text) is not None


def test_plant_link_loss_and_return(tmp_path):
    with AutopilotStack(tmp_path) as st, st.client("api") as c:
        _ready(c)
        st.stop_process("sim")
        assert c.wait("STATUSTEXT", 10, lambda s: "plant link lost" in s.text) is not None
        st_msg = c.wait("SYS_STATUS", 10, lambda s: (s.onboard_control_sensors_health & HEALTH_BITS) != HEALTH_BITS)
        assert st_msg is not None, "sensors still reported healthy without the plant"
        ack = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result != M.MAV_RESULT_ACCEPTED, "armed without a plant"
        st.start_sim()
        assert c.wait("STATUSTEXT", 60, lambda s: "plant link up" in s.text) is not None
        assert c.wait_sensors_healthy(HEALTH_BITS, 30) is not None
        hb = c.wait_heartbeat(5)
        assert not _armed(hb)


def test_params_persist_across_restart(tmp_path):
    with AutopilotStack(tmp_path, sim=False) as st:
        with st.client("api") as c:
            assert c.wait_heartbeat(60) is not None
            v = c.set_param("PID_KP", 41.5, M.MAV_PARAM_TYPE_REAL32)
            assert v is not None and v.param_value == pytest.approx(41.5)
            v = c.set_param("UAM_CTRL", 2, M.MAV_PARAM_TYPE_INT32)
            assert decode_value(v.param_value, M.MAV_PARAM_TYPE_INT32) == 2
        assert st.stop_process("autopilot") == 0
        assert (st.state_dir / "params.json").exists()
        st.start_autopilot()
        with st.client("api") as c:
            assert c.wait_heartbeat(60) is not None
            assert c.read_param("PID_KP").param_value == pytest.approx(41.5)
            assert decode_value(c.read_param("UAM_CTRL").param_value, M.MAV_PARAM_TYPE_INT32) == 2
    log = st.log_text("autopilot")
    assert "stopped (SIGTERM)" in log and "counters" in log


def test_controller_option_sets_uam_ctrl(tmp_path):
    with AutopilotStack(tmp_path, sim=False, extra_args=("--controller", "smc")) as st, st.client("api") as c:
        assert c.wait_heartbeat(60) is not None
        assert decode_value(c.read_param("UAM_CTRL").param_value, M.MAV_PARAM_TYPE_INT32) == 1


def test_bad_config_fails_at_start_naming_it(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[autopilot]\nno_such_key = 3\n")
    import subprocess

    from .autopilot_support import BIN

    r = subprocess.run([str(BIN / "uam-autopilot"), "--config", str(bad), "--no-zenoh", "--port-offset", "0",
                        "--state-dir", str(tmp_path / "s")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "bad.toml" in r.stderr and "no_such_key" in r.stderr


def test_arm_controller_liveliness_over_zenoh(tmp_path):
    """The autopilot on the bus: arming needs the arm controller alive; its loss is reported; the
    autopilot publishes the vehicle state every step, the (unchanged) arm setpoint once per sim second,
    and shows joint state as telemetry."""
    from uam_sitl.contracts import codec

    with AutopilotStack(tmp_path, zenoh=True) as st:
        with zenoh_router(st.zenoh_router) as z:
            ep = st.ep
            got = {"vehicle": 0, "setpoint": 0}
            subs = [z.declare_subscriber(ep.key_vehicle_state, lambda s: got.__setitem__("vehicle", got["vehicle"] + 1)),
                    z.declare_subscriber(ep.key_arm_setpoint, lambda s: got.__setitem__("setpoint", got["setpoint"] + 1))]
            try:
                with st.client("api") as c:
                    assert c.wait_heartbeat(60) is not None
                    assert c.wait_sensors_healthy(HEALTH_BITS, 60) is not None
                    ack = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                    assert ack is not None and ack.result != M.MAV_RESULT_ACCEPTED, "armed without arm controller"
                    token = z.liveliness().declare_token(ep.key_alive("arm"))
                    assert c.wait("STATUSTEXT", 20, lambda s: "arm controller alive" in s.text) is not None
                    assert c.wait_sensors_healthy(PREARM_BIT, 20) is not None
                    pub = z.declare_publisher(ep.key_arm_state)
                    for _ in range(50):
                        pub.put(codec.ArmState(0, 0.25, -0.5, 0, 0, 0, 0).encode())
                        pub.put(b"garbage")  # dropped and counted
                        q1 = c.wait("NAMED_VALUE_FLOAT", 0.2, lambda n: n.name == "q1" and abs(n.value - 0.25) < 1e-9)
                        if q1 is not None:
                            break
                    assert q1 is not None, "arm state not shown as NAMED_VALUE_FLOAT q1"
                    token.undeclare()
                    assert c.wait("STATUSTEXT", 10, lambda s: "arm controller lost" in s.text) is not None
                    alive = z.liveliness().get(ep.key_alive("autopilot"), timeout=5.0)
                    assert any(r.ok is not None for r in alive), "autopilot liveliness token not found"
                    pub.undeclare()
                    deadline = time.monotonic() + 20  # at least 2.5 s of sim time on the bus
                    while got["vehicle"] < 250 and time.monotonic() < deadline:
                        time.sleep(0.05)
            finally:
                for s in subs:
                    s.undeclare()
            assert got["vehicle"] >= 250
            # the disarmed vehicle's joint setpoint never changes: refreshed each second of sim time
            # (every 100 steps), not sent every step
            assert 2 <= got["setpoint"] <= got["vehicle"] // 100 + 1
    log = st.log_text("autopilot")
    assert "dropped arm state payload" in log


def _local_item(seq, command, p1=0.0, p2=0.0, p3=0.0, p4=math.nan, north=0.0, east=0.0, down=0.0,
                frame=M.MAV_FRAME_LOCAL_NED):
    return M.MAVLink_mission_item_int_message(1, 1, seq, frame, command, 0, 1, p1, p2, p3, p4, int(round(north * 1e4)),
                                              int(round(east * 1e4)), down, M.MAV_MISSION_TYPE_MISSION)


def test_mission_runs_on_arming_with_reached_and_complete(flying_stack):
    """The paper's flow: select AUTO.MISSION while disarmed, arm: the mission starts on the arming tick;
    MISSION_ITEM_REACHED for every item in order, MISSION_CURRENT ends COMPLETE, the joint target is set."""
    st, c = flying_stack
    items = [
        _local_item(0, M.MAV_CMD_NAV_TAKEOFF, down=-1.0),
        _local_item(1, M.MAV_CMD_NAV_WAYPOINT, p1=0.5, p2=0.2, north=0.5, down=-1.0),
        _local_item(2, M.MAV_CMD_DO_SET_ACTUATOR, p1=0.5, p2=math.nan, p4=0.0, frame=M.MAV_FRAME_MISSION),
        _local_item(3, M.MAV_CMD_NAV_DELAY, p1=1.0, p2=-1, p3=-1, p4=-1, frame=M.MAV_FRAME_MISSION),
        _local_item(4, M.MAV_CMD_NAV_LAND, north=0.5, down=0.0),
    ]
    c.mav.mission_count_send(1, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
    while True:
        m = c.recv_until(lambda x: x.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), 5.0)
        assert m is not None, "mission upload stalled"
        if m.get_type() == "MISSION_ACK":
            break
        c.mav.send(items[m.seq])
    assert m.type == M.MAV_MISSION_ACCEPTED, f"mission refused: {m.type}"
    ack = c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 4)  # AUTO.MISSION
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    mark = c.mark()
    ack = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    done = c.wait("MISSION_CURRENT", 180, lambda m: m.mission_state == M.MISSION_STATE_COMPLETE)
    assert done is not None, "mission never reported COMPLETE"
    reached = [m.seq for m in c.since(mark, "MISSION_ITEM_REACHED")]
    assert reached == sorted(set(reached)) and set(range(len(items) - 1)) <= set(reached), reached
    assert any(n.name == "q1_sp" and abs(n.value - math.pi / 4) < 0.02 for n in c.since(mark, "NAMED_VALUE_FLOAT"))
    assert c.wait_heartbeat(60, lambda h: not _armed(h)) is not None, "no auto-disarm after the mission's land"


def test_set_mode_message_is_acked_and_applied(flying_stack):
    st, c = flying_stack
    posctl = 3 << 16
    c.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, posctl)
    ack = c.wait("COMMAND_ACK", 5, lambda a: a.command == M.MAV_CMD_DO_SET_MODE)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert c.wait_heartbeat(5, lambda h: (h.custom_mode >> 16) & 0xFF == 3) is not None
    c.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 77 << 16)  # no such mode
    ack = c.wait("COMMAND_ACK", 5, lambda a: a.command == M.MAV_CMD_DO_SET_MODE)
    assert ack is not None and ack.result != M.MAV_RESULT_ACCEPTED
    assert c.wait_heartbeat(5, lambda h: (h.custom_mode >> 16) & 0xFF == 3) is not None


def test_port_clash_fails_at_start_naming_the_port(tmp_path):
    import socket
    import subprocess

    from uam_sitl.contracts.instance import endpoints
    from uam_sitl.testing import free_port_offset

    from .autopilot_support import BIN

    offset, _ = free_port_offset(1)
    ep = endpoints(0, port_offset=offset)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as squatter:
        squatter.bind(("127.0.0.1", ep.api_local_port))  # e.g. a second vehicle with the same instance
        r = subprocess.run([str(BIN / "uam-autopilot"), "--port-offset", str(offset), "--no-zenoh",
                            "--state-dir", str(tmp_path / "s")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    assert f"127.0.0.1:{ep.api_local_port}" in r.stderr and "api link" in r.stderr


def test_hil_state_quaternion_as_state_source(tmp_path):
    """``--state-source hil_state``: the vehicle flies on the quantised HIL_STATE_QUATERNION instead."""
    with AutopilotStack(tmp_path, speed="2", extra_args=("--state-source", "hil_state")) as st, \
            st.client("api") as c:
        _ready(c)
        ack = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        ack = c.command(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7))
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        pos = c.wait("LOCAL_POSITION_NED", 90, lambda p: p.z < -0.9 * TAKEOFF_ALT)
        assert pos is not None, "no takeoff on the HIL_STATE_QUATERNION state"
        # positions come from degE7 / mm: multiples of the quantum (about 1.1 cm north, 1 mm down)
        assert abs(pos.z * 1000 - round(pos.z * 1000)) < 1e-2

"""One joint law for the vehicle and the arm, through the processes: a PARAM_SET of UAM_CTRL over
MAVLink reaches the arm controller (``uam/S/arm/control``), which puts it in force and acknowledges
it (``uam/S/arm/control_ack``); telemetry (NAMED_VALUE_FLOAT ``arm_ctrl``) names the law on the arm,
and a configuration the arm refuses is reported as a WARNING STATUSTEXT."""

from __future__ import annotations

import threading
import time

import pytest

from uam_sitl.contracts.mav import encode_param_value as encode_value
from uam_sitl.contracts.codec import ArmControl, ArmControlAck
from uam_sitl.contracts.mav import mavlink

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]
STEP_US = 10_000  # the plant's step


def _wait_named(conn, name: str, value: float, timeout: float):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = conn.recv_match(type="NAMED_VALUE_FLOAT", blocking=True, timeout=0.5)
        if m is not None and m.name == name and m.value == value:
            return m
    return None


def _wait_statustext(conn, needle: str, timeout: float):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = conn.recv_match(type="STATUSTEXT", blocking=True, timeout=0.5)
        if m is not None and needle in m.text:
            return m
    return None


def test_param_set_uam_ctrl_changes_the_law_on_the_arm_and_a_refusal_is_reported(
        sitl_stack, mavlink_link, zenoh_session):
    stack = sitl_stack(speed="4")
    ep = stack.endpoints(0)
    z = zenoh_session(stack, role="autopilot")  # it forges a configuration below, as the autopilot could
    seen: dict[str, list] = {"control": [], "ack": []}
    cond = threading.Condition()

    def recorder(kind, codec_cls):
        def on_sample(sample):
            with cond:
                seen[kind].append(codec_cls.decode(sample.payload.to_bytes()))
                cond.notify_all()
        return on_sample

    z.declare_subscriber(ep.key_arm_control, recorder("control", ArmControl))
    z.declare_subscriber(ep.key_arm_control_ack, recorder("ack", ArmControlAck))
    # declared last on this session: once the autopilot's vehicle states reach it, the autopilot knows
    # of the subscribers above too (a put before that would be lost)
    flowing = threading.Event()
    z.declare_subscriber(ep.key_vehicle_state, lambda sample: flowing.set())
    assert flowing.wait(20), "no vehicle state from the autopilot"
    conn = mavlink_link(stack, 0)

    # at start the arm controller was told the law the vehicle flies with, and said so
    assert _wait_named(conn, "arm_ctrl", 0.0, 20) is not None, "telemetry never named the arm's law (ismc)"

    conn.mav.param_set_send(ep.sysid, 1, b"UAM_CTRL", encode_value(2, mavlink.MAV_PARAM_TYPE_INT32),
                            mavlink.MAV_PARAM_TYPE_INT32)
    with cond:
        # both, in either order: the test hears the two publishers over different routes
        assert cond.wait_for(lambda: any(a.accepted and a.controller == "pid" for a in seen["ack"])
                             and any(c.controller == "pid" for c in seen["control"]), 20), \
            f"no acknowledgement of pid from the arm: {seen}"
        sent = [c for c in seen["control"] if c.controller == "pid"]
        ack = next(a for a in seen["ack"] if a.controller == "pid")
    assert len(sent) == 1 and sent[0].index == 2 and ack.seq == sent[0].seq
    # set after the autopilot's step t_j, the flight law flies it from t_{j+1}; the arm from the answer
    # made with the vehicle state of t_{j+1}, the one to t_{j+2}: a sim-time rule, the same in every run
    assert ack.time_us == sent[0].time_us + 2 * STEP_US
    assert _wait_named(conn, "arm_ctrl", 2.0, 20) is not None, "telemetry did not follow the arm's law"

    # a configuration the arm refuses (its UAM_CTRL index names another law): the law stays, and the
    # autopilot tells the operator
    forged = ArmControl(999, 0, "smc", 0, sent[0].ismc, sent[0].pid)
    z.put(ep.key_arm_control, forged.encode())
    with cond:
        assert cond.wait_for(lambda: any(a.seq == 999 for a in seen["ack"]), 20)
        refusal = next(a for a in seen["ack"] if a.seq == 999)
    assert not refusal.accepted and refusal.controller == "pid" and "UAM_CTRL 0 is not smc" in refusal.reason
    text = _wait_statustext(conn, "arm refused law", 20)
    assert text is not None and text.severity == mavlink.MAV_SEVERITY_WARNING

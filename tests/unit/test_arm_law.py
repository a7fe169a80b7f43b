"""One joint law for the vehicle and the arm: the ``uam/S/arm/control`` payloads, the arm
controller's checking, swapping and acknowledging (``arm_controller.law``, through ``ArmNode``),
and the autopilot's follow-up (``autopilot.arm_link.ArmLawReport``)."""

import dataclasses
import math
import struct

import pytest

from arm_controller.config import ArmConfig
from arm_controller.law import LawInForce, build_joint_law, control_config_for
from arm_controller.node import ArmNode
from autopilot.arm_link import ArmLawReport, control_message, joint_law_params
from uam_sitl.contracts import codec
from uam_sitl.contracts.codec import ArmControl, ArmControlAck, ArmSetpoint, ArmState
from uam_sitl.contracts.instance import endpoints
from uam_sitl.control.config import ControlConfig, PidGains, joint_gains
from uam_sitl.control.registry import config_with_params
from uam_sitl.testing import BusSample

STEP = 10_000
PAPER = ((5.0, 0.3, 20.0, 0.6, 0.4), (35.0, 15.0, 4.5))


def _arm(t_us: int, q1: float = 0.0) -> ArmState:
    return ArmState(t_us, q1, 0.0, 0.0, 0.0, 0.0, 0.0)


def _control(seq: int, t_us: int, name: str = "pid", index: int | None = None, ismc=PAPER[0], pid=PAPER[1]):
    index = ("ismc", "smc", "pid").index(name) if index is None else index
    return ArmControl(seq, t_us, name, index, tuple(ismc), tuple(pid))


# --- the payloads ---------------------------------------------------------------------------------------
def test_control_and_ack_round_trip():
    ctl = _control(7, 123_000, "smc")
    assert ArmControl.decode(ctl.encode()) == ctl
    ack = ArmControlAck(7, 140_000, False, "ismc", 0, "UAM_CTRL 2 is not smc")
    assert ArmControlAck.decode(ack.encode()) == ack
    long = ArmControlAck(1, 0, False, "pid", 2, "é" * 40)  # cut to the field, on a character boundary
    assert ArmControlAck.decode(long.encode()).reason == "é" * 24


def test_garbled_and_non_finite_controls_do_not_decode():
    good = _control(1, 0).encode()
    for bad in (b"", b"garbage", good[:-1], good + b"\0", b"UA\x05\x02" + good[4:],  # truncated, long, version
                codec.ArmTorque(0, 1.0, 2.0).encode()):  # a valid payload of another kind
        with pytest.raises(codec.CodecError):
            ArmControl.decode(bad)
    for value in (math.nan, math.inf):
        raw = bytearray(good)
        struct.pack_into("<d", raw, 4 + 4 + 8 + 1 + codec.NAME_LEN, value)  # ismc k1
        with pytest.raises(codec.CodecError, match="non-finite"):
            ArmControl.decode(bytes(raw))
    raw = bytearray(good)
    raw[4 + 4 + 8 + 1] = 0xFF  # the name is not ASCII
    with pytest.raises(codec.CodecError):
        ArmControl.decode(bytes(raw))
    count_at = 4 + 4 + 8 + 1 + codec.NAME_LEN + 8 * 8
    raw = bytearray(good)
    raw[count_at] = codec.MAX_LAW_PARAMS + 1  # more plug-in parameters than the payload holds
    with pytest.raises(codec.CodecError, match="law parameters"):
        ArmControl.decode(bytes(raw))
    raw[count_at] = 1  # one listed, but its name is empty
    with pytest.raises(codec.CodecError, match="empty"):
        ArmControl.decode(bytes(raw))


def test_a_plugin_law_travels_with_its_parameters():
    ctl = ArmControl(3, 10_000, "my_plugin_law", 3, (5.0, 0.3, 20.0, 0.6, 0.4), (35.0, 15.0, 4.5),
                     (("MY_GAIN", 2.5), ("MY_RATE", 0.125)))
    back = ArmControl.decode(ctl.encode())
    assert back == ctl and back.law_params == (("MY_GAIN", 2.5), ("MY_RATE", 0.125))
    too_many = dataclasses.replace(ctl, law_params=tuple((f"P{i}", 1.0) for i in range(codec.MAX_LAW_PARAMS + 1)))
    with pytest.raises(codec.CodecError, match="at most"):
        too_many.encode()
    nan = dataclasses.replace(ctl, law_params=(("MY_GAIN", math.nan),))
    with pytest.raises(codec.CodecError, match="non-finite"):
        ArmControl.decode(nan.encode())


def test_the_autopilot_sends_the_joint_gains_it_flies_with():
    cfg = config_with_params(ControlConfig(), {"UAM_CTRL": 2, "PID_KP": 40.0})
    ctl = control_message(3, 50_000, cfg)
    assert (ctl.seq, ctl.time_us, ctl.controller, ctl.index) == (3, 50_000, "pid", 2)
    assert ctl.pid == (40.0, 15.0, 4.5) and ctl.ismc == PAPER[0]
    # what the arm makes of it is the same joint law
    assert joint_gains(control_config_for(ctl, ControlConfig())) == joint_gains(cfg)
    assert {"UAM_CTRL", "ISMC_K1", "ISMC_LAMBDA", "PID_KD"} <= joint_law_params()
    assert "ATT_PID_KP" not in joint_law_params() and "UAM_SHAPE_T" not in joint_law_params()


def test_forged_controls_are_refused_with_a_reason():
    base = ControlConfig()
    for ctl, why in ((_control(1, 0, "pid", index=0), "UAM_CTRL 0 is not pid"),
                     (_control(1, 0, "lqr", index=0), "unknown controller"),
                     (_control(1, 0, "pid", pid=(-1.0, 0.0, 0.0)), "kp")):
        with pytest.raises(ValueError, match=why):
            control_config_for(ctl, base)


# --- the arm controller's side --------------------------------------------------------------------------
class _Law:
    """A law that records its gains in its torque (tau1 = kind number, tau2 = kp) and its calls."""

    def __init__(self, cfg: ControlConfig) -> None:
        self.cfg = cfg
        self.calls = 0
        self.updates = 0

    def update(self, t_us, arm_state, vehicle_state, arm_setpoint):
        self.calls += 1
        return float(("ismc", "smc", "pid").index(self.cfg.controller)), float(joint_gains(self.cfg)[1].kp)

    def update_config(self, cfg: ControlConfig) -> None:
        self.updates += 1
        self.cfg = cfg


def _node(base: ControlConfig = ControlConfig()) -> tuple[ArmNode, list]:
    acks: list = []
    node = ArmNode(ArmConfig(), endpoints(0), _Law(base), control=base, build_law=_Law)
    node.on_ack = acks.append
    return node, acks


def test_a_new_law_comes_in_force_at_its_step_with_fresh_state_and_is_acknowledged():
    node, acks = _node()
    first = node.law
    for k in range(3):
        node.answer(_arm(k * STEP))
    node.push_control(_control(1, 2 * STEP, "pid"))  # set when the autopilot had done t_2
    assert node.answer(_arm(3 * STEP)).tau1 == 0.0  # t_{k-1} = t_2: its vehicle state is of the old law
    assert acks == []
    torque = node.answer(_arm(4 * STEP))  # t_{k-1} = t_3, after the change: the new law
    assert torque.tau1 == 2.0 and node.law is not first  # a new kind: a new law (fresh integrals)
    assert acks == [ArmControlAck(1, 4 * STEP, True, "pid", 2, "")]
    assert node.counters["controls"] == 1 and node.counters["controls_accepted"] == 1
    assert node.counters["law_switches"] == 1


def test_new_gains_of_the_same_kind_go_into_the_law_in_force():
    node, acks = _node(dataclasses.replace(ControlConfig(), controller="pid"))
    law = node.law
    node.answer(_arm(0))
    node.push_control(_control(1, 0, "pid", pid=(50.0, 15.0, 4.5)))
    node.answer(_arm(STEP))
    assert node.answer(_arm(2 * STEP)).tau2 == 50.0
    assert node.law is law and law.updates == 1  # integrals kept, as the flight law keeps its own
    assert [a.accepted for a in acks] == [True]


def test_the_law_already_in_force_is_acknowledged_and_left_alone():
    node, acks = _node()
    law = node.law
    node.answer(_arm(0))
    node.push_control(control_message(1, 0, ControlConfig()))  # the start-up message of a normal run
    node.answer(_arm(STEP))
    node.answer(_arm(2 * STEP))
    assert node.law is law and law.updates == 0 and node.counters["law_switches"] == 0
    assert acks == [ArmControlAck(1, 2 * STEP, True, "ismc", 0, "")]


def test_a_forged_control_is_refused_at_once_and_the_law_stays():
    node, acks = _node()
    law = node.law
    node.answer(_arm(0))
    node.push_control(_control(5, 0, "pid", index=1))
    assert acks == [ArmControlAck(5, 0, False, "ismc", 0, "UAM_CTRL 1 is not pid")]
    for k in range(1, 4):
        assert node.answer(_arm(k * STEP)).tau1 == 0.0
    assert node.law is law and node.counters["controls_refused"] == 1


def test_garbled_control_payloads_are_dropped_counted_and_the_node_keeps_answering():
    node, acks = _node()

    raw = bytearray(_control(1, 0).encode())
    struct.pack_into("<d", raw, 4 + 4 + 8 + 1 + 8, math.nan)
    for data in (b"junk", bytes(raw)):
        node._on_control(BusSample(data))
    assert node.counters["garbled_control"] == 2 and node.counters["controls"] == 0 and acks == []
    assert node.answer(_arm(0)).tau1 == 0.0


def test_without_a_control_config_every_control_is_refused():
    node = ArmNode(ArmConfig(), endpoints(0), _Law(ControlConfig()))
    acks: list = []
    node.on_ack = acks.append
    node.push_control(_control(1, 0))
    assert len(acks) == 1 and not acks[0].accepted and "no control configuration" in acks[0].reason


def test_a_law_that_cannot_be_built_is_refused_at_its_step_and_the_law_in_force_stays():
    def broken(cfg):
        raise RuntimeError("no model")

    law = _Law(ControlConfig())
    law_in_force = LawInForce(law, ControlConfig(), build=broken)
    assert law_in_force.offer(_control(1, 0, "pid"), None) is None
    [ack] = law_in_force.due(STEP, 2 * STEP)
    assert not ack.accepted and ack.controller == "ismc" and "no model" in ack.reason
    assert law_in_force.law is law and law_in_force.counters["law_switches"] == 0


def test_a_plant_restart_puts_waiting_controls_in_force():
    law_in_force = LawInForce(_Law(ControlConfig()), ControlConfig(), build=_Law)
    assert law_in_force.offer(_control(1, 9 * STEP), None) is None
    assert law_in_force.due(5 * STEP, 6 * STEP) == []  # not yet its step
    acks = law_in_force.flush(0)
    assert [a.seq for a in acks] == [1] and law_in_force.controller == "pid"


def test_the_real_joint_law_is_built_from_a_control_config():
    law = build_joint_law(dataclasses.replace(ControlConfig(), controller="pid", joint_pid=PidGains(kp=20.0)))
    assert law.config.controller == "pid" and joint_gains(law.config)[1].kp == 20.0
    tau = law.update(0, _arm(0), None, ArmSetpoint(0, 0.5, 0.0))
    assert all(math.isfinite(v) for v in tau)


# --- the autopilot's side -------------------------------------------------------------------------------
def test_the_autopilot_reports_a_refusal_a_missing_ack_and_a_change_on_the_arm():
    report = ArmLawReport(timeout_us=1_000_000)
    ctl = report.sent(0, ControlConfig())
    assert report.poll(999_999) == []
    assert report.on_ack(ArmControlAck(ctl.seq, 20_000, True, "ismc", 0)) == []  # the first answer: no news
    assert report.in_force_index == 0 and report.outstanding is None
    pid = report.sent(2_000_000, dataclasses.replace(ControlConfig(), controller="pid"))
    assert report.on_ack(ArmControlAck(pid.seq, 2_020_000, True, "pid", 2)) == [(6, "arm law pid in force")]
    smc = report.sent(3_000_000, dataclasses.replace(ControlConfig(), controller="smc"))
    [(severity, text)] = report.on_ack(ArmControlAck(smc.seq, 3_000_000, False, "pid", 2, "no"))
    assert severity == 4 and "refused" in text and report.in_force_index == 2
    late = report.sent(4_000_000, ControlConfig())
    assert report.poll(4_999_999) == []
    [(severity, text)] = report.poll(5_000_000)
    assert severity == 4 and f"seq {late.seq}" in text
    assert report.poll(9_000_000) == []  # reported once
    assert report.counters["control_ack_timeouts"] == 1 and report.counters["controls_refused"] == 1
    report.forget()
    assert report.in_force_index is None

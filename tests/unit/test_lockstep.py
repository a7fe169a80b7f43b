"""``uam_sitl.contracts.lockstep``: which stamped input answers which step (the t_{k-1} rules), over
lists and over ``StampedBuffer``s."""

from __future__ import annotations

from uam_sitl.contracts import codec, lockstep
from uam_sitl.contracts.stamped import StampedBuffer


def _vs(t):
    return codec.VehicleState(t, (0.0,) * 6, (0.0,) * 6)


def _buffer(samples, maxlen=8):
    buf = StampedBuffer(maxlen)
    for s in samples:
        buf.insert(s)
    return buf


def test_input_rules_take_the_newest_stamped_before_t_k():
    hist = [_vs(0), _vs(10_000), _vs(20_000)]
    assert lockstep.newest_before(hist, 20_000).time_us == 10_000
    assert lockstep.newest_before(hist, 20_001).time_us == 20_000
    assert lockstep.newest_before(hist, 0) is None and lockstep.newest_before([], 5) is None
    assert lockstep.flight_control_arm_state(hist, 30_000).time_us == 20_000
    assert lockstep.joint_control_vehicle_state(hist, 30_000, max_age_us=10_000).time_us == 20_000
    assert lockstep.joint_control_vehicle_state(hist, 30_001, max_age_us=10_000) is None  # too old: hold
    sps = [codec.ArmSetpoint(t, 0.1, 0.2) for t in (0, 10_000, 20_000)]
    assert [sp.time_us for sp in lockstep.setpoints_due(sps, 20_000)] == [0, 10_000]


def test_the_rules_give_the_same_answers_over_a_stamped_buffer():
    times = (0, 10_000, 20_000)
    hist, buf = [_vs(t) for t in times], _buffer([_vs(t) for t in reversed(times)])  # arrived newest first
    for t_k in (0, 5_000, 10_000, 20_000, 20_001, 30_000, 40_000):
        assert lockstep.newest_before(buf, t_k) == lockstep.newest_before(hist, t_k)
        assert (lockstep.joint_control_vehicle_state(buf, t_k, 10_000)
                == lockstep.joint_control_vehicle_state(hist, t_k, 10_000))
        assert lockstep.setpoints_due(buf, t_k) == lockstep.setpoints_due(hist, t_k)


def test_setpoints_due_are_the_leading_ones_and_a_buffer_drops_them():
    buf = _buffer([codec.ArmSetpoint(t, 0.1, 0.2) for t in (0, 10_000, 20_000, 30_000)])
    due = lockstep.setpoints_due(buf, 20_000)
    assert [sp.time_us for sp in due] == [0, 10_000]
    buf.drop_oldest(len(due))
    assert [sp.time_us for sp in buf] == [20_000, 30_000]
    assert lockstep.setpoints_due(buf, 20_000) == []
    buf.drop_oldest(5)  # more than there are: all of them, no error
    assert len(buf) == 0 and lockstep.setpoints_due(buf, 10**9) == []


def test_reversed_buffer_is_newest_first_and_a_snapshot():
    buf = _buffer([_vs(t) for t in (30, 10, 20)])
    it = reversed(buf)
    buf.insert(_vs(40))  # a sample arriving while a rule reads does not disturb it
    assert [s.time_us for s in it] == [30, 20, 10]
    assert [s.time_us for s in reversed(buf)] == [40, 30, 20, 10]

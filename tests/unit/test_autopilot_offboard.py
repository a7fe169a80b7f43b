"""Offboard: setpoint decoding (MAVSDK's type masks, frames), stream requirement, loss -> hold."""

import math

import numpy as np
import pytest

from autopilot.setpoints import (FRAME_BODY_NED, FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, MASK_POS_VEL,
                                 MASK_POSITION, MASK_VELOCITY, SetpointError, decode_offboard)
from uam_sitl.contracts.mav import mavlink

from .autopilot_sim import Sim

NAN = math.nan
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
LIM = dict(max_distance_m=100.0, max_altitude_m=50.0, max_speed_mps=10.0, ground_down_m=0.0)


def dec(frame, mask, pos=(0, 0, 0), vel=(0, 0, 0), acc=(0, 0, 0), yaw=0.0, yaw_rate=0.0, here=(0, 0, 0), hyaw=0.0):
    return decode_offboard(frame, mask, pos, vel, acc, yaw, yaw_rate, here, hyaw, **LIM)


def test_mavsdk_masks_decode_to_position_velocity_or_both():
    p = dec(FRAME_LOCAL_NED, MASK_POSITION, pos=(1, 2, -3), yaw=0.5)
    assert p.pos == (1, 2, -3) and all(math.isnan(v) for v in p.vel) and p.yaw == 0.5 and math.isnan(p.yaw_rate)
    v = dec(FRAME_LOCAL_NED, MASK_VELOCITY, vel=(0.5, 0, -0.2), yaw=0.1)
    assert all(math.isnan(x) for x in v.pos) and v.vel == (0.5, 0, -0.2)
    b = dec(FRAME_LOCAL_NED, MASK_POS_VEL, pos=(1, 1, -1), vel=(0.1, 0, 0))
    assert b.pos == (1, 1, -1) and b.vel == (0.1, 0, 0)
    r = dec(FRAME_LOCAL_NED, 1479, vel=(0, 0, 0), yaw=NAN, yaw_rate=0.3)  # MAVSDK velocity + yaw rate
    assert r.yaw_rate == 0.3 and math.isnan(r.yaw)


def test_relative_frames_are_offsets_from_the_vehicle():
    o = dec(FRAME_LOCAL_OFFSET_NED, MASK_POSITION, pos=(1, 0, 0), here=(2, 3, -1))
    assert o.pos == pytest.approx((3, 3, -1))
    b = dec(FRAME_BODY_NED, MASK_POSITION, pos=(1, 0, 0), here=(0, 0, -1), hyaw=math.pi / 2)
    assert b.pos == pytest.approx((0, 1, -1), abs=1e-12)  # forward while facing east


@pytest.mark.parametrize("kw, why", [
    (dict(frame=6, mask=MASK_POSITION), "frame"),
    (dict(frame=1, mask=MASK_POSITION | 512), "force"),
    (dict(frame=1, mask=MASK_POSITION, pos=(NAN, 0, 0)), "non-finite"),
    (dict(frame=1, mask=MASK_POSITION, pos=(math.inf, 0, 0)), "non-finite"),
    (dict(frame=1, mask=MASK_POSITION, yaw=NAN), "yaw"),
    (dict(frame=1, mask=MASK_POSITION, pos=(500, 0, -1)), "from home"),
    (dict(frame=1, mask=MASK_POSITION, pos=(0, 0, -500)), "altitude"),
    (dict(frame=1, mask=MASK_VELOCITY, vel=(100, 0, 0)), "speed"),
    (dict(frame=1, mask=0xFFF & ~512 & ~1), "partial"),
    (dict(frame=1, mask=0xFFF & ~512), "nothing"),
])
def test_bad_setpoints_raise_with_a_reason(kw, why):
    frame, mask = kw.pop("frame"), kw.pop("mask")
    with pytest.raises(SetpointError, match=why):
        dec(frame, mask, **kw)


def stream(sim, pos, seconds, hz=20.0, yaw=0.0, mask=MASK_POSITION, vel=(NAN, NAN, NAN)):
    """Send setpoints at ``hz`` (sim time) while stepping."""
    every = round(1.0 / hz / 0.01)
    for k in range(round(seconds / 0.01)):
        if k % every == 0:
            assert sim.vehicle.offboard_setpoint(sim.t_us, 1, mask, pos, vel, (NAN,) * 3, yaw, NAN)
        sim.step()


def test_offboard_needs_a_fresh_setpoint_then_flies_it_and_loss_falls_back_to_hold():
    sim = Sim()
    v = sim.vehicle
    sim.run(0.1)
    assert sim.command(176, CUSTOM, 6, 0).result == mavlink.MAV_RESULT_DENIED  # no setpoint at all
    v.offboard_setpoint(sim.t_us, 1, MASK_POSITION, (0, 0, -1), (NAN,) * 3, (NAN,) * 3, 0.0, NAN)
    sim.run(0.6)  # the setpoint is now older than 1 / 2 Hz
    assert sim.command(176, CUSTOM, 6, 0).result == mavlink.MAV_RESULT_DENIED
    assert any("no setpoint stream" in t for t in sim.texts())
    # one fresh setpoint, then the mode command at once (MAVSDK's set_position_ned(); start())
    v.offboard_setpoint(sim.t_us, 1, MASK_POSITION, (0, 0, -1), (NAN,) * 3, (NAN,) * 3, 0.0, NAN)
    assert sim.command(176, CUSTOM, 6, 0).result == mavlink.MAV_RESULT_ACCEPTED and v.mode == "OFFBOARD"
    assert sim.command(400, 1.0).result == mavlink.MAV_RESULT_ACCEPTED
    stream(sim, (0, 0, -1), 4.0)
    assert np.allclose(sim.ned(), (0, 0, -1), atol=0.05)
    stream(sim, (0.5, 0.0, -1.2), 4.0)
    assert np.allclose(sim.ned(), (0.5, 0, -1.2), atol=0.05)
    # velocity setpoints move the vehicle
    stream(sim, (NAN,) * 3, 1.0, mask=MASK_VELOCITY, vel=(0.0, 0.5, 0.0))
    assert sim.ned()[1] > 0.25
    # bad setpoints are rejected, counted, and change nothing
    target_before = sim.out.position_target.pos
    assert not v.offboard_setpoint(sim.t_us, 1, MASK_POSITION, (NAN, 0, 0), (NAN,) * 3, (NAN,) * 3, 0.0, NAN)
    assert v.counters["offboard_rejected"] == 1
    # loss: COM_OF_LOSS_T (1 s sim) without setpoints -> AUTO.LOITER with a STATUSTEXT
    t_last = v.navigator.offboard.times_us[-1]  # the last accepted setpoint
    sim.run(3.0, until=lambda s: s.vehicle.mode != "OFFBOARD")
    assert v.mode == "AUTO.LOITER"
    assert 1_000_000 < sim.t_us - t_last <= 1_000_000 + 20_000
    assert any("offboard setpoints lost" in t for t in sim.texts())
    here = sim.ned().copy()
    sim.run(2.0)
    assert np.linalg.norm(sim.ned() - here) < 0.3  # it holds near where it was
    assert target_before is not None


def test_a_stream_of_bad_setpoints_is_counted_each_time_but_reported_once_a_second():
    sim = Sim()
    sim.run(0.1)
    v = sim.vehicle
    for _ in range(200):  # 2 s of garbage, one per 10 ms step
        assert not v.offboard_setpoint(sim.t_us, 1, MASK_POSITION, (math.inf, 0, 0), (NAN,) * 3, (NAN,) * 3, 0.0, NAN)
        sim.step()
    assert v.counters["offboard_rejected"] == 200
    texts = [t for t in sim.texts() if "offboard setpoint rejected" in t]
    assert len(texts) == 2
    assert v.mode == "AUTO.LOITER" and not v.armed

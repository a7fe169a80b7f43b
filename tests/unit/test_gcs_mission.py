"""The paper's mission as the ground station uploads it: built from uam_sitl.scenario.sequence, joint targets
normalised over the vehicle's joint ranges, encoded as MISSION_ITEM_INT in MAV_FRAME_LOCAL_NED."""

import math

import pytest

from ground_station.paper import (LOCAL_XY_SCALE, JointLimits, build_mission, mission_messages, normalise,
                                  sequence_start)
from uam_sitl.contracts.mav import mavlink, new_mavlink
from uam_sitl.scenario.sequence import DURATION_US, paper_targets

LIMITS = JointLimits(-math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2)
WP, DELAY, ACT = mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_DELAY, mavlink.MAV_CMD_DO_SET_ACTUATOR


def test_normalise_maps_range_to_minus_one_one():
    assert normalise(-1.0, -1.0, 3.0) == -1.0
    assert normalise(3.0, -1.0, 3.0) == 1.0
    assert normalise(1.0, -1.0, 3.0) == 0.0
    assert normalise(math.pi / 6, -math.pi / 2, math.pi / 2) == pytest.approx(1.0 / 3.0)


@pytest.mark.parametrize("q, lo, hi", [(2.0, -1.0, 1.0), (0.0, 1.0, 1.0), (0.0, 1.0, -1.0), (0.0, math.nan, 1.0)])
def test_normalise_rejects_out_of_range_and_bad_ranges(q, lo, hi):
    with pytest.raises(ValueError):
        normalise(q, lo, hi)


def test_paper_mission_sequence():
    items = build_mission(paper_targets(), LIMITS, acceptance_radius_m=100.0)
    assert [it.command for it in items] == [WP, DELAY, WP, DELAY, WP, DELAY, ACT, DELAY, ACT, DELAY]
    wps = [it for it in items if it.command == WP]
    assert [(w.x, w.y, w.z) for w in wps] == [(0.0, 0.0, -1.0), (0.0, 1.0, -1.0), (1.0, 1.0, -1.0)]
    assert all(w.param4 == pytest.approx(30.0) and w.param2 == 100.0 for w in wps)
    assert all(w.frame == mavlink.MAV_FRAME_LOCAL_NED for w in wps)
    delays = [it.param1 for it in items if it.command == DELAY]
    assert delays == [10.0] * 5 and sum(delays) == DURATION_US / 1e6
    act1, act2 = [it for it in items if it.command == ACT]
    assert act1.param1 == pytest.approx(normalise(math.pi / 6, LIMITS.q1_min, LIMITS.q1_max))
    assert math.isnan(act1.param2)
    assert math.isnan(act2.param1)
    assert act2.param2 == pytest.approx(normalise(math.pi / 4, LIMITS.q2_min, LIMITS.q2_max))


def test_joint_targets_use_the_vehicle_ranges():
    narrow = JointLimits(0.0, math.pi / 3, 0.0, math.pi / 2)
    act1, act2 = [it for it in build_mission(paper_targets(), narrow, acceptance_radius_m=5.0) if it.command == ACT]
    assert act1.param1 == pytest.approx(0.0)   # pi/6 is the middle of [0, pi/3]
    assert act2.param2 == pytest.approx(0.0)   # pi/4 is the middle of [0, pi/2]


def test_target_outside_joint_range_is_an_error():
    with pytest.raises(ValueError, match="outside the joint range"):
        build_mission(paper_targets(), JointLimits(-0.1, 0.1, -1, 1), acceptance_radius_m=5.0)


def test_mission_messages_encode_local_ned_int_and_round_trip():
    items = build_mission(paper_targets(), LIMITS, acceptance_radius_m=100.0)
    msgs = mission_messages(items, sysid=3)
    assert [m.seq for m in msgs] == list(range(len(items)))
    assert msgs[0].current == 1 and all(m.current == 0 for m in msgs[1:])
    encoder, decoder = new_mavlink(255, 190), new_mavlink(1, 1)
    decoded = [decoder.parse_buffer(m.pack(encoder))[0] for m in msgs]
    wp3 = decoded[4]
    assert wp3.get_type() == "MISSION_ITEM_INT" and wp3.target_system == 3
    assert (wp3.x, wp3.y, wp3.z) == (int(1.0 * LOCAL_XY_SCALE), int(1.0 * LOCAL_XY_SCALE), pytest.approx(-1.0))
    assert wp3.mission_type == mavlink.MAV_MISSION_TYPE_MISSION
    assert math.isnan(decoded[6].param2) and decoded[6].command == ACT


def test_sequence_start_requires_telemetry():
    assert sequence_start(1_230_000) == 1_230_000
    with pytest.raises(RuntimeError):
        sequence_start(None)


def test_flown_targets_carry_the_float32_rounding_of_do_set_actuator():
    from ground_station.paper import flown_targets

    flown = flown_targets(LIMITS)
    paper = paper_targets()
    assert [(f.time_us, f.x, f.y, f.z, f.yaw) for f in flown] == [(p.time_us, p.x, p.y, p.z, p.yaw) for p in paper]
    assert flown[3].q1 != paper[3].q1 and flown[3].q1 == pytest.approx(paper[3].q1, abs=1e-6)
    assert flown[0].q1 == 0.0 and flown[4].q2 == pytest.approx(math.pi / 4, abs=1e-6)

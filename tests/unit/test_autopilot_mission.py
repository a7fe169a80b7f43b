"""Mission store validation and the executor on sim time, flown in-process with the real plant."""

import math

import numpy as np
import pytest

from autopilot.mission import (MISSION_STATE_ACTIVE, MISSION_STATE_COMPLETE, MISSION_STATE_NOT_STARTED,
                               MissionCurrent, MissionItem, MissionItemReached, MissionStore,
                               item_from_float_fields, item_position_ned)
from uam_sitl.contracts import geo
from uam_sitl.scenario import sequence as scenario
from uam_sitl.contracts.mav import mavlink, px4_custom_mode

from .autopilot_sim import Sim, mav_command, mav_set_mode

LOCAL = mavlink.MAV_FRAME_LOCAL_NED
MIS = mavlink.MAV_FRAME_MISSION
WP, DELAY, ACT = mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_DELAY, mavlink.MAV_CMD_DO_SET_ACTUATOR
NAN = math.nan


def wp(seq, n, e, d, yaw_deg=NAN, radius=1000.0, hold=0.0):
    return MissionItem(seq, LOCAL, WP, 1 if seq == 0 else 0, 1, hold, radius, 0.0, yaw_deg,
                       int(round(n * 1e4)), int(round(e * 1e4)), d)


def delay(seq, s):
    return MissionItem(seq, MIS, DELAY, 0, 1, s, -1.0, -1.0, -1.0, 0, 0, 0.0)


def act(seq, p1, p2):
    return MissionItem(seq, MIS, ACT, 0, 1, p1, p2, NAN, NAN, 0, 0, 0.0)


def norm(q, lo=-math.pi / 2, hi=math.pi / 2):
    return 2.0 * (q - lo) / (hi - lo) - 1.0


def paper_mission():
    """The ground station's sequence (INTERFACES.md, last section), local NED."""
    yaw = math.degrees(math.pi / 6)
    items = [wp(0, 0, 0, -1, yaw), delay(1, 10), wp(2, 0, 1, -1, yaw), delay(3, 10), wp(4, 1, 1, -1, yaw),
             delay(5, 10), act(6, norm(math.pi / 6), NAN), delay(7, 10), act(8, NAN, norm(math.pi / 4)),
             delay(9, 10)]
    return items


def store():
    return MissionStore(geo.DEFAULT_HOME)


# --- validation on upload -------------------------------------------------------------------------

def test_replace_accepts_the_paper_mission_and_reports_not_started():
    s = store()
    assert s.replace(paper_mission()) == mavlink.MAV_MISSION_ACCEPTED
    assert s.count == 10 and s.state == MISSION_STATE_NOT_STARTED and s.current_seq == 0
    assert s.events[-1] == MissionCurrent(0, 0, 10, MISSION_STATE_NOT_STARTED)


@pytest.mark.parametrize("item, expected", [
    (MissionItem(0, LOCAL, mavlink.MAV_CMD_NAV_LOITER_TURNS, 1, 1, 1, 0, 0, 0, 0, 0, -1.0),
     mavlink.MAV_MISSION_UNSUPPORTED),
    (MissionItem(0, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT, WP, 1, 1, 0, 1, 0, 0, 0, 0, 5.0),
     mavlink.MAV_MISSION_UNSUPPORTED_FRAME),
    (MissionItem(0, LOCAL, WP, 1, 1, -1.0, 1, 0, NAN, 0, 0, -1.0), mavlink.MAV_MISSION_INVALID_PARAM1),
    (MissionItem(0, LOCAL, WP, 1, 1, 0.0, -5.0, 0, NAN, 0, 0, -1.0), mavlink.MAV_MISSION_INVALID_PARAM2),
    (MissionItem(0, LOCAL, WP, 1, 1, 0.0, 1.0, 0, 999.0, 0, 0, -1.0), mavlink.MAV_MISSION_INVALID_PARAM4),
    (MissionItem(0, LOCAL, WP, 1, 1, 0.0, 1.0, 0, NAN, 10**9, 0, -1.0), mavlink.MAV_MISSION_INVALID_PARAM5_X),
    (MissionItem(0, LOCAL, WP, 1, 1, 0.0, 1.0, 0, NAN, 0, 0, NAN), mavlink.MAV_MISSION_INVALID_PARAM7),
    (MissionItem(0, LOCAL, WP, 1, 1, 0.0, 1.0, 0, NAN, 0, 0, -500.0), mavlink.MAV_MISSION_INVALID_PARAM7),
    (MissionItem(0, mavlink.MAV_FRAME_GLOBAL_INT, WP, 1, 1, 0, 1, 0, 0, 950_000_000, 0, 5.0),
     mavlink.MAV_MISSION_INVALID_PARAM5_X),
    (delay(0, NAN), mavlink.MAV_MISSION_INVALID_PARAM1),
    (delay(0, -2.0), mavlink.MAV_MISSION_INVALID_PARAM1),
    (act(0, 1.5, NAN), mavlink.MAV_MISSION_INVALID_PARAM1),
    (act(0, NAN, -3.0), mavlink.MAV_MISSION_INVALID_PARAM2),
    (MissionItem(0, MIS, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 1, 1, NAN, -1, 0, 0, 0, 0.0),
     mavlink.MAV_MISSION_INVALID_PARAM2),
])
def test_replace_refuses_bad_items_and_keeps_the_old_mission(item, expected):
    s = store()
    assert s.replace(paper_mission()) == mavlink.MAV_MISSION_ACCEPTED
    assert s.replace([item]) == expected
    assert s.count == 10
    assert s.counters["uploads_rejected"] == 1


def test_change_speed_items_are_accepted_and_complete_at_once():
    s = store()
    items = [MissionItem(0, MIS, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1, 1, 1, 5.0, -1, 0, 0, 0, 0.0), delay(1, 1)]
    assert s.replace(items) == mavlink.MAV_MISSION_ACCEPTED
    s.start(0)
    assert s.tick(0, (0, 0, 0), True) == [] and s.current_seq == 1


def test_replace_refuses_bad_sequence_numbers_and_other_mission_types():
    s = store()
    items = paper_mission()
    items[3] = delay(7, 10)
    assert s.replace(items) == mavlink.MAV_MISSION_INVALID_SEQUENCE
    fence = MissionItem(0, LOCAL, WP, 1, 1, 0, 1, 0, 0, 0, 0, -1.0, mavlink.MAV_MISSION_TYPE_FENCE)
    assert s.replace([fence]) == mavlink.MAV_MISSION_UNSUPPORTED
    assert s.count == 0


def test_global_and_local_positions_convert_through_geo():
    home = geo.DEFAULT_HOME
    lat, lon, alt = geo.geodetic_from_ned(home, 3.0, -4.0, -5.0)
    g = MissionItem(0, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, WP, 1, 1, 0, 1, 0, 0,
                    geo.to_e7(lat), geo.to_e7(lon), 5.0)
    n, e, d = item_position_ned(g, home)
    assert (n, e, d) == pytest.approx((3.0, -4.0, -5.0), abs=0.02)  # degE7 is ~1 cm
    amsl = MissionItem(0, mavlink.MAV_FRAME_GLOBAL_INT, WP, 1, 1, 0, 1, 0, 0, geo.to_e7(lat), geo.to_e7(lon),
                       home.alt_m + 5.0)
    assert item_position_ned(amsl, home)[2] == pytest.approx(-5.0)
    local = item_from_float_fields(0, LOCAL, WP, 1, 1, 0, 1, 0, 0, 1.25, -2.5, -3.0)
    assert (local.x, local.y) == (12500, -25000)
    assert item_position_ned(local, home) == pytest.approx((1.25, -2.5, -3.0))


def test_set_current_and_clear():
    s = store()
    s.replace(paper_mission())
    assert s.set_current(4) and s.current_seq == 4
    assert not s.set_current(10) and s.current_seq == 4
    s.clear()
    assert s.count == 0 and s.state == mavlink.MISSION_STATE_NO_MISSION


# --- executor -----------------------------------------------------------------------------------------

def test_executor_completes_instant_items_in_the_same_tick_and_delays_to_the_microsecond():
    s = store()
    s.replace(paper_mission())
    s.start(1_000)
    acts = s.tick(1_000, (0.0, 0.0, 0.0), True)  # waypoint within its radius: reached, the delay starts
    assert [type(a).__name__ for a in acts] == ["Goto"]
    assert s.current_seq == 1 and s.state == MISSION_STATE_ACTIVE
    assert s.tick(10_000_999, (0.0, 0.0, -1.0), False) == [] and s.current_seq == 1
    acts = s.tick(10_001_000, (0.0, 0.0, -1.0), False)
    assert s.current_seq == 3 and acts[0].pos_ned == pytest.approx((0.0, 1.0, -1.0))


def test_waypoint_hold_time_and_acceptance_radius():
    s = store()
    s.replace([wp(0, 5, 0, -1, radius=0.5, hold=2.0), delay(1, 1)])
    s.start(0)
    s.tick(0, (0.0, 0.0, -1.0), False)
    s.tick(100, (4.0, 0.0, -1.0), False)
    assert s.current_seq == 0  # 1 m away, radius 0.5 m
    s.tick(200, (4.6, 0.0, -1.0), False)  # reached: hold 2 s from here
    s.tick(2_000_199, (4.6, 0.0, -1.0), False)
    assert s.current_seq == 0
    s.tick(2_000_200, (4.6, 0.0, -1.0), False)
    assert s.current_seq == 1
    assert MissionItemReached(2_000_200, 0) in s.events


def _fly(items, seconds, *, no_auto_disarm=False):
    sim = Sim()
    v = sim.vehicle
    if no_auto_disarm:
        assert v.params.set("COM_DISARM_LAND", -1.0)[0]
    sim.run(0.2)
    assert v.mission.replace(items) == mavlink.MAV_MISSION_ACCEPTED
    assert mav_set_mode(v, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4_custom_mode(4, 4), sim.t_us) == 0
    assert v.mode == "AUTO.MISSION" and not v.armed
    assert sim.command(400, 1.0).result == mavlink.MAV_RESULT_ACCEPTED
    arm_cmd_us = sim.t_us
    sim.run(seconds)
    return sim, arm_cmd_us


def test_paper_mission_flown_in_process_switches_targets_at_exact_sim_times():
    # The timing must not depend on how well the controller flies: no auto-disarm here.
    sim, t_arm = _fly(paper_mission(), 51.0, no_auto_disarm=True)
    v = sim.vehicle
    # the arming tick (the mission's t = 0) is the first step after the command
    assert v.armed_since_us == t_arm
    times = np.array([row[0] for row in sim.log])
    targets = np.array([row[4] for row in sim.log])
    joints = np.array([row[5] for row in sim.log])
    changes = [int(times[i]) for i in range(1, len(times)) if not np.array_equal(targets[i], targets[i - 1])]
    assert changes == [t_arm, t_arm + 10_000_000, t_arm + 20_000_000]
    assert np.allclose(targets[-1], (1.0, 1.0, -1.0))
    # joint references start moving exactly at +30 s (q1) and +40 s (q2)
    moved = lambda col: int(times[np.flatnonzero(np.abs(joints[:, col]) > 0)[0]])  # noqa: E731
    assert moved(0) == t_arm + 30_000_000 + 10_000  # shaped: first non-zero sample one step in
    assert moved(1) == t_arm + 40_000_000 + 10_000
    by_seq = {e.seq: e.time_us for e in sim.events if isinstance(e, MissionItemReached)}
    expect = {0: 0, 1: 10, 2: 10, 3: 20, 4: 20, 5: 30, 6: 30, 7: 40, 8: 40, 9: 50}
    assert by_seq == {k: t_arm + s * 1_000_000 for k, s in expect.items()}
    done = [e for e in sim.events if isinstance(e, MissionCurrent) and e.state == MISSION_STATE_COMPLETE]
    assert [e.time_us for e in done] == [t_arm + 50_000_000]
    assert [tg.time_us for tg in scenario.paper_targets()][:3] == [c - t_arm for c in changes]
    q1, q2 = v.status.joint_targets
    assert q1 == pytest.approx(math.pi / 6, abs=1e-6) and q2 == pytest.approx(math.pi / 4, abs=1e-6)
    assert v.mission.state == MISSION_STATE_COMPLETE and v.mode == "AUTO.MISSION"


def test_mission_flight_reaches_its_targets_and_holds_after_the_last_item():
    yaw = NAN  # keep the heading: this test is about the executor driving the real plant
    items = [wp(0, 0, 0, -1, yaw), delay(1, 4), wp(2, 0, 1, -1, yaw), delay(3, 4),
             act(4, norm(math.pi / 6), NAN), delay(5, 4)]
    sim, t_arm = _fly(items, 14.0)
    v = sim.vehicle
    assert v.mission.state == MISSION_STATE_COMPLETE and v.armed
    assert np.allclose(sim.ned(), (0.0, 1.0, -1.0), atol=0.05)
    assert sim.out.arm_setpoint.q1 == pytest.approx(math.pi / 6, abs=1e-6)
    assert abs(sim.state.q[6] - math.pi / 6) < 0.1  # the harness's stand-in joint PD has some droop
    # between the items it went where the waypoints said: at +4 s it was up at (0, 0, -1)
    row = next(r for r in sim.log if r[0] == t_arm + 4_000_000)
    assert np.allclose(row[3], (0.0, 0.0, -1.0), atol=0.05)


def test_vehicle_flies_the_same_trajectory_as_the_in_process_reference_loop():
    """SITL and ``uam-sitl reproduce`` share the setpoint path: the Vehicle flying the uploaded mission
    (armed at t = 0) follows ``uam_sitl.paper.inprocess.run_quad``'s trajectory."""
    from uam_sitl.paper.inprocess import RunSpec, run_quad

    duration_us = scenario.DURATION_US
    ref = run_quad(RunSpec(duration_us=duration_us))
    sim = Sim(joints="real")
    v = sim.vehicle
    assert v.mission.replace(paper_mission()) == mavlink.MAV_MISSION_ACCEPTED
    assert mav_set_mode(v, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, px4_custom_mode(4, 4), 0) == 0
    # armed before the first step, so the mission starts at t = 0 like the reference loop (forced:
    # the prearm checks need a plant step first)
    assert mav_command(v, 400, (1.0, 21196.0, 0, 0, 0, 0, 0), 0).result == mavlink.MAV_RESULT_ACCEPTED
    sim.run(duration_us / 1e6)
    assert v.armed_since_us == 0
    actual = np.array([row[3] for row in sim.log])
    n = min(len(actual), len(ref.t_us))
    assert n == duration_us // 10_000
    assert np.max(np.abs(actual[:n] - ref.actual[:n, 0:3])) < 1e-5
    # joints too (the targets differ only by the float32 rounding of the ARM_Q* parameters)
    assert np.max(np.abs(np.array([r[6] for r in sim.log])[:n] - ref.actual[:n, 4:6])) < 1e-5


def test_takeoff_global_waypoint_and_land_items_fly_and_disarm_at_the_end():
    home = geo.DEFAULT_HOME
    lat, lon, _alt = geo.geodetic_from_ned(home, 0.0, 1.0, 0.0)
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    items = [MissionItem(0, rel, mavlink.MAV_CMD_NAV_TAKEOFF, 1, 1, 0, 0, 0, NAN, 0, 0, 1.5),
             MissionItem(1, rel, WP, 0, 1, 1.0, 0.2, 0, NAN, geo.to_e7(lat), geo.to_e7(lon), 1.5),
             MissionItem(2, rel, mavlink.MAV_CMD_NAV_LAND, 0, 1, 0, 0, 0, NAN, 0, 0, 0.0)]
    sim, t_arm = _fly(items, 25.0)
    v = sim.vehicle
    reached = {e.seq: e.time_us for e in sim.events if isinstance(e, MissionItemReached)}
    assert sorted(reached) == [0, 1, 2]
    assert reached[0] < reached[1] < reached[2]
    # the waypoint was reached within its 0.2 m radius and held for 1 s there
    row = next(r for r in sim.log if r[0] == reached[1])
    assert np.linalg.norm(row[3] - np.array([0.0, 1.0, -1.5])) < 0.25
    assert v.mission.state == MISSION_STATE_COMPLETE
    assert not v.armed  # landed, then auto-disarmed
    assert np.allclose(sim.ned(), (0.0, 1.0, 0.0), atol=0.1)


def test_leaving_the_mission_pauses_it_and_coming_back_resumes_the_current_item():
    items = [wp(0, 0, 0, -1), delay(1, 3), wp(2, 0, 0.5, -1), delay(3, 3)]
    sim, t_arm = _fly(items, 1.0)
    v = sim.vehicle
    assert v.mission.current_seq == 1 and v.mission.state == MISSION_STATE_ACTIVE
    assert sim.command(176, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3).result == 0  # hold
    assert v.mission.state == mavlink.MISSION_STATE_PAUSED
    sim.run(5.0)
    assert v.mission.current_seq == 1  # the delay does not run while paused
    assert sim.command(176, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 4).result == 0
    t_resume = sim.t_us
    assert v.mission.state == MISSION_STATE_ACTIVE
    sim.run(3.5)
    reached = {e.seq: e.time_us for e in sim.events if isinstance(e, MissionItemReached)}
    assert reached[1] == t_resume + 3_000_000  # the delay restarted on resume
    # set_current while running jumps to that item
    assert v.mission.set_current(0, sim.t_us)
    sim.step()
    assert v.mission.current_seq == 1 and v.mission.state == MISSION_STATE_ACTIVE


def test_a_new_upload_while_in_mission_mode_starts_with_the_next_mission_mode_request():
    sim, _t = _fly([wp(0, 0, 0, -1), delay(1, 2)], 3.0)
    v = sim.vehicle
    assert v.mission.state == MISSION_STATE_COMPLETE
    assert v.mission.replace([wp(0, 0, 0.5, -1), delay(1, 1)], sim.t_us) == mavlink.MAV_MISSION_ACCEPTED
    assert v.mission.state == MISSION_STATE_NOT_STARTED and v.mode == "AUTO.MISSION"
    assert sim.command(176, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 4).result == 0  # MAVSDK start_mission
    assert v.mission.state == MISSION_STATE_ACTIVE
    sim.run(2.0)
    assert v.mission.state == MISSION_STATE_COMPLETE
    assert sim.out.position_target.pos == pytest.approx((0.0, 0.5, -1.0))

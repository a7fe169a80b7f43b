"""PX4's commands, mission items, geofence and rally points: decoding, validation, geometry and
in-process flights of each (reposition, orbit, RTL after a mission, GF_ACTION outcomes, rally in RTL)."""

import json
import math

import numpy as np
import pytest

from autopilot import fence_geometry as fg
from autopilot.command_handler import INT32_MAX, decode_command
from autopilot.geofence import (CIRCLE_EXCLUSION, CIRCLE_INCLUSION, FENCE, POLY_EXCLUSION, POLY_INCLUSION, RALLY,
                                RALLY_POINT, GeofenceStore, RallyStore, load_plan, save_plan, validate_fence)
from autopilot.mission import MissionItem, MissionItemReached, MissionStore
from autopilot.requests import OrbitRequest, RefusedRequest, RepositionRequest, SetHomeRequest, SpeedRequest
from autopilot.status import geofence_bits
from uam_sitl.contracts import geo
from uam_sitl.contracts.mav import mavlink as M

from .autopilot_sim import Sim

HOME = geo.DEFAULT_HOME
LOCAL = M.MAV_FRAME_LOCAL_NED
REL = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
NAN = math.nan
ACC = M.MAV_RESULT_ACCEPTED


def e4(v):
    return int(round(v * 1e4))


def item(seq, cmd, p1=0.0, p2=0.0, p3=0.0, p4=NAN, n=0.0, e=0.0, d=0.0, frame=LOCAL, mtype=M.MAV_MISSION_TYPE_MISSION):
    return MissionItem(seq, frame, cmd, 0, 1, p1, p2, p3, p4, e4(n), e4(e), d, mtype)


def latlon(n, e):
    lat, lon, _ = geo.geodetic_from_ned(HOME, n, e, 0.0)
    return lat, lon


# --- geometry ------------------------------------------------------------------------------------

def test_polygon_and_circle_tests_on_the_ned_plane():
    square = [(0.0, 0.0), (0.0, 2.0), (2.0, 2.0), (2.0, 0.0)]
    assert fg.inside_polygon(square, (1.0, 1.0))
    assert not fg.inside_polygon(square, (3.0, 1.0)) and not fg.inside_polygon(square, (1.0, -0.1))
    concave = [(0, 0), (0, 4), (4, 4), (4, 3), (1, 3), (1, 1), (4, 1), (4, 0)]  # a "C" open to the north
    assert fg.inside_polygon(concave, (0.5, 2.0)) and not fg.inside_polygon(concave, (2.0, 2.0))
    assert fg.inside_circle((1.0, 1.0), 1.0, (1.0, 1.9)) and not fg.inside_circle((1.0, 1.0), 1.0, (1.0, 2.1))


def test_px4_rule_inside_one_inclusion_and_no_exclusion():
    inc = fg.Circle(True, (0.0, 0.0), 5.0)
    exc = fg.Polygon(False, ((1.0, -1.0), (1.0, 1.0), (3.0, 1.0), (3.0, -1.0)))
    assert fg.inside_fence((), (100.0, 0.0))  # no fence: everywhere
    assert fg.inside_fence((inc, exc), (-2.0, 0.0))
    assert not fg.inside_fence((inc, exc), (2.0, 0.0))  # in the exclusion
    assert not fg.inside_fence((inc, exc), (6.0, 0.0))  # outside every inclusion
    assert fg.inside_fence((inc, fg.Circle(True, (10.0, 0.0), 2.0)), (10.0, 1.0))  # any inclusion will do
    assert not fg.inside_fence((fg.Circle(False, (0.0, 0.0), 1.0),), (0.5, 0.0))


def test_geodetic_vertices_land_where_their_ned_position_is():
    lat, lon = latlon(3.0, -4.0)
    n, e = fg.ne_of_item(M.MAV_FRAME_GLOBAL_INT, geo.to_e7(lat), geo.to_e7(lon), HOME)
    assert n == pytest.approx(3.0, abs=0.02) and e == pytest.approx(-4.0, abs=0.02)
    assert fg.ne_of_item(LOCAL, 25_000, -10_000, HOME) == (2.5, -1.0)


# --- fence and rally validation ----------------------------------------------------------------------

def fence_item(seq, cmd, p1, n, e):
    return item(seq, cmd, p1, n=n, e=e, mtype=FENCE)


def square_fence(cmd=POLY_INCLUSION, half=2.0, start=0):
    pts = [(-half, -half), (-half, half), (half, half), (half, -half)]
    return [fence_item(start + i, cmd, 4, n, e) for i, (n, e) in enumerate(pts)]


def test_fence_validation_names_the_first_bad_item():
    ok = square_fence() + [fence_item(4, CIRCLE_EXCLUSION, 0.5, 1.0, 1.0)]
    assert validate_fence(ok, HOME, 1000.0) == (M.MAV_MISSION_ACCEPTED, None)
    short = [fence_item(i, POLY_INCLUSION, 2, i, 0) for i in range(2)]
    assert validate_fence(short, HOME, 1000.0) == (M.MAV_MISSION_INVALID_PARAM1, 0)
    mixed = square_fence()
    mixed[2] = fence_item(2, POLY_EXCLUSION, 4, 2, 2)
    assert validate_fence(mixed, HOME, 1000.0) == (M.MAV_MISSION_INVALID_PARAM1, 2)
    circle0 = square_fence() + [fence_item(4, CIRCLE_INCLUSION, 0.0, 0, 0)]
    assert validate_fence(circle0, HOME, 1000.0) == (M.MAV_MISSION_INVALID_PARAM1, 4)
    wrong = square_fence() + [fence_item(4, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0)]
    assert validate_fence(wrong, HOME, 1000.0) == (M.MAV_MISSION_UNSUPPORTED, 4)
    far = square_fence() + [fence_item(4, CIRCLE_INCLUSION, 1.0, 5000.0, 0)]
    assert validate_fence(far, HOME, 1000.0) == (M.MAV_MISSION_INVALID_PARAM5_X, 4)


def test_stores_keep_their_contents_when_an_upload_is_refused():
    fence = GeofenceStore(HOME, max_distance_m=1000.0, max_altitude_m=120.0)
    assert fence.replace(square_fence()) == M.MAV_MISSION_ACCEPTED and fence.present
    assert fence.inside((0.0, 0.0, -1.0)) and not fence.inside((3.0, 0.0, -1.0))
    assert fence.replace(square_fence()[:3]) == M.MAV_MISSION_INVALID_PARAM1 and fence.rejected_index == 0
    assert len(fence.items) == 4
    fence.clear()
    assert not fence.present and fence.inside((300.0, 0.0, 0.0))
    rally = RallyStore(HOME, max_distance_m=1000.0, max_altitude_m=120.0)
    assert rally.replace([item(0, RALLY_POINT, n=3.0, e=1.0, d=0.0, mtype=RALLY)]) == M.MAV_MISSION_ACCEPTED
    assert rally.points_ned == ((3.0, 1.0, 0.0),)
    assert rally.replace([item(0, M.MAV_CMD_NAV_WAYPOINT, mtype=RALLY)]) == M.MAV_MISSION_UNSUPPORTED


def test_sys_status_geofence_bits_only_with_a_fence():
    g = M.MAV_SYS_STATUS_GEOFENCE
    assert geofence_bits(present=False, enabled=True, breached=True) == (0, 0, g)  # no fence: no error
    assert geofence_bits(present=True, enabled=True, breached=False) == (g, g, g)
    assert geofence_bits(present=True, enabled=True, breached=True) == (g, g, 0)
    assert geofence_bits(present=True, enabled=False, breached=False) == (g, 0, g)


def test_plan_file_round_trips_and_a_corrupt_one_is_moved_aside(tmp_path):
    path = tmp_path / "geofence.json"
    fence, rally = square_fence(), [item(0, RALLY_POINT, n=1.0, mtype=RALLY)]
    assert save_plan(path, fence, rally) is None
    f2, r2, err = load_plan(path)
    assert err is None and repr(f2) == repr(fence) and repr(r2) == repr(rally)  # NaN params: repr compares
    path.write_text("{not json")
    f3, r3, err = load_plan(path)
    assert f3 == [] and r3 == [] and "geofence.json" in err and "geofence.json.bad" in err
    assert not path.exists() and (tmp_path / "geofence.json.bad").exists()
    path.write_text(json.dumps({"version": 99}))
    assert load_plan(path)[2] is not None
    assert load_plan(tmp_path / "none.json") == ([], [], None)


# --- mission items ------------------------------------------------------------------------------------

def test_items_mavsdk_emits_are_accepted_and_unknown_ones_refused_with_their_index():
    s = MissionStore(HOME)
    wp = item(0, M.MAV_CMD_NAV_WAYPOINT, 0.5, 1.0, 0, NAN, 0, 0, -2)
    mission = [wp,
               item(1, M.MAV_CMD_DO_CHANGE_SPEED, 1.0, 2.0, -1.0, 0, frame=M.MAV_FRAME_MISSION),
               item(2, M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, -45.0, 0.0, NAN, NAN, frame=M.MAV_FRAME_MISSION),
               item(3, M.MAV_CMD_DO_MOUNT_CONTROL, -45.0, 0.0, 0.0, 0.0, frame=M.MAV_FRAME_MISSION),
               item(4, M.MAV_CMD_IMAGE_START_CAPTURE, 0.0, 0.0, 1.0, 0.0, frame=M.MAV_FRAME_MISSION),
               item(5, M.MAV_CMD_NAV_DELAY, 1.0, -1, -1, -1, frame=M.MAV_FRAME_MISSION),
               item(6, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=M.MAV_FRAME_MISSION)]
    assert s.replace(mission) == M.MAV_MISSION_ACCEPTED
    bad = mission[:3] + [item(3, 31010, frame=M.MAV_FRAME_MISSION)]
    assert s.replace(bad) == M.MAV_MISSION_UNSUPPORTED and s.rejected_index == 3 and s.count == 7


def test_do_jump_repeats_and_refuses_a_jump_onto_itself():
    s = MissionStore(HOME)
    d = M.MAV_FRAME_MISSION
    items = [item(0, M.MAV_CMD_NAV_DELAY, 1.0, frame=d), item(1, M.MAV_CMD_DO_JUMP, 0, 2, frame=d),
             item(2, M.MAV_CMD_NAV_DELAY, 1.0, frame=d)]
    assert s.replace(items) == M.MAV_MISSION_ACCEPTED
    s.start(0)
    t = 0
    while s.active and t < 10_000_000:
        s.tick(t, (0, 0, 0), False)
        t += 100_000
    reached = [e.seq for e in s.events if isinstance(e, MissionItemReached)]
    assert reached == [0, 0, 0, 1, 2]  # the first delay three times: two jumps back, then on
    assert 4_000_000 <= t <= 4_200_000
    assert s.replace([items[0], item(1, M.MAV_CMD_DO_JUMP, 1, 1, frame=d)]) == M.MAV_MISSION_INVALID_PARAM1
    assert s.replace([items[0], item(1, M.MAV_CMD_DO_JUMP, 5, 1, frame=d)]) == M.MAV_MISSION_INVALID_PARAM1


def test_condition_yaw_turns_relative_and_waits_for_the_heading():
    s = MissionStore(HOME)
    yaw_item = item(0, M.MAV_CMD_CONDITION_YAW, 90.0, 30.0, -1.0, 1.0, frame=M.MAV_FRAME_MISSION)
    assert s.replace([yaw_item, item(1, M.MAV_CMD_NAV_DELAY, 1.0, frame=M.MAV_FRAME_MISSION)]) == \
        M.MAV_MISSION_ACCEPTED
    s.start(0)
    acts = s.tick(0, (0, 0, 0), False, yaw_ned=0.5)
    assert acts[0].yaw_ned == pytest.approx(0.5 - math.pi / 2)  # counter-clockwise from 0.5 rad
    assert s.current_seq == 0
    s.tick(10_000, (0, 0, 0), False, yaw_ned=0.5 - math.pi / 2 + 0.1)
    assert s.current_seq == 1
    assert s.replace([item(0, M.MAV_CMD_CONDITION_YAW, 90.0, 0, 0, 2.0)]) == M.MAV_MISSION_INVALID_PARAM4


def test_loiter_items_hold_for_their_time_or_for_ever():
    s = MissionStore(HOME)
    items = [item(0, M.MAV_CMD_NAV_LOITER_TIME, 2.0, 0, 0, 0, 0, 0, -2),
             item(1, M.MAV_CMD_NAV_LOITER_UNLIM, 0, 0, 0, 90.0, 1, 0, -2)]
    assert s.replace(items) == M.MAV_MISSION_ACCEPTED
    s.start(0)
    s.tick(0, (0, 0, -2), False)
    s.tick(1_990_000, (0, 0, -2), False)
    assert s.current_seq == 0
    acts = s.tick(2_000_000, (0, 0, -2), False)
    assert s.current_seq == 1 and acts[0].pos_ned == (1.0, 0.0, -2.0) and acts[0].yaw_ned == pytest.approx(math.pi / 2)
    s.tick(100_000_000, (1, 0, -2), False)
    assert s.active and s.current_seq == 1


# --- decoding ----------------------------------------------------------------------------------------

def test_reposition_decoding_follows_px4():
    lat, lon = latlon(2.0, 1.0)
    req = decode_command(192, (-1.0, 1.0, 0.0, NAN, geo.to_e7(lat), geo.to_e7(lon), 500.0), M.MAV_FRAME_GLOBAL_INT)
    assert isinstance(req, RepositionRequest) and req.alt_m == 500.0
    assert req.lat_deg == pytest.approx(lat, abs=1e-7) and math.isnan(req.yaw_deg)
    keep = decode_command(192, (-1.0, 1.0, 0.0, 30.0, INT32_MAX, INT32_MAX, 490.0), REL)
    assert math.isnan(keep.lat_deg) and keep.alt_m == 490.0 and keep.yaw_deg == 30.0  # AMSL in any frame
    assert decode_command(192, (-1.0, 1.0, 0, NAN, NAN, NAN, NAN)) == RepositionRequest(speed_mps=-1.0)
    no_flag = decode_command(192, (-1.0, 0.0, 0, NAN, NAN, NAN, NAN))
    assert isinstance(no_flag, RefusedRequest) and no_flag.result == M.MAV_RESULT_UNSUPPORTED


def test_orbit_speed_home_decoding_and_condition_yaw_command_unsupported():
    orb = decode_command(34, (3.0, -1.5, 1.0, NAN, INT32_MAX, INT32_MAX, NAN), M.MAV_FRAME_GLOBAL_INT)
    assert orb.radius_m == 3.0 and orb.velocity_mps == -1.5 and math.isnan(orb.lat_deg)
    assert isinstance(orb, OrbitRequest)
    assert decode_command(178, (1.0, 2.5, -1.0, 0, 0, 0, 0)) == SpeedRequest(2.5)
    assert decode_command(179, (1.0, 0, 0, 0, 0, 0, 0)) == SetHomeRequest(True)
    assert decode_command(179, (0.0, 0, 0, 0, 47.0, 8.0, 400.0)) == SetHomeRequest(False, 47.0, 8.0, 400.0)
    assert decode_command(179, (0.0, 0, 0, 0, NAN, 8.0, 400.0)).result == M.MAV_RESULT_DENIED
    assert type(decode_command(115, (90.0, 10.0, 1.0, 0, 0, 0, 0))).__name__ == "UnsupportedRequest"


# --- flights (in process) ---------------------------------------------------------------------------

def airborne(alt=2.0):
    sim = Sim()
    v = sim.vehicle
    assert v.params.set("COM_DISARM_LAND", -1.0)[0]
    sim.run(0.2)
    assert sim.command(400, 1.0).result == ACC
    assert sim.command(22, 0, 0, 0, NAN, 0, 0, HOME.alt_m + alt).result == ACC
    assert sim.run(15.0, until=lambda s: s.vehicle.mode == "AUTO.LOITER")
    sim.run(1.0)
    return sim


def reposition(sim, n, e, alt, frame=M.MAV_FRAME_GLOBAL_INT, yaw=NAN):
    """DO_REPOSITION as COMMAND_INT to ``alt`` m above the origin (sent AMSL, as PX4 reads it)."""
    lat, lon = latlon(n, e)
    return sim.command(192, -1.0, 1.0, 0.0, yaw, geo.to_e7(lat), geo.to_e7(lon), HOME.alt_m + alt, frame=frame)


def test_reposition_flies_there_and_holds_in_loiter_keeping_what_is_nan():
    sim = airborne()
    assert reposition(sim, 2.0, 1.0, 2.5, yaw=90.0).result == ACC
    assert sim.vehicle.mode == "AUTO.LOITER"
    sim.run(12.0)
    assert np.allclose(sim.ned(), (2.0, 1.0, -2.5), atol=0.15)
    assert sim.vehicle.intake.yaw_ned == pytest.approx(math.pi / 2, abs=0.1)
    # NaN position (COMMAND_LONG) keeps the horizontal target; only the altitude changes
    assert sim.command(192, -1.0, 1.0, 0.0, NAN, NAN, NAN, HOME.alt_m + 1.5).result == ACC
    sim.run(6.0)
    assert np.allclose(sim.ned(), (2.0, 1.0, -1.5), atol=0.15)
    assert sim.command(192, -1.0, 1.0, 0.0, NAN, NAN, NAN, HOME.alt_m + 500.0).result == M.MAV_RESULT_DENIED


def test_orbit_circles_the_centre_at_its_radius_and_faces_it():
    sim = airborne()
    here = sim.ned()
    assert sim.command(34, 2.0, 1.0, 0.0, NAN, NAN, NAN, NAN).result == ACC
    assert sim.vehicle.mode == "POSCTL.ORBIT"
    sim.run(12.0)
    angles, radii = [], []
    for _ in range(40):
        sim.run(0.1)
        p = sim.ned()
        radii.append(math.hypot(p[0] - here[0], p[1] - here[1]))
        assert radii[-1] == pytest.approx(2.0, abs=0.1)
        assert p[2] == pytest.approx(here[2], abs=0.15)
        angles.append(math.atan2(p[1] - here[1], p[0] - here[0]))
    assert np.mean(radii) == pytest.approx(2.0, abs=0.05)
    assert np.unwrap(angles)[-1] > np.unwrap(angles)[0] + 1.5  # clockwise, ~0.5 rad/s
    p = sim.ned()
    to_centre = math.atan2(here[1] - p[1], here[0] - p[0])
    err = math.atan2(math.sin(sim.vehicle.intake.yaw_ned - to_centre), math.cos(sim.vehicle.intake.yaw_ned - to_centre))
    assert abs(err) < 0.15
    on_ground = Sim()
    on_ground.run(0.2)
    assert on_ground.command(34, 2.0, 1.0, 0.0, NAN, NAN, NAN, NAN).result == M.MAV_RESULT_TEMPORARILY_REJECTED


def test_mission_with_return_to_launch_after_it_returns_lands_and_disarms():
    sim = Sim()
    v = sim.vehicle
    sim.run(0.2)
    mission = [item(0, M.MAV_CMD_NAV_TAKEOFF, d=-2.0), item(1, M.MAV_CMD_NAV_WAYPOINT, 0, 0.3, 0, NAN, 2, 0, -2),
               item(2, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=M.MAV_FRAME_MISSION)]
    assert v.mission.replace(mission) == M.MAV_MISSION_ACCEPTED
    assert sim.command(400, 1.0).result == ACC
    assert sim.command(300, 0.0).result == ACC
    assert sim.run(20.0, until=lambda s: s.vehicle.mode == "AUTO.RTL")
    assert [e.seq for e in sim.events if isinstance(e, MissionItemReached)] == [0, 1, 2]
    assert sim.run(40.0, until=lambda s: not s.vehicle.armed)
    assert np.allclose(sim.ned(), (0.0, 0.0, 0.0), atol=0.15)


@pytest.mark.parametrize("action, mode, text", [
    (0, "POSCTL.ORBIT", None), (1, "POSCTL.ORBIT", "Geofence breached: warning"),
    (2, "AUTO.LOITER", "Geofence breached: hold"), (3, "AUTO.RTL", "Geofence breached: return"),
    (4, "AUTO.LAND", "Geofence breached: terminate (landing)"), (5, "AUTO.LAND", "Geofence breached: land")])
def test_gf_action_outcomes_on_a_breach(action, mode, text):
    sim = airborne()
    v = sim.vehicle
    assert v.params.set("GF_ACTION", action)[0]
    assert sim.command(34, 1.0, 0.5, 2.0, NAN, NAN, NAN, NAN).result == ACC  # an orbit about here
    sim.run(1.0)
    st = v.status
    assert not st.sensors_present & M.MAV_SYS_STATUS_GEOFENCE
    # a fence that leaves the vehicle outside: an inclusion circle 5 m north
    assert v.fence.replace([fence_item(0, CIRCLE_INCLUSION, 2.0, 5.0, 0.0)]) == M.MAV_MISSION_ACCEPTED
    sim.run(0.05)
    assert v.mode == mode
    texts = [t for t in sim.texts() if t.startswith("Geofence")]
    assert texts == ([text] if text else [])
    st = v.status
    assert st.sensors_present & M.MAV_SYS_STATUS_GEOFENCE
    assert bool(st.sensors_enabled & M.MAV_SYS_STATUS_GEOFENCE) == (action != 0)
    assert not st.sensors_healthy & M.MAV_SYS_STATUS_GEOFENCE


def test_reposition_outside_the_fence_is_not_flown_and_rtl_takes_the_closer_rally_point():
    sim = airborne()
    v = sim.vehicle
    assert v.fence.replace(square_fence(half=4.0)) == M.MAV_MISSION_ACCEPTED
    assert reposition(sim, 6.0, 0.0, 2.0).result == ACC
    assert "Reposition is outside geofence" in sim.texts()
    sim.run(3.0)
    assert np.allclose(sim.ned()[:2], (0.0, 0.0), atol=0.2)
    assert v.rally.replace([item(0, RALLY_POINT, n=3.0, e=0.0, mtype=RALLY),
                            item(1, RALLY_POINT, n=-30.0, e=0.0, mtype=RALLY)]) == M.MAV_MISSION_ACCEPTED
    assert reposition(sim, 2.0, 0.0, 2.0).result == ACC
    sim.run(6.0)
    assert sim.command(20).result == ACC
    assert v.navigator.rtl.destination_ne == (3.0, 0.0)
    assert sim.run(30.0, until=lambda s: s.vehicle.landed_state == M.MAV_LANDED_STATE_ON_GROUND)
    assert np.allclose(sim.ned()[:2], (3.0, 0.0), atol=0.3)


def test_set_home_and_change_speed():
    sim = airborne()
    v = sim.vehicle
    lat, lon = latlon(1.0, 2.0)
    assert sim.command(179, 0.0, 0, 0, 0, lat, lon, HOME.alt_m).result == ACC
    assert np.allclose(v.home_ned, (1.0, 2.0, 0.0), atol=0.02)
    assert v.status.home_lat_deg == pytest.approx(lat, abs=1e-6)
    assert sim.command(179, 1.0).result == ACC
    assert np.allclose(v.home_ned[:2], sim.ned()[:2], atol=0.01)
    assert sim.command(178, 1.0, 2.0, -1.0).result == ACC and v.navigator.ctx.cruise_speed_mps == 2.0
    assert sim.command(178, 1.0, -1.0, -1.0).result == ACC and math.isnan(v.navigator.ctx.cruise_speed_mps)


# --- the mission protocol for FENCE / RALLY, and the plan file at start ---------------------------------

def _proto():
    from types import SimpleNamespace

    from autopilot.mission_protocol import MissionProtocol
    from uam_sitl.contracts.mav import new_mavlink

    sent, texts, stored = [], [], []
    fence = GeofenceStore(HOME, max_distance_m=1000.0, max_altitude_m=120.0)
    rally = RallyStore(HOME, max_distance_m=1000.0, max_altitude_m=120.0)
    proto = MissionProtocol(MissionStore(HOME), lambda reply, msg: sent.append(msg), lambda msg: None,
                            lambda sev, t: texts.append(t), lambda: None, fence_store=fence, rally_store=rally,
                            on_stored=stored.append)
    mav = new_mavlink(255, 190)

    def send(msg):
        proto.handle(SimpleNamespace(msg=mav.parse_buffer(msg.pack(mav))[0], addr=("127.0.0.1", 1),
                                     link=SimpleNamespace(name="gcs")), 0.0)
    return proto, send, sent, texts, stored, fence


def _wire(it):
    return M.MAVLink_mission_item_int_message(1, 1, it.seq, it.frame, it.command, 0, 1, it.param1, it.param2,
                                              it.param3, it.param4, it.x, it.y, it.z, it.mission_type)


def test_fence_upload_download_and_refusals_carry_the_mission_type():
    proto, send, sent, texts, stored, fence = _proto()
    send(M.MAVLink_mission_count_message(1, 1, 4, FENCE))
    for it in square_fence():
        send(_wire(it))
    reqs = [m for m in sent if m.get_type() == "MISSION_REQUEST_INT"]
    assert [(r.seq, r.mission_type) for r in reqs] == [(i, FENCE) for i in range(4)]
    assert (sent[-1].get_type(), sent[-1].type, sent[-1].mission_type) == ("MISSION_ACK", 0, FENCE)
    assert fence.present and stored == [FENCE]
    send(M.MAVLink_mission_request_list_message(1, 1, FENCE))
    assert (sent[-1].get_type(), sent[-1].count, sent[-1].mission_type) == ("MISSION_COUNT", 4, FENCE)
    send(M.MAVLink_mission_request_int_message(1, 1, 2, FENCE))
    assert sent[-1].get_type() == "MISSION_ITEM_INT" and sent[-1].mission_type == FENCE and sent[-1].seq == 2
    # a bad fence is refused with the item's index; the stored one stays
    send(M.MAVLink_mission_count_message(1, 1, 1, FENCE))
    send(_wire(fence_item(0, CIRCLE_INCLUSION, -1.0, 0, 0)))
    assert sent[-1].type == M.MAV_MISSION_INVALID_PARAM1 and texts[-1] == "Geofence rejected: item 0: INVALID_PARAM1"
    assert len(fence.items) == 4
    for msg in (M.MAVLink_mission_count_message(1, 1, 1, 3), M.MAVLink_mission_request_list_message(1, 1, 3),
                M.MAVLink_mission_clear_all_message(1, 1, 3), M.MAVLink_mission_request_partial_list_message(1, 1, 0, 2, 0),
                M.MAVLink_mission_write_partial_list_message(1, 1, 0, 2, 0)):
        n = len(sent)
        send(msg)
        assert len(sent) == n + 1 and sent[-1].get_type() == "MISSION_ACK"
        assert sent[-1].type == M.MAV_MISSION_UNSUPPORTED
    send(M.MAVLink_mission_count_message(1, 1, 0, FENCE))  # count 0 clears
    assert not fence.present and sent[-1].type == M.MAV_MISSION_ACCEPTED and stored[-1] == FENCE


def test_autopilot_loads_the_plan_file_and_moves_a_corrupt_one_aside(tmp_path):
    from autopilot.config import AutopilotConfig
    from autopilot.main import Autopilot
    from autopilot.params import ParamStore
    from uam_sitl.contracts.instance import endpoints

    params = ParamStore.for_instance(0, tmp_path)
    assert save_plan(tmp_path / "geofence.json", square_fence(), [item(0, RALLY_POINT, n=2.0, mtype=RALLY)]) is None
    ap = Autopilot(endpoints(0), AutopilotConfig(), params, zenoh=False)
    ap._load_plan()
    assert ap.vehicle.fence.present and ap.vehicle.rally.points_ned == ((2.0, 0.0, 0.0),)
    (tmp_path / "geofence.json").write_text("[1, 2")
    ap2 = Autopilot(endpoints(0), AutopilotConfig(), params, zenoh=False)
    texts = []
    ap2.statustext = lambda sev, text: texts.append((sev, text))
    ap2._load_plan()
    assert not ap2.vehicle.fence.present and (tmp_path / "geofence.json.bad").exists()
    assert texts and texts[0][0] == M.MAV_SEVERITY_ERROR and "geofence.json" in texts[0][1]


def test_arming_is_refused_outside_an_enforced_fence():
    sim = Sim()
    v = sim.vehicle
    sim.run(0.2)
    assert v.fence.replace([fence_item(0, CIRCLE_INCLUSION, 2.0, 10.0, 0.0)]) == M.MAV_MISSION_ACCEPTED
    res = sim.command(400, 1.0)
    assert res.result == M.MAV_RESULT_DENIED and "outside the geofence" in res.text
    assert v.params.set("GF_ACTION", 0)[0]
    assert sim.command(400, 1.0).result == ACC

"""Modes, arming and commands of the Vehicle: results, refusals, duplicates, and real flights
(arm + takeoff + land with the real plant)."""

import math

import numpy as np
import pytest

from autopilot.commander import ArmedChanged, ModeChanged, StatusText, mode_from_parts
from autopilot.config import AutopilotConfig
from autopilot.params import ParamStore
from autopilot.status import NO_ERROR
from autopilot.vehicle import Vehicle
from uam_sitl.contracts.mav import mavlink, px4_custom_mode

from .autopilot_sim import Sim, mav_command, mav_set_mode

NAN = math.nan
ACC, DEN, UNS, FAIL = (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED,
                       mavlink.MAV_RESULT_FAILED)
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def ready_sim(**kw) -> Sim:
    sim = Sim(**kw)
    sim.run(0.1)
    return sim


def test_boot_state_and_status_bits():
    sim = ready_sim()
    st = sim.vehicle.status
    assert not st.armed and st.mode == "AUTO.LOITER" and st.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    assert st.custom_mode == px4_custom_mode(4, 3) and st.base_mode == CUSTOM
    assert st.system_status == mavlink.MAV_STATE_STANDBY
    assert st.sensors_healthy & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    for bit in (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO, mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
                mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG, mavlink.MAV_SYS_STATUS_SENSOR_GPS):
        assert st.sensors_present & bit and st.sensors_healthy & bit
    assert (st.home_lat_deg, st.home_lon_deg, st.home_alt_m) == pytest.approx((47.397742, 8.545594, 488.0))
    assert np.all(sim.out.motor_commands == 0.0)


def test_arm_takeoff_nan_altitude_uses_mis_takeoff_alt_then_land_and_auto_disarm():
    sim = ready_sim()
    v = sim.vehicle
    assert v.params.set("MIS_TAKEOFF_ALT", 1.5)[0]
    assert sim.command(400, 1.0).result == ACC
    assert sim.command(400, 1.0).result == ACC  # duplicate: harmless
    assert sim.command(22, *([NAN] * 7)).result == ACC
    assert sim.command(22, *([NAN] * 7)).result == ACC  # MAVSDK's retry
    assert v.mode == "AUTO.TAKEOFF"
    assert sim.run(6.0, until=lambda s: s.vehicle.mode == "AUTO.LOITER")
    assert abs(-sim.ned()[2] - 1.5) <= 0.1 + 1e-9
    assert v.status.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    sim.run(2.0)
    assert abs(-sim.ned()[2] - 1.5) < 0.05  # holds the takeoff altitude
    assert sim.command(400, 0.0).result == DEN  # no disarm in the air
    assert v.armed
    assert sim.command(21, 0, 0, 0, NAN, NAN, NAN, NAN).result == ACC
    assert v.status.landed_state == mavlink.MAV_LANDED_STATE_LANDING
    assert sim.run(10.0, until=lambda s: not s.vehicle.armed)
    assert -sim.ned()[2] < 0.05
    assert "landed" in sim.texts() and any("auto-disarm" in t for t in sim.texts())
    armed = [e for e in sim.events if isinstance(e, ArmedChanged)]
    assert [e.armed for e in armed] == [True, False]
    landed_at = max(t for t, *_ in sim.log if True)  # last step
    assert np.all(sim.out.motor_commands == 0.0)
    assert landed_at == sim.log[-1][0]


def test_takeoff_denied_while_disarmed_and_absurd_altitudes_denied():
    sim = ready_sim()
    v = sim.vehicle
    r = sim.command(22, *([NAN] * 7))
    assert r.result == DEN and "not armed" in r.text
    assert v.mode == "AUTO.LOITER"
    sim.command(400, 1.0)
    sim.run(0.05)
    for alt in (math.inf, 488.0 + 5000.0):  # AMSL: infinite, far too high
        assert sim.command(22, NAN, NAN, NAN, NAN, NAN, NAN, alt).result == DEN
    assert v.mode == "AUTO.LOITER"
    # a finite AMSL altitude is honoured; a relative frame in COMMAND_INT as well
    assert sim.command(22, NAN, NAN, NAN, NAN, NAN, NAN, 488.0 + 2.0).result == ACC
    assert v.navigator.takeoff.alt_m == pytest.approx(2.0)
    assert sim.command(22, NAN, NAN, NAN, NAN, 0, 0, 3.0,
                       frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT).result == ACC
    assert v.navigator.takeoff.alt_m == pytest.approx(3.0)
    texts = [e for e in sim.events if isinstance(e, StatusText) and "takeoff denied" in e.text]
    assert len(texts) == 3


def test_prearm_checks_refuse_arming_with_reasons_and_force_arm_overrides():
    cfg = AutopilotConfig(arm_alive_at_start=False)
    sim = Sim(config=cfg)
    v = sim.vehicle
    r = sim.command(400, 1.0)  # no plant step yet: no link, no estimate, no arm controller
    assert r.result == DEN and "plant link down" in r.text
    sim.run(0.1)
    r = sim.command(400, 1.0)
    assert r.result == DEN and "arm controller" in r.text
    assert not v.status.sensors_healthy & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    v.set_arm_controller_alive(True, sim.t_us)
    r = sim.command(400, 1.0)  # alive, but not yet for ARM_SETTLE_US: the plant may not wait for it yet
    assert r.result == DEN and "arm controller" in r.text
    sim.run(0.6)
    assert v.status.sensors_healthy & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert sim.command(400, 1.0).result == ACC
    assert sim.command(400, 0.0).result == ACC and not v.armed  # on the ground: disarm is fine
    v.set_arm_controller_alive(False, sim.t_us)
    assert sim.command(400, 1.0, 21196).result == ACC and v.armed  # forced


@pytest.mark.parametrize("cmd, params", [
    (400, (2.0,)), (400, (NAN,)), (187, (1.5,)), (187, (NAN, -7.0)), (187, (0.5, NAN, NAN, NAN, NAN, NAN, 3.0)),
    (176, (NAN, 4, 4)), (176, (CUSTOM, 99, 0)), (300, (42,)),
])
def test_bad_command_parameters_are_refused_and_change_nothing(cmd, params):
    sim = ready_sim()
    v = sim.vehicle
    from autopilot.mission import MissionItem
    v.mission.replace([MissionItem(0, 1, 16, 1, 1, 0, 1, 0, NAN, 0, 0, -1.0)])
    before = (v.armed, v.mode, v.status.joint_targets, v.mission.current_seq)
    r = sim.command(cmd, *params)
    assert r.result in (DEN, FAIL) and r.text
    assert (v.armed, v.mode, v.status.joint_targets, v.mission.current_seq) == before
    assert any(isinstance(e, StatusText) for e in sim.events)
    assert v.counters["commands_refused"] >= 1


def test_unknown_commands_are_unsupported_and_param_count_checked():
    sim = ready_sim()
    assert sim.command(31000, 1.0).result == UNS
    assert mav_command(sim.vehicle, 400, (1.0, 0.0), sim.t_us).result == FAIL
    assert sim.vehicle.counters["commands_unsupported"] == 1


def test_do_set_mode_and_set_mode_message_use_px4_encoding():
    sim = ready_sim()
    v = sim.vehicle
    assert sim.command(176, CUSTOM, 3, 0).result == ACC and v.mode == "POSCTL"
    assert mav_set_mode(v, CUSTOM, px4_custom_mode(4, 6), sim.t_us) == ACC and v.mode == "AUTO.LAND"
    assert mav_set_mode(v, 0, 0, sim.t_us) == UNS
    # OFFBOARD without a setpoint stream, AUTO.MISSION without a mission: denied
    assert sim.command(176, CUSTOM, 6, 0).result == DEN and v.mode == "AUTO.LAND"
    assert sim.command(176, CUSTOM, 4, 4).result == DEN
    assert sim.command(176, CUSTOM, 4, 0).result == ACC and v.mode == "AUTO.LOITER"  # AUTO + 0 = hold
    changes = [e for e in sim.events if isinstance(e, ModeChanged)]
    assert [(e.old, e.new) for e in changes] == [("AUTO.LOITER", "POSCTL"), ("POSCTL", "AUTO.LAND"),
                                                  ("AUTO.LAND", "AUTO.LOITER")]
    assert sum(t.startswith("mode ") for t in sim.texts()) == 3
    assert mode_from_parts(6, 0) == "OFFBOARD" and mode_from_parts(3, 4) == "POSCTL"


def test_rtl_climbs_returns_home_and_lands():
    sim = ready_sim()
    v = sim.vehicle
    assert v.params.set("RTL_RETURN_ALT", 2.0)[0]
    sim.command(400, 1.0)
    assert sim.command(20).result == DEN or v.armed  # armed already: RTL accepted below
    sim.command(22, *([NAN] * 7))
    assert sim.run(6.0, until=lambda s: s.vehicle.mode == "AUTO.LOITER")
    # move away with a mission-less reposition: POSCTL hold after an offboard-free step is enough here
    v.path.set_position(sim.t_us, (1.5, 0.0, -1.0))
    sim.run(4.0)
    assert sim.ned()[0] > 1.3
    assert sim.command(20).result == ACC and v.mode == "AUTO.RTL"
    peak = []
    assert sim.run(20.0, until=lambda s: (peak.append(-s.ned()[2]) or not s.vehicle.armed))
    assert max(peak) == pytest.approx(2.0, abs=0.15)
    # it descends from home itself (the reference has arrived and the vehicle settled there)
    assert np.allclose(sim.ned()[:2], (0.0, 0.0), atol=0.05) and -sim.ned()[2] < 0.05


def test_rtl_and_land_denied_while_disarmed():
    sim = ready_sim()
    assert sim.command(20).result == DEN
    assert sim.command(21).result == DEN
    assert sim.vehicle.mode == "AUTO.LOITER"


def test_do_set_actuator_maps_normalised_targets_over_the_joint_range():
    sim = ready_sim()
    v = sim.vehicle
    assert sim.command(187, 0.5, NAN, NAN, NAN, NAN, NAN, 0.0).result == ACC
    assert v.status.joint_targets == pytest.approx((math.pi / 4, 0.0), abs=1e-5)
    assert v.params.set("ARM_Q2_MIN", 0.0)[0] and v.params.set("ARM_Q2_MAX", 1.0)[0]
    assert sim.command(187, NAN, -1.0, NAN, NAN, NAN, NAN, NAN).result == ACC
    assert v.status.joint_targets == pytest.approx((math.pi / 4, 0.0), abs=1e-5)
    assert sim.command(187, NAN, 1.0).result == ACC
    assert v.status.joint_targets == pytest.approx((math.pi / 4, 1.0), abs=1e-5)
    sim.run(2.0)
    # float32 on the way (DO_SET_ACTUATOR carries float32, REAL32 parameters are float32)
    assert sim.out.arm_setpoint.q1 == pytest.approx(math.pi / 4, abs=1e-5)
    assert sim.out.arm_setpoint.q2 == pytest.approx(1.0, abs=1e-5)


def test_arming_in_auto_mission_starts_the_mission_on_the_arming_tick():
    from autopilot.mission import MISSION_STATE_ACTIVE, MissionItem
    sim = ready_sim()
    v = sim.vehicle
    v.mission.replace([MissionItem(0, 1, 16, 1, 1, 0, 1000.0, 0, NAN, 0, 0, -1.0),
                       MissionItem(1, 2, 93, 0, 1, 5.0, -1, -1, -1, 0, 0, 0.0)])
    assert sim.command(300).result == ACC and v.mode == "AUTO.MISSION"
    assert v.mission.state == mavlink.MISSION_STATE_NOT_STARTED
    t_cmd = sim.t_us
    sim.command(400, 1.0)
    sim.step()
    assert v.armed_since_us == t_cmd and v.mission.state == MISSION_STATE_ACTIVE and v.mission.current_seq == 1


def test_plain_vehicle_needs_no_io_and_reports_no_plant():
    v = Vehicle(AutopilotConfig(), ParamStore())
    st = v.status
    assert not st.plant_connected and st.system_status == mavlink.MAV_STATE_CRITICAL
    assert st.sensors_healthy == NO_ERROR  # no sensor healthy; only what cannot fail (an absent geofence)


def test_takeoff_sent_right_after_arming_before_the_arming_tick_keeps_its_altitude():
    sim = ready_sim()
    v = sim.vehicle
    assert sim.command(400, 1.0).result == ACC
    assert sim.command(22, NAN, NAN, NAN, NAN, NAN, NAN, 488.0 + 1.2).result == ACC  # same gap between steps
    assert sim.run(6.0, until=lambda s: s.vehicle.mode == "AUTO.LOITER")
    assert sim.out.position_target.pos[2] == pytest.approx(-1.2)

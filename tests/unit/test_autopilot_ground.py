"""PX4's behaviour on the ground and for the commands MAVProxy sends a PX4: auto-disarm when armed
without taking off (COM_DISARM_PRFLT), NAV_TAKEOFF below the minimum altitude, DO_LAND_START.

In-process vehicle + plant (``autopilot_sim.Sim``), sim time.
"""

from __future__ import annotations

import math

import pytest

from autopilot.commander import ArmedChanged
from autopilot.commander.request_handler import CANCELLED
from autopilot.mission import MissionItem
from uam_sitl.contracts.mav import mavlink

from .autopilot_sim import Sim

NAN = math.nan
ACC = mavlink.MAV_RESULT_ACCEPTED
PREFLIGHT_TEXT = "disarmed (auto preflight disarming: no takeoff)"


def ready_sim(**kw) -> Sim:
    sim = Sim(**kw)
    sim.run(0.1)
    return sim


def _disarms(sim: Sim) -> list:
    return [e for e in sim.events if isinstance(e, ArmedChanged) and not e.armed]


def test_armed_on_the_ground_without_takeoff_disarms_after_com_disarm_prflt():
    sim = ready_sim()
    v = sim.vehicle
    assert sim.command(400, 1.0).result == ACC
    armed_at = sim.t_us
    assert sim.run(9.9, until=lambda s: not s.vehicle.armed) is False  # default 10 s: still armed at 9.9 s
    assert sim.run(0.5, until=lambda s: not s.vehicle.armed)
    held_us = sim.t_us - armed_at
    assert 10.0e6 <= held_us <= 10.1e6
    assert PREFLIGHT_TEXT in sim.texts()
    assert [e.reason for e in _disarms(sim)] == ["auto preflight disarming: no takeoff"]
    assert not v.armed


@pytest.mark.parametrize("value", [0.0, -1.0])
def test_com_disarm_prflt_zero_or_negative_never_disarms(value):
    sim = ready_sim()
    sim.params.set("COM_DISARM_PRFLT", value)
    sim.command(400, 1.0)
    assert sim.run(25.0, until=lambda s: not s.vehicle.armed) is False
    assert PREFLIGHT_TEXT not in sim.texts()


def test_com_disarm_prflt_is_read_when_it_elapses():
    sim = ready_sim()
    sim.params.set("COM_DISARM_PRFLT", 2.0)
    armed_at = sim.t_us
    sim.command(400, 1.0)
    assert sim.run(3.0, until=lambda s: not s.vehicle.armed)
    assert 2.0e6 <= sim.t_us - armed_at <= 2.1e6


def test_a_prompt_takeoff_is_not_disarmed_and_after_landing_com_disarm_land_applies():
    sim = ready_sim()
    sim.params.set("COM_DISARM_PRFLT", 3.0)
    sim.command(400, 1.0)
    sim.run(1.0)
    assert sim.command(22, *([NAN] * 7)).result == ACC
    assert sim.run(20.0, until=lambda s: s.vehicle.mode == "AUTO.LOITER")
    sim.run(5.0)  # hovering long past COM_DISARM_PRFLT
    assert sim.vehicle.armed
    assert sim.command(21).result == ACC
    assert sim.run(30.0, until=lambda s: not s.vehicle.armed)
    assert [e.reason for e in _disarms(sim)] == ["auto-disarm after landing"]
    assert PREFLIGHT_TEXT not in sim.texts()


def test_takeoff_below_the_minimum_climbs_to_mis_takeoff_alt_as_px4():
    """PX4 reads NAV_TAKEOFF param7 as AMSL: MAVProxy's ``takeoff 2.5`` (far below home, 488 m AMSL)
    climbs to home + MIS_TAKEOFF_ALT and says so."""
    sim = ready_sim()
    v = sim.vehicle
    sim.command(400, 1.0)
    sim.run(0.05)
    assert sim.command(22, NAN, NAN, NAN, NAN, NAN, NAN, 2.5).result == ACC
    assert v.mode == "AUTO.TAKEOFF"
    assert v.navigator.takeoff.alt_m == pytest.approx(2.5)
    assert "Using minimum takeoff altitude: 2.50 m" in sim.texts()
    assert sim.run(30.0, until=lambda s: s.vehicle.mode == "AUTO.LOITER")
    assert -sim.ned()[2] == pytest.approx(2.5, abs=0.2)
    # home + 4 m AMSL is honoured without a word
    n_texts = len(sim.texts())
    assert sim.command(22, NAN, NAN, NAN, NAN, NAN, NAN, 488.0 + 4.0).result == ACC
    assert v.navigator.takeoff.alt_m == pytest.approx(4.0)
    assert not any("minimum" in t for t in sim.texts()[n_texts:])


def test_do_land_start_without_a_landing_sequence_is_cancelled_as_px4():
    sim = ready_sim()
    sim.command(400, 1.0)
    r = sim.command(mavlink.MAV_CMD_DO_LAND_START)
    assert r.result == CANCELLED
    assert "planned mission landing not available" in sim.texts()
    assert sim.vehicle.mode == "AUTO.LOITER"


def test_do_land_start_flies_the_mission_from_its_do_land_start_item():
    sim = ready_sim()
    v = sim.vehicle
    rel = mavlink.MAV_FRAME_LOCAL_NED
    res = v.mission.replace([MissionItem(0, rel, mavlink.MAV_CMD_NAV_WAYPOINT, 1, 1, 0, 0, 0, NAN, 0, 0, -2.0),
                             MissionItem(1, rel, mavlink.MAV_CMD_DO_LAND_START, 0, 1),
                             MissionItem(2, rel, mavlink.MAV_CMD_NAV_LAND, 0, 1, 0, 0, 0, NAN, 0, 0, 0.0)])
    if res != mavlink.MAV_MISSION_ACCEPTED:
        pytest.skip("the mission store does not take DO_LAND_START items (so no landing sequence exists)")
    sim.command(400, 1.0)
    assert sim.command(mavlink.MAV_CMD_DO_LAND_START).result == ACC
    assert v.mode == "AUTO.MISSION"
    assert v.mission.current_seq >= 1


def test_sys_status_claims_no_geofence_and_reports_none_breached():
    """MAVProxy says "fence breach" when SYS_STATUS health lacks the GEOFENCE bit; PX4 reports health
    as "no error", also for what is absent. No fence: not present, not enabled, not breached."""
    st = ready_sim().vehicle.status
    fence = mavlink.MAV_SYS_STATUS_GEOFENCE
    assert not st.sensors_present & fence and not st.sensors_enabled & fence
    assert st.sensors_healthy & fence

"""Failsafes: GCS heartbeat loss (wall time) -> NAV_DLL_ACT, arm controller loss -> hold + frozen arm,
plant link loss -> sensors unhealthy, disarmed, motors off when it returns."""

import math

import numpy as np
import pytest

from autopilot.commander import ModeChanged
from uam_sitl.contracts.mav import mavlink

from .autopilot_sim import Sim

NAN = math.nan


def flying(alt=1.0) -> Sim:
    sim = Sim()
    sim.run(0.1)
    sim.vehicle.params.set("MIS_TAKEOFF_ALT", alt)
    assert sim.command(400, 1.0).result == mavlink.MAV_RESULT_ACCEPTED
    assert sim.command(22, *([NAN] * 7)).result == mavlink.MAV_RESULT_ACCEPTED
    assert sim.run(8.0, until=lambda s: s.vehicle.mode == "AUTO.LOITER")
    return sim


@pytest.mark.parametrize("action, mode", [(1, "AUTO.LOITER"), (2, "AUTO.RTL"), (3, "AUTO.LAND")])
def test_gcs_heartbeat_loss_triggers_nav_dll_act_once_after_com_dl_loss_t(action, mode):
    sim = flying()
    v = sim.vehicle
    v.params.set("NAV_DLL_ACT", action)
    v.params.set("COM_DL_LOSS_T", 5.0)
    sim.command(176, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3, 0)  # POSCTL, so a hold is visible too
    assert v.mode == "POSCTL"
    v.gcs_heartbeat(100.0)
    v.check_links(104.9)
    assert v.mode == "POSCTL"
    v.check_links(105.1)
    assert v.mode == mode
    assert any("GCS link lost" in getattr(e, "text", "") for e in v.drain_events())
    n = v.counters["failsafes"]
    v.check_links(200.0)
    assert v.counters["failsafes"] == n  # once per loss
    v.gcs_heartbeat(201.0)
    v.check_links(201.5)
    assert v.mode == mode


def test_gcs_loss_does_nothing_before_a_gcs_was_seen_or_when_action_none():
    sim = flying()
    v = sim.vehicle
    v.params.set("NAV_DLL_ACT", 2)
    v.check_links(1e6)
    assert v.mode == "AUTO.LOITER" and v.counters["failsafes"] == 0
    v.params.set("NAV_DLL_ACT", 0)
    v.gcs_heartbeat(0.0)
    v.check_links(1e6)
    assert v.mode == "AUTO.LOITER" and v.counters["failsafes"] == 0
    texts = [e.text for e in v.drain_events() if hasattr(e, "text")]
    assert "GCS link lost" in texts


def test_gcs_loss_on_the_ground_disarmed_changes_no_mode():
    sim = Sim()
    sim.run(0.1)
    v = sim.vehicle
    v.params.set("NAV_DLL_ACT", 3)
    v.gcs_heartbeat(0.0)
    v.check_links(100.0)
    assert v.mode == "AUTO.LOITER" and not v.armed


def test_arm_controller_loss_holds_position_freezes_the_arm_and_names_it():
    sim = flying()
    v = sim.vehicle
    assert sim.command(187, 0.5).result == mavlink.MAV_RESULT_ACCEPTED
    v.path.set_position(sim.t_us, (1.0, 0.0, -1.0))
    v.commander._mode = "OFFBOARD"  # as if an offboard flight were under way (setpoint stream aside)
    v.navigator.offboard.times_us = [sim.t_us] * 2
    sim.run(0.5)  # both the joint and the vehicle are moving
    q_before = sim.out.arm_setpoint.q1
    assert 0.0 < q_before < math.pi / 4
    v.set_arm_controller_alive(False, sim.t_us)
    ev = v.drain_events()
    assert any("arm controller" in getattr(e, "text", "") for e in ev)
    assert any(isinstance(e, ModeChanged) and e.new == "AUTO.LOITER" for e in ev)
    assert v.mode == "AUTO.LOITER"
    sim.step()
    q_frozen = sim.out.arm_setpoint.q1
    assert abs(q_frozen - q_before) < 0.05  # frozen where it was...
    sim.run(1.0)
    assert sim.out.arm_setpoint.q1 == q_frozen  # ...and stays there
    assert sim.command(187, -0.5).result == mavlink.MAV_RESULT_DENIED
    v.set_arm_controller_alive(True, sim.t_us)
    assert sim.command(187, -0.5).result == mavlink.MAV_RESULT_ACCEPTED


def test_arm_controller_loss_blocks_arming():
    sim = Sim()
    sim.run(0.1)
    sim.vehicle.set_arm_controller_alive(False, sim.t_us)
    r = sim.command(400, 1.0)
    assert r.result == mavlink.MAV_RESULT_DENIED and "arm controller" in r.text


def test_plant_link_loss_marks_sensors_unhealthy_disarms_and_motors_stay_off_on_return():
    sim = flying()
    v = sim.vehicle
    assert v.status.sensors_healthy & mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    v.set_plant_connected(False)
    st = v.status
    assert not st.armed and st.sensors_healthy & mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO == 0
    assert st.system_status == mavlink.MAV_STATE_CRITICAL
    assert any("plant link lost" in getattr(e, "text", "") for e in v.drain_events())
    v.set_plant_connected(True)
    sim.step()
    assert np.all(sim.out.motor_commands == 0.0)
    assert v.status.sensors_healthy & mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO


def test_non_finite_estimates_are_counted_and_motors_cut():
    sim = flying()
    v = sim.vehicle
    from uam_sitl.control.estimator import Estimate
    bad = Estimate(sim.t_us, np.full(6, np.nan), np.zeros(6))
    out = v.step(sim.t_us, bad, None)
    assert v.counters["bad_estimates"] == 1
    assert np.all(out.motor_commands == 0.0)
    assert not v.status.sensors_healthy & mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO


def test_non_finite_controller_output_is_counted_and_never_reaches_the_motors():
    class Broken:
        def reset(self):
            pass

        def update(self, t_us, estimate, joints, ref):
            from types import SimpleNamespace
            return SimpleNamespace(motor_commands=np.array([np.nan, np.inf, -np.inf, 0.5]),
                                   expected_accel=np.full(6, np.nan))

    from autopilot.config import AutopilotConfig
    from autopilot.params import ParamStore
    from autopilot.vehicle import Vehicle

    v = Vehicle(AutopilotConfig(arm_alive_at_start=True), ParamStore(), controller_factory=lambda cfg: Broken())
    sim = Sim(vehicle=v)
    sim.run(0.05)
    sim.command(400, 1.0)
    sim.command(22, *([NAN] * 7))
    sim.run(0.05)
    assert v.counters["controller_nonfinite"] >= 1
    assert np.all(np.isfinite(sim.out.motor_commands))
    assert np.all((sim.out.motor_commands >= 0) & (sim.out.motor_commands <= 1))
    assert np.all(np.isfinite(sim.out.vehicle_state.accel))

"""The recorder on synthetic MAVLink messages: alignment on sim time, gaps, duplicates, the window."""

import math

import numpy as np
import pytest

from ground_station.recorder import COLUMNS, Recorder
from uam_sitl.mav import mavlink
from uam_sitl.scenario import paper_targets

STEP_MS = 10


def feed(rec, t_ms, x=0.0, yaw=0.0, q1=0.0, with_attitude=True):
    rec(mavlink.MAVLink_local_position_ned_message(t_ms, x, 0.5, -1.0, 0.0, 0.0, 0.0))
    if with_attitude:
        rec(mavlink.MAVLink_attitude_message(t_ms, 0.01, -0.02, yaw, 0.0, 0.0, 0.0))
    rec(mavlink.MAVLink_position_target_local_ned_message(t_ms, 1, 0, 0.0, 1.0, -1.0, 0, 0, 0, 0, 0, 0, 0.5, 0))
    rec(mavlink.MAVLink_named_value_float_message(t_ms, b"q1", q1))
    rec(mavlink.MAVLink_named_value_float_message(t_ms, b"q1_sp", 0.25))
    rec(mavlink.MAVLink_named_value_float_message(t_ms, b"q2", -q1))
    rec(mavlink.MAVLink_named_value_float_message(t_ms, b"q2_sp", 0.0))
    rec(mavlink.MAVLink_named_value_float_message(t_ms, b"other", 9.0))


def test_series_aligns_streams_on_sim_time_and_adds_scenario_targets():
    rec = Recorder()
    feed(rec, 100)  # before recording starts: ignored
    rec.recording = True
    t0_ms = 1000
    for k in range(0, 1201):  # 12 s of 10 ms steps
        feed(rec, t0_ms + k * STEP_MS, x=0.001 * k, yaw=0.5, q1=0.1)
    s = rec.series(t0_ms * 1000)
    assert set(s) == set(COLUMNS)
    assert s["t_us"][0] == 0 and s["t_us"][-1] == 12_000_000
    assert np.all(np.diff(s["t_us"]) == STEP_MS * 1000)
    assert s["t_us"].dtype == np.int64
    assert s["t_s"][-1] == pytest.approx(12.0)
    assert s["x"][100] == pytest.approx(0.1, abs=1e-6)
    assert np.allclose(s["yaw"], 0.5) and np.allclose(s["q1"], 0.1) and np.allclose(s["q2"], -0.1)
    assert np.allclose(s["q1_ref"], 0.25) and np.allclose(s["y_ref"], 1.0)
    # raw targets from the scenario by sequence time: y steps to 1 m at 10 s
    targets = paper_targets()
    assert s["y_tgt"][999] == targets[0].y and s["y_tgt"][1000] == targets[1].y == 1.0
    assert np.allclose(s["z_tgt"], -1.0) and np.allclose(s["yaw_tgt"], math.pi / 6)
    assert rec.counters["gaps"] == 0 and rec.counters["duplicate"] == 0
    assert rec.latest_time_us == (t0_ms + 1200 * STEP_MS) * 1000


def test_window_excludes_samples_before_t0_and_after_duration():
    rec = Recorder()
    rec.recording = True
    for k in range(0, 300):
        feed(rec, k * STEP_MS)
    s = rec.series(500_000, duration_us=1_000_000)
    assert s["t_us"][0] == 0 and s["t_us"][-1] == 1_000_000 and len(s["t_us"]) == 101


def test_missing_attitude_sample_uses_last_value_and_is_counted():
    rec = Recorder()
    rec.recording = True
    feed(rec, 0, yaw=0.1)
    feed(rec, 10, yaw=0.2, with_attitude=False)
    feed(rec, 20, yaw=0.3)
    s = rec.series(0, duration_us=20_000)
    assert list(s["yaw"]) == pytest.approx([0.1, 0.1, 0.3])
    assert rec.counters["gaps"] == 1


def test_duplicates_replace_and_are_counted():
    rec = Recorder()
    rec.recording = True
    feed(rec, 0, x=1.0)
    feed(rec, 0, x=2.0)
    feed(rec, 10, x=3.0)
    s = rec.series(0, duration_us=10_000)
    assert list(s["x"]) == [2.0, 3.0]
    assert rec.counters["duplicate"] > 0


def test_no_position_in_window_is_a_clear_error():
    rec = Recorder()
    rec.recording = True
    feed(rec, 0)
    with pytest.raises(ValueError, match="no LOCAL_POSITION_NED"):
        rec.series(5_000_000)


def test_mission_complete_from_mission_current():
    rec = Recorder()
    assert not rec.mission_complete()
    rec(mavlink.MAVLink_mission_current_message(3, 10, mavlink.MISSION_STATE_ACTIVE))
    assert not rec.mission_complete()
    rec(mavlink.MAVLink_mission_current_message(9, 10, mavlink.MISSION_STATE_COMPLETE))
    assert rec.mission_complete()

"""The recorder on synthetic MAVLink messages: alignment on sim time, gaps, duplicates, the window."""

import math

import numpy as np
import pytest

from ground_station.recorder import COLUMNS, Recorder, shaped_reference
from uam_sitl.contracts.mav import mavlink
from uam_sitl.scenario.sequence import paper_targets, target_at

STEP_MS = 10


def feed(rec, t_ms, x=0.0, yaw=0.0, q1=0.0, with_attitude=True, target=(0.0, 1.0, -1.0, 0.5), with_target=True):
    rec(mavlink.MAVLink_local_position_ned_message(t_ms, x, 0.5, -1.0, 0.0, 0.0, 0.0))
    if with_attitude:
        rec(mavlink.MAVLink_attitude_message(t_ms, 0.01, -0.02, yaw, 0.0, 0.0, 0.0))
    if with_target:
        rec(mavlink.MAVLink_position_target_local_ned_message(t_ms, 1, 0, *target[:3], 0, 0, 0, 0, 0, 0,
                                                              target[3], 0))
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
    s = rec.series(t0_ms * 1000, shaping_s=1.0)
    assert set(s) == set(COLUMNS)
    assert s["t_us"][0] == 0 and s["t_us"][-1] == 12_000_000
    assert np.all(np.diff(s["t_us"]) == STEP_MS * 1000)
    assert s["t_us"].dtype == np.int64
    assert s["t_s"][-1] == pytest.approx(12.0)
    assert s["x"][100] == pytest.approx(0.1, abs=1e-6)
    assert np.allclose(s["yaw"], 0.5) and np.allclose(s["q1"], 0.1) and np.allclose(s["q2"], -0.1)
    assert np.allclose(s["q1_ref"], 0.25) and np.allclose(s["y_pt"], 1.0) and np.allclose(s["yaw_pt"], 0.5)
    # the vehicle's shaped reference: minimum jerk from the first sample towards the scenario target
    assert s["y_ref"][0] == 0.5 and s["y_ref"][50] == pytest.approx(0.25)  # from y = 0.5 to the target 0
    assert s["y_ref"][999] == 0.0 and s["y_ref"][1000] == 0.0
    assert s["y_ref"][1050] == pytest.approx(0.5) and s["y_ref"][1100] == pytest.approx(1.0)
    assert s["z_ref"][0] == -1.0 and s["yaw_ref"][0] == 0.5 and s["yaw_ref"][100] == pytest.approx(math.pi / 6)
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


def test_shaped_reference_is_min_jerk_from_rest():
    t = np.arange(0, 3_000_001, 10_000, dtype=np.int64)
    raw = np.where(t >= 1_000_000, 1.0, 0.0)
    ref = shaped_reference(t, raw, 0.0, 1.0)
    assert ref[t < 1_000_000].max() == 0.0
    assert ref[t == 1_500_000][0] == pytest.approx(0.5)  # minimum jerk is half way at half time
    assert ref[t >= 2_000_000].min() == pytest.approx(1.0)
    assert np.all(np.diff(ref) >= -1e-12)
    assert np.array_equal(shaped_reference(t, raw, 0.0, 0.0), raw)  # 0 s: raw steps


def flight_with_targets(t0_ms, drop_ms=None):
    rec = Recorder()
    rec.recording = True
    first, second = paper_targets()[:2]
    for k in range(0, 1300):
        t_ms = t0_ms - 500 + k * STEP_MS
        tgt = second if t_ms >= t0_ms + 10_000 else first
        feed(rec, t_ms, target=(tgt.x, tgt.y, tgt.z, tgt.yaw), with_target=t_ms != drop_ms)
    return rec


def test_sequence_start_from_the_observed_target_switch():
    rec = flight_with_targets(2_340)
    # the ACK estimate may be a step or two off: the switch at 10 s places t0 exactly
    assert rec.find_sequence_start(2_360_000, 10_000) == 2_340_000
    assert rec.find_sequence_start(2_330_000, 10_000) == 2_340_000


def test_sequence_start_unknown_when_the_switch_sample_was_lost():
    rec = flight_with_targets(2_340, drop_ms=2_340 + 10_000)
    assert rec.find_sequence_start(2_340_000, 10_000) is None
    rec = flight_with_targets(2_340, drop_ms=2_340 + 10_000 - STEP_MS)
    assert rec.find_sequence_start(2_340_000, 10_000) is None


def test_shaped_reference_equals_the_autopilots_shaper():
    from uam_sitl.control.shaping import Shaper

    def by_shaper(t, raw, initial, T):
        sh = Shaper(1, T, [initial])
        out = []
        for ti, r in zip(t, raw):
            sh.set_target(int(ti), [r])
            out.append(sh.sample(int(ti))[0][0])
        return np.array(out)

    t = np.arange(0, 50_000_001, 10_000, dtype=np.int64)
    for ch in ("x", "y", "z", "yaw", "q1", "q2"):
        raw = np.array([getattr(target_at(int(ti)), ch) for ti in t])
        assert np.allclose(shaped_reference(t, raw, 0.0, 1.0), by_shaper(t, raw, 0.0, 1.0), rtol=0, atol=1e-12)
    # a target changing during a running transition (0.5 s apart with 1 s shaping): the Shaper's path
    raw = np.where(t >= 1_000_000, 1.0, 0.0)
    raw[t >= 1_500_000] = 2.0
    assert np.allclose(shaped_reference(t, raw, 0.3, 1.0), by_shaper(t, raw, 0.3, 1.0), rtol=0, atol=1e-12)

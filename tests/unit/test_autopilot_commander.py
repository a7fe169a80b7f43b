"""The commander's pure decisions: mode decoding, prearm checks, offboard stream, land detector."""

from autopilot.commander import (MODE_CUSTOM, LandDetector, dll_failsafe_mode, mode_from_custom, mode_from_parts,
                                 offboard_stream_ok, prearm_failures)
from uam_sitl.contracts.mav import PX4_MODES, px4_custom_mode


def test_px4_mode_encoding_round_trips_and_unknown_modes_are_none():
    for name, (main, sub) in PX4_MODES.items():
        assert mode_from_custom(MODE_CUSTOM[name]) == name
        assert mode_from_parts(main, sub) == name
    assert mode_from_parts(4, 0) == "AUTO.LOITER"  # PX4: AUTO without sub mode is hold
    assert mode_from_parts(6, 3) == "OFFBOARD"  # sub mode ignored outside AUTO
    assert mode_from_parts(1, 0) is None  # MANUAL: not flown here
    assert mode_from_custom(px4_custom_mode(4, 9)) is None


def test_dll_actions_use_px4_numbering():
    assert [dll_failsafe_mode(a) for a in range(5)] == [None, "AUTO.LOITER", "AUTO.RTL", "AUTO.LAND", None]


def test_offboard_stream_needs_a_setpoint_fresher_than_the_minimum_rate():
    gap = 500_000
    assert not offboard_stream_ok([], 0, gap)
    assert offboard_stream_ok([1_000_000], 1_000_000, gap)  # one fresh setpoint (MAVSDK's start pattern)
    assert offboard_stream_ok([600_000, 1_000_000], 1_500_000, gap)
    assert not offboard_stream_ok([600_000, 1_000_000], 1_500_001, gap)  # newest too old
    assert not offboard_stream_ok([1_000_000], 400_000, gap)  # stamped in the future: not a stream


def ok_inputs(**over):
    kw = dict(plant_connected=True, estimate_ok=True, estimate_age_us=0, state_timeout_us=200_000, landed=True,
              arm_required=True, arm_alive=True, roll=0.0, pitch=0.0)
    kw.update(over)
    return kw


def test_prearm_failures_name_each_failed_check():
    assert prearm_failures(**ok_inputs()) == []
    assert prearm_failures(**ok_inputs(plant_connected=False)) == ["plant link down"]
    assert prearm_failures(**ok_inputs(estimate_age_us=300_000)) == ["state estimate stale"]
    assert prearm_failures(**ok_inputs(estimate_ok=False)) == ["no valid state estimate"]
    assert prearm_failures(**ok_inputs(landed=False)) == ["not landed"]
    assert prearm_failures(**ok_inputs(arm_alive=False)) == ["arm controller not alive"]
    assert prearm_failures(**ok_inputs(arm_alive=False, arm_required=False)) == []
    assert prearm_failures(**ok_inputs(pitch=0.5)) == ["vehicle tilted"]


def test_land_detector_takeoff_at_once_touchdown_after_the_hold_time():
    d = LandDetector(tolerance_m=0.08, speed_mps=0.15, hold_us=500_000)
    assert d.landed and d.update(0, 0.0, 0.0) is None
    assert d.update(10_000, 0.2, 0.5) == "takeoff" and not d.landed
    assert d.update(20_000, 0.05, -0.5) is None  # low but still falling fast
    assert d.update(30_000, 0.0, 0.0) is None
    assert d.update(529_999, 0.0, 0.0) is None and not d.landed
    assert d.update(530_000, 0.0, 0.0) == "touchdown" and d.landed and d.landed_since_us == 530_000
    assert d.update(540_000, 0.0, 0.0) is None

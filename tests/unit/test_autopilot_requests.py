"""The MAVLink edge's decoding: COMMAND_LONG / COMMAND_INT params and SET_MODE -> typed requests."""

import math

import pytest

from autopilot.command_handler import decode_command, decode_set_mode
from autopilot.requests import (ArmRequest, JointRequest, LandRequest, MissionStartRequest, ModeRequest,
                                RefusedRequest, RtlRequest, TakeoffRequest, UnsupportedRequest)
from uam_sitl.contracts.mav import mavlink, px4_custom_mode

NAN = math.nan
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
DENIED, UNSUPPORTED, FAILED = mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED, mavlink.MAV_RESULT_FAILED


def p7(*params):
    return tuple(params) + (0.0,) * (7 - len(params))


def test_arm_disarm_and_the_force_magic():
    assert decode_command(400, p7(1.0)) == ArmRequest(True, False)
    assert decode_command(400, p7(0.0, 21196)) == ArmRequest(False, True)
    assert decode_command(400, p7(2.0)) == RefusedRequest(DENIED, "arm: param1 must be 0 or 1, got 2")


@pytest.mark.parametrize("frame, amsl", [(None, True), (mavlink.MAV_FRAME_GLOBAL_INT, True),
                                         (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, False),
                                         (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, False)])
def test_takeoff_altitude_is_amsl_unless_a_command_int_says_relative(frame, amsl):
    req = decode_command(22, (NAN, NAN, NAN, 90.0, 0, 0, 490.0), frame)
    assert req == TakeoffRequest(alt_m=490.0, amsl=amsl, yaw_deg=90.0)


def test_takeoff_checks_wait_for_the_vehicle():
    # an absurd altitude or yaw is the vehicle's to refuse: "not armed" comes first there
    req = decode_command(22, (NAN, NAN, NAN, 500.0, NAN, NAN, math.inf))
    assert isinstance(req, TakeoffRequest) and req.alt_m == math.inf and req.yaw_deg == 500.0


def test_land_rtl_and_mission_start():
    assert decode_command(21, p7()) == LandRequest()
    assert decode_command(20, p7()) == RtlRequest()
    assert decode_command(300, p7(3.0)) == MissionStartRequest(3.0)


def test_do_set_mode_uses_px4_parts_and_refuses_bad_flags():
    assert decode_command(176, p7(CUSTOM, 4, 4)) == ModeRequest("AUTO.MISSION", "command")
    assert decode_command(176, p7(CUSTOM, 4, 0)) == ModeRequest("AUTO.LOITER", "command")
    assert decode_command(176, p7(CUSTOM, 1, 0)) == ModeRequest(None, "command")  # MANUAL: not flown here
    assert decode_command(176, p7(0, 3, 0)) == RefusedRequest(UNSUPPORTED, "set mode: only custom (PX4) modes")
    assert decode_command(176, p7(NAN, 3, 0)) == RefusedRequest(DENIED, "set mode denied: params not finite")


def test_set_mode_message():
    assert decode_set_mode(CUSTOM, px4_custom_mode(4, 6)) == ModeRequest("AUTO.LAND", "SET_MODE")
    assert decode_set_mode(0, 0) == RefusedRequest(UNSUPPORTED, "SET_MODE without custom mode unsupported")


def test_actuator_params_are_range_checked_at_the_edge():
    req = decode_command(187, (0.5, NAN, NAN, NAN, NAN, NAN, 0.0))
    assert isinstance(req, JointRequest) and req.p1 == 0.5 and math.isnan(req.p2)
    assert decode_command(187, p7(1.5)) == RefusedRequest(DENIED, "actuator denied: param1 1.5 outside -1..1")
    assert decode_command(187, p7(0.1, 0.1, 0, 0, 0, 0, 2.0)) == \
        RefusedRequest(DENIED, "actuator denied: set index 2")


def test_unknown_commands_and_bad_param_counts():
    assert decode_command(31000, p7(1.0)) == UnsupportedRequest("command 31000")
    assert decode_command(400, (1.0, 0.0)) == RefusedRequest(FAILED, "command 400: expected 7 params")
    assert decode_command(400, None) == RefusedRequest(FAILED, "command 400: expected 7 params")
    # an unreadable param is NaN, as pymavlink never gives it but a hand-made message might
    assert decode_command(400, ("x", 0, 0, 0, 0, 0, 0)) == RefusedRequest(DENIED, "arm: param1 must be 0 or 1, got nan")


def test_base_mode_without_custom_flag_is_read_as_px4_reads_it():
    auto, manual, guided, stabilize = 4, 64, 8, 16  # MAV_MODE_FLAG_*
    assert decode_command(176, p7(auto, 0, 0)) == ModeRequest("AUTO.MISSION", "command")  # MAVProxy's `mode 4`
    assert decode_command(176, p7(auto | manual | guided, 0, 0)) == ModeRequest("AUTO.MISSION", "command")
    assert decode_command(176, p7(manual | guided, 0, 0)) == ModeRequest("POSCTL", "command")
    assert decode_command(176, p7(manual | stabilize, 0, 0)) == ModeRequest(None, "command")  # STABILIZED
    assert decode_command(176, p7(manual, 0, 0)) == ModeRequest(None, "command")  # MANUAL
    assert decode_set_mode(auto, 0) == ModeRequest("AUTO.MISSION", "SET_MODE")
    assert decode_set_mode(manual | guided, 12345) == ModeRequest("POSCTL", "SET_MODE")
    assert decode_set_mode(guided | stabilize, 0) == RefusedRequest(UNSUPPORTED, "SET_MODE without custom mode unsupported")

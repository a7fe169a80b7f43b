"""The autopilot's MAVLink face over real UDP against real processes (uam-sim + uam-autopilot).

One plant + autopilot pair for the module (``--no-zenoh``, arm controller not required, speed 1);
each test talks to it with a pymavlink client and leaves the vehicle disarmed on the ground.
"""

from __future__ import annotations

import math
import os
import struct

import pytest

from uam_sitl.contracts.mav import decode_param_value as decode_value, encode_param_value as encode_value
from autopilot.telemetry import CAPABILITIES
from uam_sitl.contracts.geo import DEFAULT_HOME, to_e7

from .autopilot_support import HEALTH_BITS, PREARM_BIT, AutopilotStack, M, healthy_client, raw_udp

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    with AutopilotStack(tmp_path_factory.mktemp("ap_protocol")) as st:
        yield st


@pytest.fixture(scope="module")
def api(stack):
    with healthy_client(stack) as c:
        yield c


# --- identity -------------------------------------------------------------------------------------------
def test_heartbeat_identity(api):
    hb = api.wait_heartbeat(5)
    assert hb.get_srcComponent() == 1
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    main_mode = (hb.custom_mode >> 16) & 0xFF
    assert main_mode in (3, 4, 6), f"not a PX4 mode this vehicle flies: {hb.custom_mode:#x}"


def test_gcs_link_gets_heartbeats_too(stack, api):
    with stack.client("gcs") as gcs:
        assert gcs.wait_heartbeat(5) is not None


def test_autopilot_version_via_request_message(api):
    mark = api.mark()
    api.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    acks = api.acks_for(M.MAV_CMD_REQUEST_MESSAGE)
    versions = api.since(mark, "AUTOPILOT_VERSION")
    assert len(acks) == 1 and acks[0].result == M.MAV_RESULT_ACCEPTED
    assert acks[0].target_system == 255 and acks[0].target_component == 190
    assert len(versions) == 1
    caps = versions[0].capabilities
    for bit in (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT, M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
                M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED, M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                M.MAV_PROTOCOL_CAPABILITY_MAVLINK2):
        assert caps & bit, f"capability bit {bit} missing"
    assert caps == CAPABILITIES


def test_home_position_on_request(api):
    mark = api.mark()
    ack = api.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    home = api.wait_since(mark, "HOME_POSITION", 2)  # sent just before the ACK
    assert home is not None
    assert abs(home.latitude - to_e7(DEFAULT_HOME.lat_deg)) <= 1
    assert abs(home.longitude - to_e7(DEFAULT_HOME.lon_deg)) <= 1


def test_sys_status_sensor_and_prearm_bits(api):
    st = api.wait_sensors_healthy(HEALTH_BITS | PREARM_BIT, 10)
    assert st is not None, "no SYS_STATUS with gyro/accel/mag/GPS healthy and prearm ok"
    assert st.onboard_control_sensors_present & HEALTH_BITS == HEALTH_BITS
    assert st.onboard_control_sensors_present & PREARM_BIT


def test_telemetry_list_is_streamed(api):
    wanted = {"SYS_STATUS", "EXTENDED_SYS_STATE", "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
              "GLOBAL_POSITION_INT", "GPS_RAW_INT", "HOME_POSITION", "POSITION_TARGET_LOCAL_NED", "SYSTEM_TIME",
              "MISSION_CURRENT", "NAMED_VALUE_FLOAT"}
    mark = api.mark()
    got: set = set()
    api.recv_until(lambda m: got.add(m.get_type()) or wanted <= got, 30.0)  # slow machine: wait for all
    assert wanted <= got, f"missing {wanted - got}"
    api.wait("NAMED_VALUE_FLOAT", 5)
    assert api.since(mark, "NAMED_VALUE_FLOAT")
    names = {m.name for m in api.seen if m.get_type() == "NAMED_VALUE_FLOAT"}
    assert {"q1_sp", "q2_sp"} <= names  # no arm bus here: no measured q1/q2, the setpoints still go out
    gpos = api.wait("GLOBAL_POSITION_INT", 2)
    assert abs(gpos.lat - to_e7(DEFAULT_HOME.lat_deg)) < 2000 and abs(gpos.relative_alt) < 200


# --- commands --------------------------------------------------------------------------------------------
def test_unknown_command_gets_exactly_one_unsupported_ack(api):
    api.mav.command_long_send(1, 1, 31999, 0, 1, 2, 3, 4, 5, 6, 7)
    acks = api.acks_for(31999)
    assert [a.result for a in acks] == [M.MAV_RESULT_UNSUPPORTED]


def test_takeoff_while_disarmed_is_denied_once(api):
    api.mav.command_long_send(1, 1, M.MAV_CMD_NAV_TAKEOFF, 0, *([math.nan] * 7))
    acks = api.acks_for(M.MAV_CMD_NAV_TAKEOFF)
    assert [a.result for a in acks] == [M.MAV_RESULT_DENIED]


def test_retried_duplicates_each_get_one_ack_with_the_same_result(api):
    for conf in range(3):  # what MAVSDK does when an ACK is slow: same command, confirmation + 1
        api.mav.command_long_send(1, 1, M.MAV_CMD_NAV_TAKEOFF, conf, *([math.nan] * 7))
    acks = api.acks_for(M.MAV_CMD_NAV_TAKEOFF, 3)
    assert [a.result for a in acks] == [M.MAV_RESULT_DENIED] * 3


def test_command_int_is_answered(api):
    api.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL, 31998, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    acks = api.acks_for(31998)
    assert [a.result for a in acks] == [M.MAV_RESULT_UNSUPPORTED]


def test_command_for_another_system_is_ignored(api):
    api.mav.command_long_send(7, 1, 31997, 0, 0, 0, 0, 0, 0, 0, 0)
    assert api.acks_for(31997, 1, timeout=2.0, settle=0.0) == []


def _sim_gaps(msgs) -> list:
    times = [m.time_boot_ms for m in msgs]
    return sorted({b - a for a, b in zip(times, times[1:])})


def test_set_message_interval_on_sim_time(api):
    mid = M.MAVLINK_MSG_ID_ATTITUDE
    ack = api.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 20_000)  # 50 Hz
    assert ack.result == M.MAV_RESULT_ACCEPTED
    api.wait("ATTITUDE", 5)  # the first one after the change may follow an old-schedule one
    msgs = api.collect_n("ATTITUDE", 12)
    assert len(msgs) == 12 and _sim_gaps(msgs) == [20], "50 Hz in sim time: every 20 ms of time_boot_ms"
    ack = api.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, -1)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    i = api.mark()  # the link sends in order: nothing after the ACK follows the old schedule
    t0 = api.wait("SYSTEM_TIME", 5).time_boot_ms
    assert api.wait("SYSTEM_TIME", 30, lambda m: m.time_boot_ms >= t0 + 500) is not None  # 0.5 s sim time
    assert api.since(i, "ATTITUDE") == [] and api.since(i, "LOCAL_POSITION_NED") != []
    ack = api.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 0)  # back to the default (20 Hz)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    api.wait("ATTITUDE", 5)
    assert _sim_gaps(api.collect_n("ATTITUDE", 8)) == [50]
    ack = api.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 0xFFFF, 1000)
    assert ack.result == M.MAV_RESULT_UNSUPPORTED


def test_message_interval_is_per_link(stack, api):
    with stack.client("gcs") as gcs:
        assert gcs.wait_heartbeat(10) is not None
        gcs.mav.command_long_send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_VFR_HUD, -1, 0, 0, 0, 0, 0)
        assert gcs.wait("COMMAND_ACK", 5).result == M.MAV_RESULT_ACCEPTED
        i = gcs.mark()  # the link sends in order: nothing after the ACK follows the old schedule
        t0 = gcs.wait("SYSTEM_TIME", 5).time_boot_ms
        assert gcs.wait("SYSTEM_TIME", 30, lambda m: m.time_boot_ms >= t0 + 500) is not None
        assert gcs.since(i, "VFR_HUD") == [] and gcs.since(i, "ATTITUDE") != []
        assert len(api.collect_n("VFR_HUD", 3)) == 3  # the API link keeps its default


def test_request_data_stream_mavproxy_style(stack):
    with stack.client("gcs") as gcs:
        assert gcs.wait_heartbeat(10) is not None
        gcs.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTRA1, 0, 0)  # stop attitude
        gcs.mav.timesync_send(0, 42)  # no ACK for REQUEST_DATA_STREAM: a TIMESYNC marks "handled"
        assert gcs.wait("TIMESYNC", 10, lambda m: m.ts1 == 42) is not None
        i = gcs.mark()
        t0 = gcs.wait("SYSTEM_TIME", 5).time_boot_ms
        assert gcs.wait("SYSTEM_TIME", 30, lambda m: m.time_boot_ms >= t0 + 500) is not None
        assert gcs.since(i, "ATTITUDE") == [] and gcs.since(i, "LOCAL_POSITION_NED") != []
        gcs.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTRA1, 10, 1)  # 10 Hz
        gcs.wait("ATTITUDE", 5)
        assert _sim_gaps(gcs.collect_n("ATTITUDE", 6)) == [100]
        gcs.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTRA1, 0, 1)  # start at the default


def test_timesync_answered_with_sim_time(api):
    mark = api.mark()
    api.mav.timesync_send(0, 123456789)
    ts = api.wait("TIMESYNC", 10, lambda m: m.ts1 == 123456789)
    assert ts is not None and ts.tc1 > 0, [str(m) for m in api.seen if m.get_type() in ("TIMESYNC",)]
    st = api.wait("SYSTEM_TIME", 3)
    assert abs(ts.tc1 // 1_000_000 - st.time_boot_ms) < 3000  # both are sim time


def test_client_that_sends_first_is_answered_on_that_socket(stack, api):
    probe = M.MAVLink(None, srcSystem=250, srcComponent=190)
    probe.robust_parsing = True
    frame = M.MAVLink_command_long_message(1, 1, 31996, 0, 0, 0, 0, 0, 0, 0, 0).pack(probe)
    s = raw_udp(stack.ep.gcs_local_port, frame)
    try:
        s.settimeout(0.3)
        acks = []
        for _ in range(60):  # heartbeats and telemetry come too: read until the ACK
            try:
                data, addr = s.recvfrom(65535)
            except OSError:
                continue
            assert addr[1] == stack.ep.gcs_local_port  # answered on the socket it came in on
            for m in probe.parse_buffer(data) or []:
                if m.get_type() == "COMMAND_ACK":
                    acks.append(m)
            if acks:
                break
        assert acks and acks[0].command == 31996 and acks[0].result == M.MAV_RESULT_UNSUPPORTED
        assert acks[0].target_system == 250
    finally:
        s.close()


# --- parameters -----------------------------------------------------------------------------------------
def test_param_list_is_complete_and_indexed(api):
    api.mav.param_request_list_send(1, 1)
    first = api.wait("PARAM_VALUE", 10)
    assert first is not None
    count = first.param_count
    values = [first] + api.collect_n("PARAM_VALUE", count - 1, 20)
    values += api.collect(0.5, "PARAM_VALUE")  # nothing more should come
    by_index = {v.param_index: v.param_id for v in values}
    assert sorted(by_index) == list(range(count)), "every index exactly once"
    names = set(by_index.values())
    for name in ("UAM_CTRL", "ISMC_K1", "ISMC_K2", "ISMC_W", "ISMC_Q", "ISMC_LAMBDA", "PID_KP", "PID_KI", "PID_KD",
                 "MIS_TAKEOFF_ALT", "ARM_Q1_MIN", "ARM_Q2_MAX"):
        assert name in names


def test_param_read_by_name_and_index(api):
    v = api.read_param("ISMC_K1")
    assert v is not None and v.param_type == M.MAV_PARAM_TYPE_REAL32 and v.param_value == pytest.approx(5.0)
    api.mav.param_request_read_send(1, 1, b"", v.param_index)
    w = api.wait("PARAM_VALUE", 2, lambda p: p.param_index == v.param_index)
    assert w is not None and w.param_id == "ISMC_K1"


def test_param_int32_bytewise_encoding(api):
    v = api.read_param("UAM_CTRL")
    assert v.param_type == M.MAV_PARAM_TYPE_INT32
    assert decode_value(v.param_value, M.MAV_PARAM_TYPE_INT32) in (0, 1, 2)
    # byte-wise: the float's bytes are the int32's bytes (1 -> a denormal, not 1.0)
    assert struct.pack("<f", encode_value(1, M.MAV_PARAM_TYPE_INT32)) == struct.pack("<i", 1)


def test_param_set_accept_and_refuse(api):
    ok = api.set_param("MIS_TAKEOFF_ALT", 3.5, M.MAV_PARAM_TYPE_REAL32)
    assert ok.param_value == pytest.approx(3.5)
    assert api.read_param("MIS_TAKEOFF_ALT").param_value == pytest.approx(3.5)
    mark = api.mark()
    refused = api.set_param("MIS_TAKEOFF_ALT", 5000.0, M.MAV_PARAM_TYPE_REAL32)
    assert refused.param_value == pytest.approx(3.5), "a refused set answers with the old value"
    text = api.wait_since(mark, "STATUSTEXT", 2, lambda s: "MIS_TAKEOFF_ALT" in s.text)
    assert text is not None
    nan_set = api.set_param("MIS_TAKEOFF_ALT", math.nan, M.MAV_PARAM_TYPE_REAL32)
    assert nan_set.param_value == pytest.approx(3.5)
    ok = api.set_param("MIS_TAKEOFF_ALT", 2.5, M.MAV_PARAM_TYPE_REAL32)
    assert ok.param_value == pytest.approx(2.5)


def test_param_change_is_announced_on_the_other_link(stack, api):
    with stack.client("gcs") as gcs:
        assert gcs.wait_heartbeat(10) is not None
        v = api.set_param("RTL_RETURN_ALT", 4.5, M.MAV_PARAM_TYPE_REAL32)
        assert v is not None and v.param_value == pytest.approx(4.5)
        seen = gcs.wait("PARAM_VALUE", 5, lambda p: p.param_id == "RTL_RETURN_ALT")
        assert seen is not None and seen.param_value == pytest.approx(4.5)
        api.set_param("RTL_RETURN_ALT", 3.0, M.MAV_PARAM_TYPE_REAL32)


def test_param_set_int_and_unknown(api):
    v = api.set_param("NAV_DLL_ACT", 7, M.MAV_PARAM_TYPE_INT32)  # out of range 0..3
    assert decode_value(v.param_value, M.MAV_PARAM_TYPE_INT32) == 0
    mark = api.mark()
    api.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32)
    assert api.wait_since(mark, "STATUSTEXT", 2, lambda s: "NO_SUCH_PARAM" in s.text) is not None


# --- missions --------------------------------------------------------------------------------------------
def _items(n: int) -> list:
    out = []
    for seq in range(n):
        out.append(M.MAVLink_mission_item_int_message(
            1, 1, seq, M.MAV_FRAME_LOCAL_NED, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.5, 0.0, math.nan,
            int(seq * 1e4), 0, -1.0, M.MAV_MISSION_TYPE_MISSION))
    return out


def _upload(api, items, mission_type=M.MAV_MISSION_TYPE_MISSION):
    api.mav.mission_count_send(1, 1, len(items), mission_type)
    while True:
        m = api.recv_until(lambda x: x.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), 3.0)
        if m is None or m.get_type() == "MISSION_ACK":
            return m
        api.mav.send(items[m.seq])


def test_mission_upload_download_clear(api):
    items = _items(3)
    ack = _upload(api, items)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
    api.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
    count = api.wait("MISSION_COUNT", 2)
    assert count.count == 3
    for seq in range(3):
        api.mav.mission_request_int_send(1, 1, seq, M.MAV_MISSION_TYPE_MISSION)
        it = api.wait("MISSION_ITEM_INT", 2, lambda m, s=seq: m.seq == s)
        assert it is not None and (it.x, it.y, it.z, it.command) == (items[seq].x, 0, -1.0, M.MAV_CMD_NAV_WAYPOINT)
    api.mav.mission_request_send(1, 1, 1)  # the old non-INT request is answered with MISSION_ITEM_INT too
    assert api.wait("MISSION_ITEM_INT", 2, lambda m: m.seq == 1) is not None
    api.mav.mission_request_int_send(1, 1, 9, M.MAV_MISSION_TYPE_MISSION)
    bad = api.wait("MISSION_ACK", 2)
    assert bad.type == M.MAV_MISSION_INVALID_SEQUENCE
    api.mav.mission_set_current_send(1, 1, 2)
    assert api.wait("MISSION_CURRENT", 5, lambda m: m.seq == 2 and m.total == 3) is not None
    mark = api.mark()
    ack = api.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 1)  # the command form of the same
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert api.wait_since(mark, "MISSION_CURRENT", 3, lambda m: m.seq == 1) is not None
    ack = api.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 7)
    assert ack is not None and ack.result == M.MAV_RESULT_DENIED
    api.mav.mission_clear_all_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
    assert api.wait("MISSION_ACK", 2).type == M.MAV_MISSION_ACCEPTED
    api.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
    assert api.wait("MISSION_COUNT", 2).count == 0


def test_mission_out_of_sequence_item_and_retry(api):
    items = _items(2)
    api.mav.mission_count_send(1, 1, 2, M.MAV_MISSION_TYPE_MISSION)
    req = api.wait("MISSION_REQUEST_INT", 2)
    assert req.seq == 0
    api.mav.send(items[1])  # wrong item
    ack = api.wait("MISSION_ACK", 2)
    assert ack.type == M.MAV_MISSION_INVALID_SEQUENCE
    again = api.wait("MISSION_REQUEST_INT", 2)
    assert again.seq == 0, "the expected item is requested again"
    api.mav.send(items[0])
    assert api.wait("MISSION_REQUEST_INT", 2, lambda r: r.seq == 1) is not None
    api.mav.send(items[1])
    assert api.wait("MISSION_ACK", 2).type == M.MAV_MISSION_ACCEPTED


def test_mission_upload_times_out_with_rerequests(api):
    mark = api.mark()
    api.mav.mission_count_send(1, 1, 2, M.MAV_MISSION_TYPE_MISSION)
    assert api.wait("MISSION_ACK", 20) is not None, "the abandoned upload never ended"
    api.collect(0.5)
    reqs = api.since(mark, "MISSION_REQUEST_INT")
    acks = api.since(mark, "MISSION_ACK")
    assert len(reqs) == 6 and all(r.seq == 0 for r in reqs), "first request + 5 retries"
    assert [a.type for a in acks] == [M.MAV_MISSION_OPERATION_CANCELLED]


def test_mission_other_types(api):
    api.mav.mission_count_send(1, 1, 1, 3)  # a mission type nobody serves: refused at once
    ack = api.wait("MISSION_ACK", 2)
    assert ack.type == M.MAV_MISSION_UNSUPPORTED and ack.mission_type == 3
    api.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_RALLY)
    count = api.wait("MISSION_COUNT", 2)
    assert count.count == 0 and count.mission_type == M.MAV_MISSION_TYPE_RALLY


def test_mission_with_unsupported_item_is_rejected(api):
    api.mav.mission_clear_all_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
    assert api.wait("MISSION_ACK", 2).type == M.MAV_MISSION_ACCEPTED
    bad = [M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_LOCAL_NED, 31000, 0, 1, 0, 0, 0, 0, 0, 0, -1.0,
                                              M.MAV_MISSION_TYPE_MISSION)]
    ack = _upload(api, bad)
    assert ack is not None and ack.type not in (M.MAV_MISSION_ACCEPTED,)
    api.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
    assert api.wait("MISSION_COUNT", 2).count == 0, "a rejected upload leaves the old (empty) mission"


# --- bad input ---------------------------------------------------------------------------------------------
def test_random_datagrams_and_bad_crcs_change_only_counters(stack, api):
    import numpy as np

    rng = np.random.default_rng(1234)
    before = api.wait("SYS_STATUS", 3)
    hb_before = api.wait_heartbeat(3)
    good = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    enc = M.MAVLink(None, srcSystem=255, srcComponent=190)
    frame = bytearray(good.pack(enc))
    frame[-1] ^= 0xFF  # bad CRC: an ARM that must not arm
    s = raw_udp(stack.ep.api_local_port, bytes(frame))
    try:
        for i in range(2000):
            n = int(rng.integers(1, 300))
            data = bytes(rng.integers(0, 256, n, dtype=np.uint8))
            if i % 7 == 0:
                data = b"\xfd" + data  # looks like a MAVLink 2 start
            s.sendto(data, ("127.0.0.1", stack.ep.api_local_port))
            if i % 100 == 0:
                s.sendto(bytes(frame), ("127.0.0.1", stack.ep.api_local_port))
    finally:
        s.close()
    after = api.wait("SYS_STATUS", 20, lambda m: m.errors_comm > before.errors_comm)
    assert after is not None, "the bad frames were not counted (SYS_STATUS.errors_comm)"
    hb = api.wait_heartbeat(3)
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, "a bad-CRC ARM armed the vehicle"
    assert hb.custom_mode == hb_before.custom_mode
    ack = api.command(31995)  # still serving commands
    assert ack is not None and ack.result == M.MAV_RESULT_UNSUPPORTED


def test_nan_and_absurd_setpoints_are_refused(api):
    hb_before = api.wait_heartbeat(3)
    for _ in range(20):
        api.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0b0000_1111_1111_1000,
                                                   math.nan, math.inf, -1e9, 0, 0, 0, 0, 0, 0, 0, 0)
    text = api.wait("STATUSTEXT", 10, lambda s: "setpoint" in s.text.lower())
    assert text is not None
    ack = api.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)  # OFFBOARD
    assert ack.result != M.MAV_RESULT_ACCEPTED, "OFFBOARD without a valid setpoint stream"
    hb = api.wait_heartbeat(3)
    assert hb.custom_mode == hb_before.custom_mode


def test_nan_command_params_get_an_answer(api):
    api.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_ACTUATOR, 0, math.inf, -math.inf, 0, 0, 0, 0, 0)
    acks = api.acks_for(M.MAV_CMD_DO_SET_ACTUATOR)
    assert len(acks) == 1 and acks[0].result != M.MAV_RESULT_ACCEPTED


def test_process_is_alive_after_everything(stack, api):
    assert stack.procs["autopilot"].poll() is None
    assert stack.procs["sim"].poll() is None
    assert os.path.exists(stack.tmp / "autopilot.log")


def test_mission_count_zero_clears_and_second_partner_is_denied(stack, api):
    assert _upload(api, _items(2)).type == M.MAV_MISSION_ACCEPTED
    api.mav.mission_count_send(1, 1, 0, M.MAV_MISSION_TYPE_MISSION)
    assert api.wait("MISSION_ACK", 5).type == M.MAV_MISSION_ACCEPTED
    api.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
    assert api.wait("MISSION_COUNT", 5).count == 0
    # an upload in progress from us; another ground station (sysid 201) tries to start one
    api.mav.mission_count_send(1, 1, 2, M.MAV_MISSION_TYPE_MISSION)
    assert api.wait("MISSION_REQUEST_INT", 5).seq == 0
    other = M.MAVLink(None, srcSystem=201, srcComponent=190)
    s = raw_udp(stack.ep.api_local_port, M.MAVLink_mission_count_message(1, 1, 3, 0).pack(other))
    try:
        s.settimeout(0.5)
        ack = None
        for _ in range(40):
            try:
                data = s.recv(65535)
            except OSError:
                continue
            for m in other.parse_buffer(data) or []:
                if m.get_type() == "MISSION_ACK":
                    ack = m
            if ack is not None:
                break
        assert ack is not None and ack.type == M.MAV_MISSION_DENIED and ack.target_system == 201
    finally:
        s.close()
    items = _items(2)
    api.mav.send(items[0])  # our upload goes on
    assert api.wait("MISSION_REQUEST_INT", 5, lambda r: r.seq == 1) is not None
    api.mav.send(items[1])
    assert api.wait("MISSION_ACK", 5).type == M.MAV_MISSION_ACCEPTED


def test_arm_then_disarm_on_the_ground(api):
    ack = api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert api.wait_heartbeat(5, lambda h: h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) is not None
    ack = api.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    assert api.wait_heartbeat(5, lambda h: not h.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) is not None

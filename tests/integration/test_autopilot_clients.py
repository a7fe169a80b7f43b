"""What the clients people already have do on connect and with fences, against real processes:
QGroundControl's connect sequence (identity, parameters, mission + fence + rally downloads, message
intervals) within 2 s of wall time; the fence and rally mission protocol with its file beside params.json."""

from __future__ import annotations

import json
import time

import pytest

from uam_sitl.contracts.geo import DEFAULT_HOME, geodetic_from_ned, to_e7

from .autopilot_support import AutopilotStack, M, healthy_client

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]
FENCE, RALLY, MISSION = M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY, M.MAV_MISSION_TYPE_MISSION


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    with AutopilotStack(tmp_path_factory.mktemp("ap_clients")) as st:
        yield st


@pytest.fixture(scope="module")
def api(stack):
    with healthy_client(stack) as c:
        yield c


def _download(c, mtype: int, timeout: float = 1.0) -> list:
    c.mav.mission_request_list_send(1, 1, mtype)
    count = c.wait("MISSION_COUNT", timeout, cond=lambda m: m.mission_type == mtype)
    assert count is not None, f"no MISSION_COUNT for type {mtype}"
    items = []
    for seq in range(count.count):
        c.mav.mission_request_int_send(1, 1, seq, mtype)
        it = c.wait("MISSION_ITEM_INT", timeout, cond=lambda m, s=seq: m.seq == s and m.mission_type == mtype)
        assert it is not None
        items.append(it)
    c.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, mtype)
    return items


def _upload(c, items, mtype: int) -> int:
    c.mav.mission_count_send(1, 1, len(items), mtype)
    while True:
        m = c.recv_until(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), 3.0)
        assert m is not None, "the upload stalled"
        if m.get_type() == "MISSION_ACK":
            assert m.mission_type == mtype
            return m.type
        assert m.mission_type == mtype
        c.mav.send(items[m.seq])


def _fence_square(half_m: float) -> list:
    out = []
    for i, (n, e) in enumerate(((-half_m, -half_m), (-half_m, half_m), (half_m, half_m), (half_m, -half_m))):
        lat, lon, _ = geodetic_from_ned(DEFAULT_HOME, n, e, 0.0)
        out.append(M.MAVLink_mission_item_int_message(1, 1, i, M.MAV_FRAME_GLOBAL_INT,
                                                      M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 0, 1, 4, 0, 0, 0,
                                                      to_e7(lat), to_e7(lon), 0.0, FENCE))
    return out


def test_qgroundcontrol_connect_sequence_finishes_within_two_seconds(stack, api):
    """QGC connecting to a running vehicle (``api`` waited for it to be up and healthy)."""
    with stack.client("gcs") as c:
        t0 = time.monotonic()
        c.heartbeat()
        assert c.wait_heartbeat(2) is not None
        c.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
        version = c.wait("AUTOPILOT_VERSION", 1.0)
        assert version is not None and version.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        c.mav.param_request_list_send(1, 1)
        first = c.wait("PARAM_VALUE", 1.0)
        assert first is not None
        names = {first.param_id}
        deadline = time.monotonic() + 1.5
        while len(names) < first.param_count and time.monotonic() < deadline:
            m = c.wait("PARAM_VALUE", 0.5)
            if m is not None:
                names.add(m.param_id)
        assert len(names) == first.param_count and "GF_ACTION" in names
        for mtype in (MISSION, FENCE, RALLY):
            _download(c, mtype)
        c.mav.command_long_send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                100_000, 0, 0, 0, 0, 0)
        ack = c.wait("COMMAND_ACK", 1.0, cond=lambda m: m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert time.monotonic() - t0 < 2.0, f"connect sequence took {time.monotonic() - t0:.2f} s"


def test_no_fence_bit_without_a_fence_then_fence_upload_download_persist_and_clear(stack, api):
    st = api.wait("SYS_STATUS", 2)
    assert not st.onboard_control_sensors_present & M.MAV_SYS_STATUS_GEOFENCE  # no "fence breach" on connect
    fence = _fence_square(50.0)
    assert _upload(api, fence, FENCE) == M.MAV_MISSION_ACCEPTED
    got = _download(api, FENCE)
    assert [(i.command, i.x, i.y, i.param1) for i in got] == [(i.command, i.x, i.y, i.param1) for i in fence]
    plan = json.loads((stack.state_dir / "geofence.json").read_text())
    assert len(plan["fence"]) == 4 and plan["rally"] == []
    st = api.wait("SYS_STATUS", 2, cond=lambda m: m.onboard_control_sensors_present & M.MAV_SYS_STATUS_GEOFENCE)
    assert st is not None and st.onboard_control_sensors_health & M.MAV_SYS_STATUS_GEOFENCE  # inside it
    bad = _fence_square(50.0)[:3]
    assert _upload(api, bad, FENCE) == M.MAV_MISSION_INVALID_PARAM1
    txt = api.wait("STATUSTEXT", 2, cond=lambda m: m.text.startswith("Geofence rejected"))
    assert txt is not None and "item 0" in txt.text
    lat, lon, _ = geodetic_from_ned(DEFAULT_HOME, 3.0, 0.0, 0.0)
    rally = [M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_RALLY_POINT,
                                                0, 1, 0, 0, 0, 0, to_e7(lat), to_e7(lon), 5.0, RALLY)]
    assert _upload(api, rally, RALLY) == M.MAV_MISSION_ACCEPTED
    assert len(_download(api, RALLY)) == 1
    api.mav.mission_clear_all_send(1, 1, M.MAV_MISSION_TYPE_ALL)
    assert api.wait("MISSION_ACK", 2).type == M.MAV_MISSION_ACCEPTED
    assert _download(api, FENCE) == [] and _download(api, RALLY) == []
    api.mav.mission_request_list_send(1, 1, 7)
    ack = api.wait("MISSION_ACK", 1)
    assert ack is not None and ack.type == M.MAV_MISSION_UNSUPPORTED and ack.mission_type == 7

"""Parameters against an attacker, through real processes on loopback (issue 13, part 6): a params.json
that does not decode, PARAM_SET of the wrong type or of a meaningless gain, a flood of PARAM_SETs
against the heartbeat and the lockstep, a reused state directory, positions below the ground."""

from __future__ import annotations

import json
import math
import struct
import threading
import time

import pytest

from uam_sitl.contracts.geo import DEFAULT_HOME, to_e7
from uam_sitl.contracts.mav import decode_param_value, encode_param_value

from .autopilot_support import HEALTH_BITS, AutopilotStack, M
from .conftest import logged_counters

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

FLOOD = 500
MAX_HEARTBEAT_GAP_S = 1.2


def _statustexts(client) -> list[str]:
    """Every STATUSTEXT the client has seen, chunks (same id) joined."""
    out, chunks = [], {}
    for m in client.seen:
        if m.get_type() != "STATUSTEXT":
            continue
        text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
        if m.id == 0:
            out.append(text)
            continue
        chunks.setdefault(m.id, []).append(text)
        if len(text) < 50:
            out.append("".join(chunks.pop(m.id)))
    return out


def _wait_text(client, needle: str, timeout: float = 10.0) -> str | None:
    """The first STATUSTEXT containing ``needle`` (seen or arriving within ``timeout``), sending the
    ground station's heartbeat meanwhile as a GCS does."""
    end = time.monotonic() + timeout
    while True:
        found = [t for t in _statustexts(client) if needle in t]
        if found:
            return found[0]
        if time.monotonic() >= end:
            return None
        client.heartbeat()
        client.collect(0.2)


def _collect_until_quiet(client, mtype: str, quiet_s: float, timeout_s: float) -> list:
    """Messages of ``mtype`` until none came for ``quiet_s`` (at most ``timeout_s`` in all)."""
    out, end = [], time.monotonic() + timeout_s
    while time.monotonic() < end:
        got = client.collect(quiet_s, mtype)
        if not got:
            break
        out += got
    return out


def _running(stack) -> bool:
    return stack.procs["autopilot"].poll() is None


# --- a params.json that does not decode ---------------------------------------------------------------
@pytest.mark.parametrize("content, why", [(b"[" * 200_000, "larger than"),
                                          (b'{"version": 1, "\xc3\x28": 2}', "not UTF-8")],
                         ids=["deep-brackets", "bad-utf8"])
def test_an_undecodable_params_file_leaves_defaults_and_tells_the_gcs(tmp_path, content, why):
    state = tmp_path / "state"
    state.mkdir()
    (state / "params.json").write_bytes(content)
    with AutopilotStack(tmp_path, sim=False, state_dir=state) as stack, stack.client("api") as api:
        assert api.wait_heartbeat(30) is not None, stack.log_text("autopilot")
        text = _wait_text(api, "unusable")
        assert text is not None and why in text and "defaults used" in text, _statustexts(api)
        assert (state / "params.json.bad").read_bytes() == content
        v = api.read_param("UAM_CTRL")
        assert v is not None and decode_param_value(v.param_value, v.param_type) == 0
        assert _running(stack)
        # restarting works too: the bad file is out of the way
        stack.stop_process("autopilot")
        stack.start_autopilot()
        assert api.wait_heartbeat(30) is not None and _running(stack)
    assert "RecursionError" not in stack.log_text("autopilot") and "Traceback" not in stack.log_text("autopilot")


# --- PARAM_SET of the wrong type, meaningless gains, positions below the ground ----------------------------------
@pytest.fixture(scope="module")
def flying_stack(tmp_path_factory):
    with AutopilotStack(tmp_path_factory.mktemp("sec_params")) as st:
        yield st


@pytest.fixture(scope="module")
def api(flying_stack):
    with flying_stack.client("api") as c:
        assert c.wait_heartbeat(30) is not None, flying_stack.log_text("autopilot")
        assert c.wait_sensors_healthy(HEALTH_BITS, 30) is not None
        yield c


def test_real32_set_of_int32_uam_ctrl_is_refused_with_the_old_value(flying_stack, api):
    tiny = struct.unpack("<f", struct.pack("<i", 1))[0]  # 1e-45, the INT32 1 read byte-wise
    api.drain()
    mark = api.mark()
    api.mav.param_set_send(1, 1, b"UAM_CTRL", tiny, M.MAV_PARAM_TYPE_REAL32)
    v = api.wait_since(mark, "PARAM_VALUE", 3.0, lambda p: p.param_id == "UAM_CTRL")
    assert v is not None and v.param_type == M.MAV_PARAM_TYPE_INT32
    assert decode_param_value(v.param_value, v.param_type) == 0
    again = api.read_param("UAM_CTRL")
    assert decode_param_value(again.param_value, again.param_type) == 0
    assert "PARAM_SET UAM_CTRL refused: param_type 9" in flying_stack.log_text("autopilot")


def test_a_gain_of_zero_is_refused_with_the_reason(api):
    api.drain()
    v = api.set_param("ATT_PID_KP", 0.0, M.MAV_PARAM_TYPE_REAL32)
    assert v is not None and v.param_value == pytest.approx(200.0)
    assert _wait_text(api, "must be > 0", 5.0) is not None
    v = api.set_param("PID_KI", 900.0, M.MAV_PARAM_TYPE_REAL32)  # kd kp = 157.5 < ki: unstable
    assert v is not None and v.param_value == pytest.approx(15.0)
    assert _wait_text(api, "unstable", 5.0) is not None


def test_positions_below_the_ground_are_refused(api):
    api.drain()
    # an offboard position 1 m below the ground: no ACK exists for it, the reason is a STATUSTEXT
    api.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 2552, 0.0, 0.0, 1.0,
                                               0, 0, 0, 0, 0, 0, 0.0, 0.0)
    assert _wait_text(api, "offboard setpoint rejected: below the ground", 5.0) is not None
    # a reposition (MAVSDK's goto) 5 m below home: DENIED with a reason
    api.drain()
    mark = api.mark()
    api.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_DO_REPOSITION, 0, 0, -1,
                             M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, math.nan,
                             to_e7(DEFAULT_HOME.lat_deg), to_e7(DEFAULT_HOME.lon_deg), DEFAULT_HOME.alt_m - 5.0)
    ack = api.wait_since(mark, "COMMAND_ACK", 3.0, lambda a: a.command == M.MAV_CMD_DO_REPOSITION)
    assert ack is not None and ack.result == M.MAV_RESULT_DENIED
    assert _wait_text(api, "reposition denied: below the ground", 5.0) is not None
    # a mission waypoint 2 m below home: MISSION_ACK with an error
    item = M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT,
                                              0, 1, 0.0, 0.5, 0.0, math.nan, to_e7(DEFAULT_HOME.lat_deg),
                                              to_e7(DEFAULT_HOME.lon_deg), -2.0, M.MAV_MISSION_TYPE_MISSION)
    api.mav.mission_count_send(1, 1, 1, M.MAV_MISSION_TYPE_MISSION)
    ack = None
    end = time.monotonic() + 5.0
    while ack is None and time.monotonic() < end:
        m = api.recv_until(lambda x: x.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"), 3.0)
        if m is None or m.get_type() == "MISSION_ACK":
            ack = m
        else:
            api.mav.send(item)
    assert ack is not None and ack.type == M.MAV_MISSION_INVALID_PARAM7
    assert _wait_text(api, "rejected: item 0", 5.0) is not None


# --- a flood of PARAM_SETs ---------------------------------------------------------------------------------
def test_a_param_set_flood_delays_neither_heartbeats_nor_lockstep_replies(tmp_path):
    with AutopilotStack(tmp_path) as stack, stack.client("api") as api, stack.client("gcs") as gcs:
        assert api.wait_heartbeat(30) is not None, stack.log_text("autopilot")
        assert api.wait_sensors_healthy(HEALTH_BITS, 30) is not None
        assert gcs.wait_heartbeat(10) is not None
        beats: list[float] = []
        done = threading.Event()

        def listen():  # the second client: the vehicle's heartbeats as they arrive (wall time)
            while not done.is_set():
                m = gcs.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
                if m is not None and m.get_srcSystem() == 1 and m.get_srcComponent() == 1:
                    beats.append(time.monotonic())

        listener = threading.Thread(target=listen, daemon=True)
        listener.start()
        try:
            time.sleep(2.0)
            for i in range(FLOOD):  # as fast as one socket sends them; every one a change
                name, value = (("MIS_TAKEOFF_ALT", 2.0 + (i % 40) * 0.05) if i % 2
                               else ("PID_KP", 30.0 + (i % 40) * 0.25))
                api.mav.param_set_send(1, 1, name.encode(), encode_param_value(value, M.MAV_PARAM_TYPE_REAL32),
                                       M.MAV_PARAM_TYPE_REAL32)
            answers = _collect_until_quiet(api, "PARAM_VALUE", quiet_s=2.0, timeout_s=20.0)
            time.sleep(3.0)
        finally:
            done.set()
            listener.join(2.0)
        # the kernel drops what does not fit the autopilot's socket buffer: most get through
        assert len(answers) >= FLOOD // 2, f"{len(answers)} PARAM_VALUE answers to {FLOOD} sets"
        gaps = [b - a for a, b in zip(beats, beats[1:])]
        assert len(beats) >= 5 and max(gaps) <= MAX_HEARTBEAT_GAP_S, f"heartbeat gaps {sorted(gaps)[-3:]}"
        codes = stack.close()
    assert codes.get("autopilot") == 0
    sim, ap = logged_counters(tmp_path / "sim.log"), logged_counters(tmp_path / "autopilot.log")
    assert sim.get("late_replies", 0) == 0, sim  # an undisturbed run has none either
    assert ap.get("params.param_sets", 0) == ap.get("param_store.set_accepted", 0) >= len(answers), ap
    # coalesced: a handful of writes for hundreds of changes, the last one written at exit
    assert 1 <= ap.get("param_store.saves", 0) <= 40, ap
    stored = json.loads((tmp_path / "state" / "params.json").read_text())["values"]
    last_kp = [a.param_value for a in answers if a.param_id == "PID_KP"][-1]
    assert stored["PID_KP"] == pytest.approx(last_kp)


# --- a reused state directory ------------------------------------------------------------------------------
def test_a_reused_state_dir_says_which_parameters_it_carries_over(tmp_path):
    with AutopilotStack(tmp_path, sim=False) as stack, stack.client("api") as api:
        assert api.wait_heartbeat(30) is not None, stack.log_text("autopilot")
        v = api.set_param("PID_KP", 20.0, M.MAV_PARAM_TYPE_REAL32)
        assert v is not None and v.param_value == pytest.approx(20.0)
        assert _wait_text(api, "carried over", 1.0) is None  # a fresh directory carries nothing
        stack.stop_process("autopilot")  # SIGTERM: the pending write is flushed
        assert json.loads((stack.state_dir / "params.json").read_text())["values"] == {"PID_KP": 20.0}
        stack.start_autopilot()
        api.drain()
        assert api.wait_heartbeat(30) is not None
        text = _wait_text(api, "carried over", 10.0)
        assert text is not None and "PID_KP=20" in text, _statustexts(api)
        assert "parameters carried over" in stack.log_text("autopilot")
        assert "PID_KP=20" in stack.log_text("autopilot")

"""Parameters against a hostile file or client (issue 13, part 6): params.json that does not decode,
PARAM_SET of the wrong type, physically meaningless values, coalesced background writes, values
carried over from an earlier run, positions below the ground."""

from __future__ import annotations

import json
import math
import struct
import threading
import time
from types import SimpleNamespace

import pytest

from autopilot.mission import MissionItem, MissionStore, validate_item
from autopilot.param_protocol import ParamProtocol, load_notices
from autopilot.params import MAX_FILE_BYTES, ParamStore, float32
from autopilot.setpoints import MASK_POSITION, SetpointError, decode_offboard
from uam_sitl.contracts.geo import DEFAULT_HOME
from uam_sitl.contracts.mav import mavlink as M
from uam_sitl.control import registry
from uam_sitl.control.config import ControlConfig


# --- params.json that does not decode -------------------------------------------------------------------
@pytest.mark.parametrize("content, why", [
    (b"[" * 200_000, "larger than"),  # refused by size before any parsing
    (b"[" * 60_000, "nested too deeply"),  # under the size limit: the parser's recursion is caught
    (b'{"version": 1, "values": {"UAM_CTRL": 2, "X": "\xff\xfe"}}', "not UTF-8"),
    (b"{not json", "not JSON"),
    (b'[1, 2]', "not a uam-sitl parameter file"),
    (b'{"version": 1, "values": {"UAM_CTRL": "2"}}', "not a number"),
    (b'{"version": 1, "values": {"UAM_CTRL": [2]}}', "not a number"),
    (b'{"version": 1, "values": {"UAM_CTRL": true}}', "not a number"),
])
def test_a_file_that_does_not_decode_is_moved_aside_and_defaults_used(tmp_path, caplog, content, why):
    assert len(b"[" * 60_000) <= MAX_FILE_BYTES
    path = tmp_path / "params.json"
    path.write_bytes(content)
    s = ParamStore(path=path)
    assert not s.load()
    assert why in s.load_error and "params.json.bad" in s.load_error
    assert (tmp_path / "params.json.bad").read_bytes() == content and not path.exists()
    assert s.values() == ParamStore().values()
    assert s.carried_over == {}
    errors = [r for r in caplog.records if r.levelname == "ERROR"]
    assert len(errors) == 1 and "\n" not in errors[0].getMessage()  # one clear line
    notices = load_notices(s)
    assert [sev for sev, _ in notices] == [M.MAV_SEVERITY_ERROR] and why in notices[0][1]


def test_an_earlier_file_kept_aside_is_not_overwritten(tmp_path):
    path = tmp_path / "params.json"
    for i, content in enumerate((b"first", b"second", b"third")):
        path.write_bytes(content)
        ParamStore(path=path).load()
    assert (tmp_path / "params.json.bad").read_bytes() == b"first"
    assert (tmp_path / "params.json.bad-1").read_bytes() == b"second"
    assert (tmp_path / "params.json.bad-2").read_bytes() == b"third"


def test_a_huge_file_is_not_read_whole(tmp_path):
    path = tmp_path / "params.json"
    with open(path, "wb") as fh:  # sparse: 1 GiB on disk costs nothing
        fh.truncate(1 << 30)
    s = ParamStore(path=path)
    t0 = time.monotonic()
    assert not s.load()
    assert time.monotonic() - t0 < 1.0 and "larger than" in s.load_error


def test_skipped_entries_are_told_and_carried_values_listed(tmp_path):
    path = tmp_path / "params.json"
    path.write_text(json.dumps({"version": 1, "values": {"PID_KP": 20.0, "NOPE": 1, "ISMC_K1": 0.0}}))
    s = ParamStore(path=path)
    assert s.load()
    assert s.carried_over == {"PID_KP": 20.0}
    assert s.get("ISMC_K1") == float32(5.0)  # a gain of 0 in the file is refused like a PARAM_SET of it
    notices = dict((sev, text) for sev, text in load_notices(s))
    assert "2 stored value(s) skipped" in notices[M.MAV_SEVERITY_WARNING]
    assert "PID_KP=20" in notices[M.MAV_SEVERITY_NOTICE] and str(path) in notices[M.MAV_SEVERITY_NOTICE]
    assert load_notices(ParamStore()) == []


# --- PARAM_SET of the wrong type --------------------------------------------------------------------------
def _proto():
    sent, texts = [], []
    proto = ParamProtocol(ParamStore(), lambda reply, msg: sent.append(msg), lambda sev, t: texts.append(t))
    return proto, sent, texts


def _reply():
    return SimpleNamespace(addr=("127.0.0.1", 1), link=SimpleNamespace(name="api"))


def test_real32_set_of_an_int32_parameter_is_refused_with_the_value_in_force():
    proto, sent, _ = _proto()
    tiny = struct.unpack("<f", struct.pack("<i", 1))[0]  # 1e-45: the INT32 1 byte-wise
    assert tiny == pytest.approx(1.4e-45)
    proto.handle(M.MAVLink_param_set_message(1, 1, b"UAM_CTRL", tiny, M.MAV_PARAM_TYPE_REAL32), _reply())
    assert proto.store.get("UAM_CTRL") == 0
    assert len(sent) == 1 and sent[0].param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", sent[0].param_value))[0] == 0  # the old value
    assert proto.counters["param_type_mismatch"] == 1
    # the same value with the right type is the controller change
    proto.handle(M.MAVLink_param_set_message(1, 1, b"UAM_CTRL", tiny, M.MAV_PARAM_TYPE_INT32), _reply())
    assert proto.store.get("UAM_CTRL") == 1


@pytest.mark.parametrize("ptype", [M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_UINT8, M.MAV_PARAM_TYPE_REAL64])
def test_other_types_for_a_real32_parameter_are_refused(ptype):
    proto, sent, _ = _proto()
    proto.handle(M.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 4.0, ptype), _reply())
    assert proto.store.get("MIS_TAKEOFF_ALT") == float32(2.5)
    assert len(sent) == 1 and sent[0].param_value == pytest.approx(2.5)
    assert proto.counters["param_type_mismatch"] == 1


# --- physically meaningless values ------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["ISMC_K1", "PID_KP", "PID_KD", "ATT_ISMC_K1", "ATT_PID_KP", "ATT_PID_KD"])
def test_a_gain_the_law_needs_positive_is_refused_at_zero(name):
    proto, sent, texts = _proto()
    old = proto.store.get(name)
    proto.handle(M.MAVLink_param_set_message(1, 1, name.encode(), 0.0, M.MAV_PARAM_TYPE_REAL32), _reply())
    assert proto.store.get(name) == old
    assert len(sent) == 1 and sent[0].param_value == pytest.approx(old)
    assert texts and "must be > 0" in texts[0]
    with pytest.raises(ValueError, match="must be > 0"):
        registry.config_with_params(ControlConfig(), {name: 0.0})


@pytest.mark.parametrize("name, value, why", [
    ("PID_KI", 500.0, "PID loop is unstable"),  # kd kp = 157.5 < ki
    ("ATT_PID_KI", 7000.0, None),  # outside [0, 5000]
    ("ARM_Q1_MIN", 2.0, "below ARM_Q1_MAX"),  # inverted limits
])
def test_related_parameters_must_stay_consistent(name, value, why):
    s = ParamStore()
    ok, _now, reason = s.set(name, value)
    assert not ok and (why is None or why in reason)


def test_both_reaching_gains_zero_is_refused_one_is_not():
    s = ParamStore()
    assert s.set("ISMC_Q", 0.0)[0]  # W alone drives s to 0
    ok, _now, reason = s.set("ISMC_W", 0.0)
    assert not ok and "nothing drives the sliding variable" in reason
    assert s.set("ISMC_Q", 1.0)[0] and s.set("ISMC_W", 0.0)[0]  # Q alone does too
    with pytest.raises(ValueError, match="nothing drives"):
        registry.config_with_params(ControlConfig(), {"ISMC_W": 0.0, "ISMC_Q": 0.0})
    assert s.set("PID_KI", 100.0)[0]  # 35 * 4.5 > 100: a stable PID


def test_nan_and_inf_are_refused():
    proto, sent, texts = _proto()
    for bad in (math.nan, math.inf, -math.inf):
        proto.handle(M.MAVLink_param_set_message(1, 1, b"PID_KP", bad, M.MAV_PARAM_TYPE_REAL32), _reply())
    assert proto.store.get("PID_KP") == float32(35.0) and len(sent) == 3 and len(texts) == 3


# --- persistence off the caller's thread -----------------------------------------------------------------
def test_background_writes_are_coalesced_and_flushed_on_close(tmp_path):
    path = tmp_path / "params.json"
    s = ParamStore(path=path)
    s.start_writer(interval_s=0.5)
    try:
        t0 = time.perf_counter()
        for i in range(500):
            assert s.set("MIS_TAKEOFF_ALT", 3.0 + (i % 50) * 0.1)[0]
        spent = time.perf_counter() - t0
        assert spent < 0.5, f"500 sets took {spent:.2f} s in the caller"
        time.sleep(0.2)
        assert s.counters["saves"] <= 2  # the first at once, the rest after 0.5 s at the earliest
    finally:
        s.close()
    assert json.loads(path.read_text())["values"]["MIS_TAKEOFF_ALT"] == pytest.approx(3.0 + 49 * 0.1, abs=1e-5)
    assert s.counters["saves"] <= 3 and s.counters["save_errors"] == 0
    assert not any(t.name == "param-writer" for t in threading.enumerate())
    assert s.set("MIS_TAKEOFF_ALT", 2.0)[0]  # after close: written at once again
    assert json.loads(path.read_text())["values"]["MIS_TAKEOFF_ALT"] == 2.0


def test_background_writes_respect_the_interval(tmp_path):
    path = tmp_path / "params.json"
    s = ParamStore(path=path)
    s.start_writer(interval_s=0.3)
    try:
        end = time.monotonic() + 1.0
        i = 0
        while time.monotonic() < end:
            s.set("RTL_RETURN_ALT", 3.0 + (i % 7))
            i += 1
            time.sleep(0.002)
        assert 2 <= s.counters["saves"] <= 5  # ~1.0 s / 0.3 s (+ the first), whatever the number of sets
    finally:
        s.close()


# --- positions below the ground ----------------------------------------------------------------------------
LIM = dict(max_distance_m=100.0, max_altitude_m=50.0, max_speed_mps=10.0, ground_down_m=0.0)


def test_an_offboard_position_below_the_ground_is_refused():
    nan3 = (math.nan,) * 3
    with pytest.raises(SetpointError, match="below the ground"):
        decode_offboard(1, MASK_POSITION, (0.0, 0.0, 0.5), nan3, nan3, 0.0, 0.0, (0, 0, -2.0), 0.0, **LIM)
    with pytest.raises(SetpointError, match="below the ground"):  # an offset from a vehicle at 2 m
        decode_offboard(7, MASK_POSITION, (0.0, 0.0, 2.5), nan3, nan3, 0.0, 0.0, (0, 0, -2.0), 0.0, **LIM)
    with pytest.raises(SetpointError, match="below the ground"):  # the ground of a raised site
        decode_offboard(1, MASK_POSITION, (0.0, 0.0, -0.5), nan3, nan3, 0.0, 0.0, (0, 0, -2.0), 0.0,
                        **{**LIM, "ground_down_m": -1.0})
    ok = decode_offboard(1, MASK_POSITION, (0.0, 0.0, 0.0), nan3, nan3, 0.0, 0.0, (0, 0, -2.0), 0.0, **LIM)
    assert ok.pos == (0.0, 0.0, 0.0)  # on the ground is fine


def _item(command, z, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
    return MissionItem(seq=0, frame=frame, command=command, current=0, autocontinue=1, param1=0.0,
                       param2=math.nan, param3=0.0, param4=math.nan, x=int(DEFAULT_HOME.lat_deg * 1e7),
                       y=int(DEFAULT_HOME.lon_deg * 1e7), z=z)


def test_a_mission_item_below_the_ground_is_refused():
    lim = dict(max_distance_m=1000.0, max_altitude_m=120.0)
    assert validate_item(_item(M.MAV_CMD_NAV_WAYPOINT, -0.5), DEFAULT_HOME, **lim) == M.MAV_MISSION_INVALID_PARAM7
    assert validate_item(_item(M.MAV_CMD_NAV_WAYPOINT, 0.0), DEFAULT_HOME, **lim) == M.MAV_MISSION_ACCEPTED
    amsl = _item(M.MAV_CMD_NAV_WAYPOINT, DEFAULT_HOME.alt_m - 3.0, frame=M.MAV_FRAME_GLOBAL_INT)
    assert validate_item(amsl, DEFAULT_HOME, **lim) == M.MAV_MISSION_INVALID_PARAM7
    assert validate_item(_item(M.MAV_CMD_NAV_LAND, -0.5), DEFAULT_HOME, **lim) == M.MAV_MISSION_ACCEPTED
    store = MissionStore(DEFAULT_HOME, ground_down_m=-2.0)  # the ground 2 m above home's NED origin
    assert store.validate([_item(M.MAV_CMD_NAV_WAYPOINT, 1.5)]) == (M.MAV_MISSION_INVALID_PARAM7, 0)
    assert store.validate([_item(M.MAV_CMD_NAV_WAYPOINT, 2.5)]) == (M.MAV_MISSION_ACCEPTED, None)


# --- a reused run folder ---------------------------------------------------------------------------------
def test_the_launcher_says_what_a_reused_run_folder_carries_over(tmp_path, caplog):
    from uam_sitl.orchestration.launcher import Stack, StackOptions

    stack = Stack(StackOptions(run_dir=str(tmp_path)))
    state = tmp_path / "state-1"
    state.mkdir()
    stack._report_reused_state(0)  # nothing there yet: nothing said
    assert "carries over" not in caplog.text
    (state / "params.json").write_text(json.dumps({"version": 1, "values": {"PID_KP": 20.0, "UAM_CTRL": 2}}))
    stack._report_reused_state(0)
    assert "carries over PID_KP=20" in caplog.text and "UAM_CTRL" not in caplog.text
    (state / "params.json").write_bytes(b"[" * 200_000)
    stack._report_reused_state(0)
    assert "larger than" in caplog.text and (state / "params.json").exists()  # the autopilot moves it, not this


def test_a_fifo_in_place_of_the_file_does_not_block_the_start(tmp_path):
    import os

    path = tmp_path / "params.json"
    os.mkfifo(path)
    s = ParamStore(path=path)
    assert not s.load()  # returns at once: nothing opened the FIFO for writing
    assert "not a regular file" in s.load_error and (tmp_path / "params.json.bad").exists()


def test_a_failed_background_write_is_retried(tmp_path, monkeypatch):
    path = tmp_path / "params.json"
    s = ParamStore(path=path)
    real_save, calls = s.save, []

    def flaky_save():
        calls.append(time.monotonic())
        if len(calls) == 1:
            s.counters["save_errors"] += 1
            return False  # a full disk, once
        return real_save()

    monkeypatch.setattr(s, "save", flaky_save)
    s.start_writer(interval_s=0.1)
    try:
        assert s.set("RTL_RETURN_ALT", 5.0)[0]
        end = time.monotonic() + 3.0
        while len(calls) < 2 and time.monotonic() < end:
            time.sleep(0.02)
    finally:
        s.close()
    assert len(calls) == 2 and calls[1] - calls[0] >= 0.09
    assert json.loads(path.read_text())["values"] == {"RTL_RETURN_ALT": 5.0}

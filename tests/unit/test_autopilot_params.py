"""ParamStore: definitions, refused sets, persistence (atomic, corrupt file kept aside), in-flight effect."""

import json
import math

import pytest

from uam_sitl.control import registry
from autopilot.params import (PARAM_INT32, PARAM_REAL32, ParamStore, default_definitions, default_state_dir,
                              float32)

from .autopilot_sim import Sim


def test_definitions_hold_the_control_table_and_the_autopilot_parameters():
    s = ParamStore(default_definitions(sysid=3))
    names = s.names()
    PARAMETERS = registry.parameters()
    assert [p.name for p in PARAMETERS] == names[:len(PARAMETERS)]
    for name in ("MIS_TAKEOFF_ALT", "COM_OF_LOSS_T", "COM_DL_LOSS_T", "NAV_DLL_ACT", "ARM_Q1_MIN", "ARM_Q1_MAX",
                 "ARM_Q2_MIN", "ARM_Q2_MAX", "COM_DISARM_LAND", "RTL_RETURN_ALT", "MAV_SYS_ID", "UAM_CTRL"):
        assert name in s
    assert s.count == len(names) == len(set(names))
    assert all(len(n) <= 16 for n in names)
    assert s.get("MAV_SYS_ID") == 3 and s.param_type("MAV_SYS_ID") == PARAM_INT32
    assert s.param_type("ISMC_K1") == PARAM_REAL32 and s.get("ISMC_K1") == float32(5.0)
    assert s.param_type("UAM_CTRL") == PARAM_INT32 and s.get("UAM_CTRL") == 0
    assert s.name_at(s.index("NAV_DLL_ACT")) == "NAV_DLL_ACT"
    with pytest.raises(IndexError):
        s.name_at(s.count)


@pytest.mark.parametrize("name, value, why", [
    ("NO_SUCH_PARAM", 1.0, "unknown"),
    ("MAV_SYS_ID", 7, "read-only"),
    ("UAM_CTRL", 1.5, "integer"),
    ("UAM_CTRL", 4, "outside"),
    ("ISMC_K1", math.nan, "finite"),
    ("ISMC_K1", math.inf, "finite"),
    ("ISMC_K1", -1.0, "outside"),
    ("MIS_TAKEOFF_ALT", "high", "not a number"),
    ("ARM_Q1_MIN", 2.0, "below ARM_Q1_MAX"),
    ("ARM_Q2_MAX", -2.0, "above ARM_Q2_MIN"),
])
def test_set_refuses_and_reports_the_value_in_force(name, value, why):
    s = ParamStore()
    before = s.values()
    ok, now, reason = s.set(name, value)
    assert not ok and why in reason
    assert now == (before.get(name))
    assert s.values() == before
    assert s.counters["set_refused"] == 1


def test_accepted_set_persists_atomically_and_loads_back(tmp_path):
    path = tmp_path / "instance-0" / "params.json"
    s = ParamStore(path=path)
    assert s.set("MIS_TAKEOFF_ALT", 4.0) == (True, 4.0, None)
    assert s.set("UAM_CTRL", 2) == (True, 2, None)
    data = json.loads(path.read_text())
    assert data["values"] == {"MIS_TAKEOFF_ALT": 4.0, "UAM_CTRL": 2}
    assert [p.name for p in path.parent.iterdir()] == ["params.json"]  # no temporary left behind
    again = ParamStore(path=path)
    assert again.get("MIS_TAKEOFF_ALT") == float32(2.5)  # constructor does no I/O
    assert again.load()
    assert again.get("MIS_TAKEOFF_ALT") == 4.0 and again.get("UAM_CTRL") == 2
    # a refused set writes nothing
    before = path.read_text()
    again.set("UAM_CTRL", 9)
    assert path.read_text() == before


def test_corrupt_file_is_kept_aside_and_defaults_used(tmp_path, caplog):
    path = tmp_path / "params.json"
    path.write_text("{not json")
    s = ParamStore(path=path)
    assert not s.load()
    assert s.get("MIS_TAKEOFF_ALT") == float32(2.5)
    assert (tmp_path / "params.json.bad").read_text() == "{not json"
    assert not path.exists()
    assert s.counters["load_errors"] == 1
    assert "unusable" in caplog.text


def test_bad_entries_in_a_valid_file_are_skipped_one_by_one(tmp_path):
    path = tmp_path / "params.json"
    path.write_text(json.dumps({"version": 1, "values": {"UAM_CTRL": 1, "NOPE": 3, "ISMC_K1": -5}}))
    s = ParamStore(path=path)
    assert s.load()
    assert s.get("UAM_CTRL") == 1 and s.get("ISMC_K1") == float32(5.0)
    assert s.counters["load_errors"] == 2


def test_state_dir_default_follows_xdg(tmp_path):
    assert default_state_dir(2, {"XDG_STATE_HOME": str(tmp_path)}) == tmp_path / "uam-sitl" / "instance-2"
    assert str(default_state_dir(0, {})).endswith(".local/state/uam-sitl/instance-0")
    s = ParamStore.for_instance(4, tmp_path)
    assert s.path == tmp_path / "params.json" and s.get("MAV_SYS_ID") == 5


def test_gain_and_controller_changes_reach_the_flight_controller_in_flight():
    sim = Sim()
    v = sim.vehicle
    assert v.control_config.controller == "ismc"
    assert v.params.set("ISMC_K1", 7.0)[0]
    assert v.control_config.ismc.k1 == 7.0
    assert v.params.set("UAM_CTRL", 2)[0]
    assert v.control_config.controller == "pid"
    assert v.control.controller.config.controller == "pid"  # the live controller got update_config
    assert v.params.set("UAM_SHAPE_T", 0.0)[0]
    assert v.path.path.vehicle.duration_s == 0.0


def test_stored_control_parameters_override_the_control_config_at_start(tmp_path):
    path = tmp_path / "params.json"
    first = ParamStore(path=path)
    first.set("PID_KP", 20.0)
    store = ParamStore(path=path)
    store.load()
    sim = Sim(params=store)
    assert sim.vehicle.control_config.pid.kp == 20.0
    assert sim.vehicle.control_config.ismc.k1 == 5.0  # defaults untouched by float32 rounding


def test_stored_joint_ranges_load_whatever_their_order(tmp_path):
    path = tmp_path / "params.json"
    path.write_text(json.dumps({"version": 1, "values": {"ARM_Q1_MIN": 2.0, "ARM_Q1_MAX": 3.0}}))
    s = ParamStore(path=path)
    assert s.load()
    assert (s.get("ARM_Q1_MIN"), s.get("ARM_Q1_MAX")) == (float32(2.0), float32(3.0))
    assert s.counters["load_errors"] == 0

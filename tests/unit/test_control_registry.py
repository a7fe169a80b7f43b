"""The controller registry: built-ins and their indices, plug-ins (given directly and through entry
points), broken plug-ins skipped in one line, the MAVLink table built from it, a plug-in's law in the
cascade and the joint controller and its gains changed in flight. The example plug-in is imported from
its source file (its installed form is tested in tests/integration/test_controller_plugin.py)."""

from __future__ import annotations

import dataclasses
import importlib.metadata
import importlib.util
import logging
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from uam_sitl.control import registry
from uam_sitl.control.config import ControlConfig
from uam_sitl.control.protocol import ControlLaw, ControllerPlugin, Param
from uam_sitl.control.registry import Registry

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "uam-controller-example" / "uam_controller_example" / "__init__.py"


@pytest.fixture(scope="module")
def example():
    """The example plug-in's module, loaded from its file (not installed, not on sys.path)."""
    spec = importlib.util.spec_from_file_location("uam_controller_example_under_test", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture
def with_example(example, monkeypatch):
    """The process's registry replaced, for this test, by the built-ins + the example plug-in."""
    reg = Registry([(example.CONTROLLER, "example (test)")])
    monkeypatch.setattr(registry, "_default", reg)
    return reg


def test_builtins_keep_their_indices_and_parameters():
    reg = Registry()
    assert reg.names() == ("ismc", "smc", "pid", "pid-matched")
    assert [reg.index(n) for n in reg.names()] == [0, 1, 2, 3]
    ctrl = reg.param_spec("UAM_CTRL")
    assert (ctrl.min, ctrl.max, ctrl.description) == (0, 3, "Controller: 0 ISMC, 1 SMC, 2 PID, 3 PID-MATCHED")
    assert {s.name for s in reg.entry("pid").params} == {"PID_KP", "PID_KI", "PID_KD", "ATT_PID_KP", "ATT_PID_KI",
                                                          "ATT_PID_KD"}
    assert "ISMC_K2" in {s.name for s in reg.entry("ismc").params} - {s.name for s in reg.entry("smc").params}
    assert reg.entry("pid-matched").params == reg.entry("ismc").params  # derived from ISMC_*, none of its own
    for e in reg.entries:
        assert e.builtin and all(s in reg.parameters() for s in e.params)
    with pytest.raises(ValueError, match="unknown controller"):
        reg.index("lqr")


def test_builtin_laws_from_the_registry_are_the_laws_of_laws_py():
    from uam_sitl.control.laws import IsmcLaw, PidLaw, SmcLaw

    cfg = ControlConfig()
    assert isinstance(registry.make_law(cfg, "position", 3), IsmcLaw)
    att = registry.make_law(dataclasses.replace(cfg, controller="pid"), "attitude", 3)
    assert type(att) is PidLaw and att.gains == cfg.att_pid
    smc = registry.make_law(dataclasses.replace(cfg, controller="smc"), "joint", 2, 2.0)
    assert type(smc) is SmcLaw and smc.integral_limit == 2.0
    for law in (att, smc):
        assert isinstance(law, ControlLaw)
    with pytest.raises(ValueError, match="axes"):
        registry.make_law(cfg, "wrist", 2)


def test_a_plugin_gets_the_next_index_its_parameters_and_builds_its_laws(example, with_example):
    reg = with_example
    assert reg.names() == ("ismc", "smc", "pid", "pid-matched", "stsmc") and reg.index("stsmc") == 4
    assert reg.param_spec("UAM_CTRL").max == 4 and reg.param_spec("UAM_CTRL").description.endswith("4 STSMC")
    names = [s.name for s in reg.parameters()]
    assert names[-len(example.PARAMS):] == [p.name for p in example.PARAMS]
    k1 = reg.param_spec("STW_K1")
    assert (k1.path, k1.type, k1.default, k1.min, k1.max, k1.unit) == (None, float, 5.0, 0.0, 100.0, "1/s")
    cfg = reg.config_with_params(ControlConfig(), {"UAM_CTRL": 4, "STW_K1": 6.5})
    assert cfg.controller == "stsmc" and cfg.law_params == (("STW_K1", 6.5),)
    assert reg.param_values(cfg)["STW_K1"] == 6.5 and reg.param_values(cfg)["STW_W"] == 20.0
    assert reg.param_values(cfg)["UAM_CTRL"] == 4
    with pytest.raises(ValueError, match="outside"):
        reg.config_with_params(cfg, {"STW_K1": 1000.0})
    pos = reg.make_law(cfg, "position", 3, 2.0)
    att = reg.make_law(cfg, "attitude", 3, 1.0)
    joint = reg.make_law(cfg, "joint", 2, 2.0)
    assert (pos.k1, att.k1, joint.k1, att.prefix) == (6.5, 8.0, 6.5, "STW_ATT_")
    assert isinstance(pos, ControlLaw) and pos.integral_limit == 2.0
    v = pos.accel(np.array([0.1, 0.0, -0.1]), np.zeros(3), np.zeros(3), 0.01)
    assert v.shape == (3,) and v[0] > 0 > v[2] and v[1] == 0.0
    reg.retune(pos, reg.config_with_params(cfg, {"STW_K1": 3.0}), "position")
    assert pos.k1 == 3.0 and pos.integral[0] != 0.0  # retuned, integral kept


def test_plugin_law_params_out_of_range_or_unknown_are_refused(example):
    reg = Registry([(example.CONTROLLER, "example")])
    bad = ControlConfig(controller="ismc", law_params={"STW_K1": 500.0})
    with pytest.raises(ValueError, match="outside"):
        reg.law_param_values(bad, "stsmc")
    with pytest.raises(ValueError, match="no plug-in"):
        reg.law_param_values(ControlConfig(law_params=[("ISMC_K1", 1.0)]), "stsmc")
    with pytest.raises(ValueError, match="finite"):
        ControlConfig(law_params={"STW_K1": math.nan})


def _plugin(name="good", params=(Param("GOOD_K", 1.0, 0.0, 2.0),), law=None):
    def factory(*args):
        return law if law is not None else _Linear(args[-3] if len(args) == 4 else args[0])
    return ControllerPlugin(name, params, flight_law=factory, joint_law=factory)


class _Linear:
    def __init__(self, n):
        self.n, self.integral_limit, self.last_clipped = n, 1.0, np.zeros(n, dtype=bool)

    def reset(self):
        pass

    def accel(self, e, de, dd_ref, dt, limit=None, freeze=None):
        return np.asarray(dd_ref) + 4.0 * np.asarray(e) + 2.0 * np.asarray(de)

    def set_params(self, params):
        pass


class _NoAccel:
    integral_limit = 1.0
    last_clipped = np.zeros(3, dtype=bool)

    def reset(self):
        pass

    def set_params(self, params):
        pass


def test_bad_plugins_are_skipped_each_with_one_line_and_the_good_ones_stay():
    plugins = [(_plugin("good"), "good-src"), (_plugin("pid"), "clash-src"),
               (_plugin("other", (Param("ISMC_K1", 1.0, 0.0, 2.0),)), "param-src"),
               (_plugin("noaccel", (), law=_NoAccel()), "noaccel-src"), ("not a plug-in", "str-src")]
    reg = Registry(plugins)
    assert reg.names() == ("ismc", "smc", "pid", "pid-matched", "good")
    assert len(reg.problems) == 4 and all("\n" not in p for p in reg.problems)
    text = " | ".join(reg.problems)
    for expect in ("already taken", "ISMC_K1", "missing accel", "not a ControllerPlugin"):
        assert expect in text
    with pytest.raises(ValueError):
        Param("lower", 1.0, 0.0, 2.0)
    with pytest.raises(ValueError):
        Param("TOO_LONG_A_NAME_X", 1.0, 0.0, 2.0)
    with pytest.raises(ValueError, match="outside"):
        Param("K", 3.0, 0.0, 2.0)


def test_entry_points_load_plugins_and_report_broken_ones_in_one_line(tmp_path, monkeypatch, caplog, example):
    (tmp_path / "plug_ok.py").write_text(EXAMPLE.read_text())
    (tmp_path / "plug_broken.py").write_text("import no_such_module_anywhere\n")
    (tmp_path / "plug_factory.py").write_text(
        "import numpy as np\n"
        "from uam_sitl.control.protocol import ControllerPlugin, Param\n"
        "class Pd:\n"
        "    def __init__(self, n, params, integral_limit):\n"
        "        self.integral_limit, self.last_clipped = integral_limit, np.zeros(n, dtype=bool)\n"
        "        self.set_params(params)\n"
        "    def set_params(self, params):\n"
        "        self.kp, self.kd = params['PD_KP'], params['PD_KD']\n"
        "    def reset(self):\n"
        "        pass\n"
        "    def accel(self, e, de, dd_ref, dt, limit=None, freeze=None):\n"
        "        return np.asarray(dd_ref) + self.kp * np.asarray(e) + self.kd * np.asarray(de)\n"
        "def make():\n"
        "    return ControllerPlugin('apd', (Param('PD_KP', 25.0, 0.0, 100.0), Param('PD_KD', 10.0, 0.0, 50.0)),\n"
        "                            lambda axes, n, p, il: Pd(n, p, il), lambda n, p, il: Pd(n, p, il))\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    group = registry.ENTRY_POINT_GROUP
    eps = importlib.metadata.EntryPoints([
        importlib.metadata.EntryPoint("stsmc", "plug_ok:CONTROLLER", group),
        importlib.metadata.EntryPoint("broken", "plug_broken:CONTROLLER", group),
        importlib.metadata.EntryPoint("missing", "plug_ok:NO_SUCH_NAME", group),
        importlib.metadata.EntryPoint("apd", "plug_factory:make", group),
    ])
    monkeypatch.setattr(importlib.metadata, "entry_points",
                        lambda group=None: eps.select(group=group) if group else eps)
    monkeypatch.setattr(registry, "_default", None)
    with caplog.at_level(logging.WARNING, logger="uam_sitl.control.registry"):
        reg = registry.default_registry()
    assert reg.names() == ("ismc", "smc", "pid", "pid-matched", "apd", "stsmc")  # plug-ins sorted by name: 4, 5
    assert reg.param_spec("PD_KP").default == 25.0 and reg.param_spec("UAM_CTRL").max == 5
    skipped = [r.getMessage() for r in caplog.records]
    assert len(skipped) == 2 and all(m.startswith("controller plug-in skipped: ") for m in skipped)
    assert any("ModuleNotFoundError" in m and "broken" in m for m in skipped)
    assert any("AttributeError" in m and "missing" in m for m in skipped)
    assert registry.default_registry() is reg  # looked up once
    for mod in ("plug_ok", "plug_broken", "plug_factory"):
        sys.modules.pop(mod, None)


def test_the_autopilot_parameter_table_holds_the_plugin_and_a_set_retunes_the_flying_law(with_example):
    from autopilot.params import PARAM_REAL32, ParamStore, float32

    from .autopilot_sim import Sim

    store = ParamStore()
    assert store.param_type("STW_K1") == PARAM_REAL32 and store.get("STW_ATT_W") == float32(25.0)
    assert store.definition("UAM_CTRL").max == 4
    assert not store.set("STW_K1", 101.0)[0]
    sim = Sim(params=store)
    v = sim.vehicle
    assert v.params.set("UAM_CTRL", 4)[0]
    assert v.control_config.controller == "stsmc" and type(v.control.controller.pos_law).__name__ == "SuperTwistingLaw"
    assert v.params.set("STW_K1", 7.0)[0] and v.params.set("STW_ATT_ALPHA", 3.0)[0]
    assert v.control.controller.pos_law.k1 == 7.0 and v.control.controller.att_law.alpha == 3.0
    assert v.control.controller.pos_law.alpha == 1.0  # the attitude's parameter leaves the position law alone


def test_the_plugin_holds_a_hover_in_the_cascade_with_the_real_arm(with_example):
    from autopilot.params import ParamStore

    from .autopilot_sim import Sim

    control = ControlConfig(controller="stsmc")
    store = ParamStore()
    store.set("UAM_CTRL", 3)
    sim = Sim(params=store, control=control, joints="real")
    sim.run(0.1)
    assert type(sim.joint.jc.law).__name__ == "SuperTwistingLaw"
    assert sim.command(400, 1.0).result == 0  # MAV_CMD_COMPONENT_ARM_DISARM
    assert sim.command(22, *([math.nan] * 7)).result == 0  # NAV_TAKEOFF to MIS_TAKEOFF_ALT (2.5 m)
    sim.run(8.0)
    pos = sim.ned()
    assert abs(pos[2] + 2.5) < 0.05 and abs(pos[0]) < 0.02 and abs(pos[1]) < 0.02
    assert max(abs(j) for j in sim.log[-1][6]) < 0.02  # joints held at 0


def test_every_controller_option_and_the_toml_take_the_plugin(with_example, tmp_path):
    from arm_controller.main import build_parser as arm_parser
    from autopilot.main import build_parser as autopilot_parser
    from ground_station.main import build_parser as gcs_parser
    from uam_sitl.contracts.config import load_config
    from uam_sitl.orchestration.cli import build_parser as sitl_parser
    from uam_sitl.orchestration.launcher import StackOptions
    from uam_sitl.scenario.tables import format_table

    assert sitl_parser().parse_args(["up", "--controller", "stsmc"]).controller == "stsmc"
    assert sitl_parser().parse_args(["reproduce", "--controller", "stsmc"]).controller == "stsmc"
    assert arm_parser().parse_args(["--controller", "stsmc"]).controller == "stsmc"
    assert autopilot_parser().parse_args(["--controller", "stsmc"]).controller == "stsmc"
    assert gcs_parser().parse_args(["paper", "--controller", "stsmc"]).controller == "stsmc"
    assert StackOptions(controller="stsmc").controller == "stsmc"
    with pytest.raises(SystemExit):
        sitl_parser().parse_args(["up", "--controller", "lqr"])
    p = tmp_path / "c.toml"
    p.write_text('[control]\ncontroller = "stsmc"\n[control.law_params]\nSTW_W = 30.0\nSTW_K1 = 4\n')
    cfg = load_config(p, ControlConfig, "control")
    assert cfg.law_params == (("STW_K1", 4.0), ("STW_W", 30.0))
    assert with_example.law_param_values(cfg)["STW_W"] == 30.0
    # the tables: the plug-in's column after the built-ins', no paper value for it
    ours = {c: {k: 0.0 for k in ("max_position_tracking_error", "max_joint_tracking_error", "settling_time_2pct",
                                  "overshoot", "steady_state_position_error", "steady_state_joint_error")}
            for c in ("stsmc", "pid", "ismc")}
    head = format_table(1, ours, {"ismc": ours["ismc"], "pid": ours["pid"]}).splitlines()[1]
    assert head.index("ISMC ours") < head.index("PID ours") < head.index("STSMC ours")


def test_the_arm_takes_a_plugin_law_with_its_parameters_from_the_autopilot(with_example):
    """What the autopilot sends for a plug-in (controller, index, parameters) is what the arm puts in
    force; a parameter the plug-in does not declare, or out of its range, is refused with the reason."""
    from arm_controller.law import LawInForce, build_joint_law, control_config_for
    from autopilot.arm_link import control_message, joint_law_params
    from uam_sitl.contracts.codec import ArmControl

    assert {"STW_K1", "STW_ATT_W"} <= joint_law_params()  # a change of them goes to the arm
    flying = registry.config_with_params(ControlConfig(), {"UAM_CTRL": 4, "STW_K1": 7.0})
    sent = ArmControl.decode(control_message(1, 20_000, flying).encode())
    assert sent.controller == "stsmc" and sent.index == 4 and dict(sent.law_params) == {"STW_K1": 7.0}
    cfg = control_config_for(sent, ControlConfig())
    assert cfg.controller == "stsmc" and dict(cfg.law_params) == {"STW_K1": 7.0}
    arm = LawInForce(build_joint_law(ControlConfig()), ControlConfig())
    assert arm.offer(sent, 10_000) is None  # waits for its step
    acks = arm.due(30_000, 40_000)
    assert [a.accepted for a in acks] == [True] and arm.controller == "stsmc" and arm.index == 4
    assert type(arm.law.law).__name__ == "SuperTwistingLaw"
    for bad in ((("NOT_DECLARED", 1.0),), (("STW_K1", 1e6),)):
        ack = arm.offer(dataclasses.replace(sent, seq=2, law_params=bad), 40_000)
        assert ack is not None and not ack.accepted and "law_params" in ack.reason

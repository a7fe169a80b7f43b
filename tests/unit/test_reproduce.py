"""The in-process reproduction of the paper's Section 4 against the bounds of issue 3, item 4.

One module-scoped fixture runs every (case, controller) once (quad: 6 x 50 sim s; ideal: ISMC case 1).
"""

import argparse
import json

import numpy as np
import pytest

from uam_sitl.scenario import indices, sequence as scenario
from uam_sitl.paper import inprocess, reproduce

pytestmark = pytest.mark.timeout(900)


@pytest.fixture(scope="module")
def quad_runs():
    out = {}
    for case in (1, 2):
        for ctrl in ("ismc", "smc", "pid"):
            res = inprocess.run_quad(inprocess.quad_spec(ctrl, case))
            s = res.series()
            out[case, ctrl] = (res, indices.compute_indices(s),
                               indices.excursion_during(s, ["q1", "q2"], ["x", "y", "z"]))
    return out


@pytest.fixture(scope="module")
def ideal_ismc():
    res = inprocess.run_ideal(inprocess.ideal_spec("ismc", 1))
    return res, indices.compute_indices(res.series())


def test_ideal_ismc_matches_paper_column(ideal_ismc):
    res, ix = ideal_ismc
    assert not res.diverged
    assert ix["settling_time_2pct"] <= 1.0
    assert ix["overshoot"] <= 1.5
    assert ix["max_position_tracking_error"] <= 0.015
    assert ix["max_joint_tracking_error"] <= 0.015
    # the known closed form: e'' + 5 e' + 0.3 e = 0 after reaching: 1.37 % overshoot, 0.74 s
    assert ix["overshoot"] == pytest.approx(1.37, abs=0.05)
    assert ix["settling_time_2pct"] == pytest.approx(0.74, abs=0.02)


@pytest.mark.parametrize("case", [1, 2])
@pytest.mark.parametrize("ctrl", ["ismc", "smc", "pid"])
def test_quad_every_controller_flies_whole_sequence_without_limit_cycle(quad_runs, case, ctrl):
    res, ix, _exc = quad_runs[case, ctrl]
    assert not res.diverged
    assert res.t_us[-1] == scenario.DURATION_US - 10_000  # all 5000 steps flown
    t = res.t_us
    for end in (10e6, 20e6, 30e6, 40e6, 50e6):  # the last second of every phase: at rest, no cycle
        sel = (t >= end - 1e6) & (t < end)
        pos_err = np.abs(res.actual[sel, 0:3] - res.raw[sel, 0:3])
        assert pos_err.max() < 0.02
        assert np.ptp(res.actual[sel, 0:3], axis=0).max() < 0.01
        assert np.abs(res.q[sel, 3:5]).max() < 0.05  # roll/pitch back near level
        motor_steps = np.abs(np.diff(res.motor[sel], axis=0))
        assert motor_steps.mean() < 0.02  # no chattering of the motor commands


@pytest.mark.parametrize("case", [1, 2])
def test_quad_ismc_bounds(quad_runs, case):
    _res, ix, exc = quad_runs[case, "ismc"]
    assert ix["overshoot"] <= 5.0
    assert ix["steady_state_position_error"] <= 0.01
    assert exc <= 0.05  # the arm's excursion while the vehicle moves
    assert ix["settling_time_2pct"] <= 2.0
    assert ix["steady_state_joint_error"] <= 0.01


def test_stiffer_joint_loop_meets_the_case2_bounds():
    """docs/control_stiff_joints.toml (joint loop W = 80): case 2 meets every ISMC bound."""
    from pathlib import Path

    from uam_sitl.control.config import ControlConfig
    from uam_sitl.contracts.config import load_config

    toml = Path(__file__).resolve().parents[2] / "docs" / "control_stiff_joints.toml"
    control = load_config(toml, ControlConfig, "control")
    assert control.joint_ismc.W == 80.0 and control.ismc.W == 20.0
    res = inprocess.run_quad(inprocess.quad_spec("ismc", 2, control=control))
    s = res.series()
    ix = indices.compute_indices(s)
    assert not res.diverged
    assert ix["settling_time_2pct"] <= 2.0 and ix["overshoot"] <= 5.0
    assert ix["steady_state_position_error"] <= 0.01 and ix["steady_state_joint_error"] <= 0.01
    assert indices.excursion_during(s, ["q1", "q2"], ["x", "y", "z"]) <= 0.05


@pytest.mark.parametrize("case", [1, 2])
def test_quad_ismc_beats_pid(quad_runs, case):
    ismc, pid = quad_runs[case, "ismc"][1], quad_runs[case, "pid"][1]
    matches, pid_better = reproduce.compare(ismc, pid)
    assert pid_better == []
    for name in ("max_position_tracking_error", "max_joint_tracking_error", "overshoot"):
        assert ismc[name] < pid[name]  # strictly better where the shaping does not decide
    # where both laws reach their targets: the shaping decides settling (within a sample or 10 %),
    # and without a disturbance bias, final and steady-state errors are below 0.1 mm / 0.1 mrad for both
    assert set(matches) <= {"settling_time_2pct", "steady_state_position_error", "steady_state_joint_error",
                            "settling_excess_s", "max_abs_bias_position", "max_abs_bias_joint",
                            "final_position_error", "final_joint_error"}
    if case == 2:  # the disturbance separates them on everything but the shaping-decided settling
        assert set(matches) <= {"settling_time_2pct"}


def test_compare_and_verdicts_say_where_smc_matches_or_beats():
    a = {n: 1.0 for n in indices.INDEX_NAMES}
    b = dict(a, overshoot=0.5, settling_time_2pct=1.001)
    matches, beats = reproduce.compare(a, b)
    assert beats == ["overshoot"] and "settling_time_2pct" in matches
    text = reproduce.verdicts({"ismc": a, "smc": b, "pid": dict(a, overshoot=9.0)})
    assert any(t.startswith("SMC beats ISMC on: overshoot") for t in text)
    assert any(t.startswith("PID matches ISMC on:") for t in text)


def test_commands_give_the_effort_and_chattering_indices(quad_runs):
    res = quad_runs[1, "ismc"][0]
    commands = reproduce.command_series(res.spec, res)
    assert set(commands) == {"thrust", "tau1", "tau2"}
    ix = indices.compute_indices(res.series(), commands=commands)
    assert 15.0 < ix["rms_thrust"] < 20.0  # about the 1.73 kg UAM's weight, 17 N
    assert ix["rms_joint_torque"] > 0.0 and ix["thrust_variation_per_s"] > 0.0
    ideal = inprocess.RunResult(inprocess.ideal_spec("ismc", 1), res.t_us, res.actual, res.shaped, res.raw,
                                res.q, res.motor, res.torque, res.att_target)
    assert set(reproduce.command_series(ideal.spec, ideal)) == {"tau1", "tau2"}  # no rotors


def test_cli_writes_paper_schema_and_prints_table(tmp_path, capsys):
    p = argparse.ArgumentParser()
    reproduce.add_arguments(p)
    args = p.parse_args(["--plant", "quad", "--case", "1", "--controller", "ismc", "--out", str(tmp_path)])
    assert reproduce.run(args) == 0
    data = json.loads((tmp_path / "indices.json").read_text())
    paper = scenario.paper_tables()
    assert set(data) == {"table2_case1_no_disturbance"}
    assert set(data["table2_case1_no_disturbance"]) == {"ismc"}
    ours = data["table2_case1_no_disturbance"]["ismc"]
    assert list(ours)[:6] == list(indices.INDEX_NAMES)  # the paper's six first, then ours
    assert set(indices.INDEX_NAMES) == set(paper["table2_case1_no_disturbance"]["ismc"])
    assert set(ours) == set(indices.ALL_INDEX_NAMES) - {"recovery_time_s"}  # commands given, no onset
    details = json.loads((tmp_path / "details.json").read_text())["table2_case1_no_disturbance/ismc"]
    assert len(details["phases"]) == 5 and set(details["phases"]["4"]) >= {"q2", "thrust", "tau1", "tau2"}
    assert details["phases"]["4"]["q2"]["overshoot_pct"] == pytest.approx(ours["overshoot"], abs=0.1)
    npz = np.load(tmp_path / "series_case1_ismc.npz")
    assert npz["actual"].shape == (5000, 6)
    out = capsys.readouterr().out
    assert "ISMC paper" in out and "settling_time_2pct" in out
    assert f"{paper['table2_case1_no_disturbance']['ismc']['settling_time_2pct']:11.3f}" in out


def test_cli_bad_options_fail_with_a_clear_message(tmp_path, capsys):
    p = argparse.ArgumentParser()
    reproduce.add_arguments(p)
    args = p.parse_args(["--shaping", "-1", "--case", "1", "--controller", "ismc", "--out", str(tmp_path)])
    assert reproduce.run(args) == 2
    assert "shaping_s must be >= 0" in capsys.readouterr().out
    args = p.parse_args(["--config", str(tmp_path / "missing.toml"), "--out", str(tmp_path)])
    assert reproduce.run(args) == 2
    assert "not found" in capsys.readouterr().out


def test_ideal_spec_takes_only_the_gains_of_a_config():
    from uam_sitl.control.config import ControlConfig, IsmcGains

    cfg = ControlConfig(ismc=IsmcGains(k1=7.0), shaping_s=1.0, model="full", params="physical")
    spec = reproduce.build_spec("ideal", "smc", 1, control=cfg)
    assert spec.control.ismc.k1 == 7.0 and spec.control.controller == "smc"
    assert (spec.control.model, spec.control.params, spec.control.shaping_s) == ("paper", "paper", 0.0)
    assert spec.step_us == 1_000 and spec.model == "paper"

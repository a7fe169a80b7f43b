"""Control laws, anti-windup, reference shaping and the parameter table (no plant needed)."""

import math

import numpy as np
import pytest

from uam_sitl.control import config as cc
from uam_sitl.control.registry import Registry
from uam_sitl.control.laws import IsmcLaw, PidLaw, SmcLaw, make_law, matched_pid_gains, sat
from uam_sitl.control.shaping import Shaper, min_jerk, quintic_coefficients


def double_integrator(law, e0, steps=3000, dt=1e-3):
    """Exact computed torque on a unit double integrator: x'' = v, reference 0 (e = -x)."""
    x, xd = np.array([e0]), np.zeros(1)
    out = []
    for _ in range(steps):
        v = law.accel(-x, -xd, np.zeros(1), dt)
        out.append((x[0], law.last_s[0]))
        xd = xd + v * dt
        x = x + xd * dt
    return np.array(out)


def test_ismc_matches_formula():
    g = cc.IsmcGains()
    law = IsmcLaw(g, 2)
    e, de = np.array([0.3, -1.0]), np.array([0.1, 0.2])
    v = law.accel(e, de, np.array([0.5, 0.0]), 0.01)
    I = e * 0.01
    s = g.k1 * e + g.k2 * I + de
    expect = np.array([0.5, 0.0]) + g.k1 * de + g.k2 * e + g.W * s + g.Q * np.clip(s / g.lam, -1, 1)
    assert np.allclose(v, expect) and np.allclose(law.last_s, s)


def test_smc_is_ismc_without_integral_and_pid_formula():
    g = cc.IsmcGains()
    smc = SmcLaw(g, 1)
    for _ in range(10):
        v = smc.accel(np.array([0.2]), np.array([0.0]), np.zeros(1), 0.01)
    s = g.k1 * 0.2
    assert smc.integral[0] == 0.0
    assert v[0] == pytest.approx(g.W * s + g.Q * min(1.0, s / g.lam))
    p = cc.PidGains()
    pid = PidLaw(p, 1)
    v = pid.accel(np.array([0.2]), np.array([-0.1]), np.array([1.0]), 0.5)
    assert v[0] == pytest.approx(1.0 + p.kp * 0.2 + p.ki * 0.1 + p.kd * -0.1)


def test_pid_matched_is_the_ismc_inside_the_boundary_layer_and_not_outside():
    g = cc.IsmcGains()
    m = matched_pid_gains(g)
    c = g.W + g.Q / g.lam  # 21.5 1/s with the paper's gains
    assert (m.kp, m.ki, m.kd) == pytest.approx((0.3 + 5 * c, 0.3 * c, 5 + c))
    assert (m.kp, m.ki, m.kd) == pytest.approx((107.8, 6.45, 26.5))
    ismc, pid = IsmcLaw(g, 1), make_law("pid-matched", g, cc.PidGains(), 1)
    assert type(pid) is PidLaw and pid.gains == m
    for e, de in ((0.01, 0.02), (-0.02, 0.05), (0.015, -0.03)):  # |s| < lam: the same acceleration
        a, b = ismc.accel(np.array([e]), np.array([de]), np.zeros(1), 0.01), \
            pid.accel(np.array([e]), np.array([de]), np.zeros(1), 0.01)
        assert abs(ismc.last_s[0]) < g.lam and a[0] == pytest.approx(b[0], rel=1e-12)
    a, b = ismc.accel(np.array([1.0]), np.zeros(1), np.zeros(1), 0.01), \
        pid.accel(np.array([1.0]), np.zeros(1), np.zeros(1), 0.01)
    assert ismc.last_s[0] > g.lam and b[0] > a[0] + 1.0  # outside: the switching term saturates at Q


def test_lyapunov_decreases_outside_boundary_layer_double_integrator():
    for kind in ("ismc", "smc"):
        law = make_law(kind, cc.IsmcGains(), cc.PidGains(), 1)
        out = double_integrator(law, 1.0)
        V = 0.5 * out[:, 1] ** 2
        outside = np.abs(out[1:-1, 1]) > law.gains.lam
        assert outside.sum() > 10
        assert np.all(np.diff(V)[1:][outside] < 0)  # from the second tick on (first one sets s)
        assert abs(out[-1, 0]) < 0.05  # and the error converges


def test_anti_windup_clamps_and_conditional_integration():
    law = IsmcLaw(cc.IsmcGains(), 1, integral_limit=0.5)
    for _ in range(10000):  # a persistent error the limited output cannot remove
        v = law.accel(np.array([1.0]), np.array([0.0]), np.zeros(1), 0.01, limit=2.0)
    assert v[0] == pytest.approx(2.0)
    assert law.last_clipped[0]
    # conditional integration stopped it after the first tick: far below the clamp
    assert law.integral[0] == pytest.approx(0.01)
    # without an output limit the hard clamp bounds it
    law2 = PidLaw(cc.PidGains(), 1, integral_limit=0.5)
    for _ in range(1000):
        law2.accel(np.array([1.0]), np.array([0.0]), np.zeros(1), 0.01)
    assert law2.integral[0] == pytest.approx(0.5)
    # the opposite error unwinds even while clipped
    law.accel(np.array([-1.0]), np.array([0.0]), np.zeros(1), 0.01, limit=2.0)
    assert law.integral[0] == pytest.approx(0.0, abs=1e-12)
    # freeze from a saturation further down the chain
    law3 = IsmcLaw(cc.IsmcGains(), 1)
    law3.accel(np.array([1.0]), np.array([0.0]), np.zeros(1), 0.01)
    law3.accel(np.array([1.0]), np.array([0.0]), np.zeros(1), 0.01, freeze=np.array([True]))
    assert law3.integral[0] == pytest.approx(0.01)


def test_set_gains_keeps_integral():
    law = IsmcLaw(cc.IsmcGains(), 1)
    law.accel(np.array([1.0]), np.array([0.0]), np.zeros(1), 0.1)
    law.set_gains(cc.IsmcGains(k1=9.0))
    assert law.integral[0] == pytest.approx(0.1) and law.gains.k1 == 9.0


def test_sat():
    assert np.array_equal(sat(np.array([-3.0, 0.2, 5.0])), [-1.0, 0.2, 1.0])


def test_min_jerk_boundary_conditions_and_raw_steps():
    c = quintic_coefficients(0.2, 0.5, -1.0, 1.0, 1.5)
    p = np.polynomial.Polynomial(c)
    assert p(0) == pytest.approx(0.2) and p.deriv()(0) == pytest.approx(0.5)
    assert p.deriv(2)(0) == pytest.approx(-1.0)
    assert p(1.5) == pytest.approx(1.0) and abs(p.deriv()(1.5)) < 1e-12 and abs(p.deriv(2)(1.5)) < 1e-12
    assert min_jerk(0.0, 1.0, 1.0, 0.5) == pytest.approx((0.5, 1.875, 0.0))
    sh = Shaper(2, 1.0)
    sh.set_target(1_000_000, [1.0, math.nan])
    pos, vel, acc = sh.sample(1_500_000)
    assert pos == pytest.approx([0.5, 0.0]) and vel[0] == pytest.approx(1.875)
    # retarget mid-way: continuous position and velocity
    sh.set_target(1_500_000, [2.0, 1.0])
    pos2, vel2, _ = sh.sample(1_500_000)
    assert pos2[0] == pytest.approx(0.5) and vel2[0] == pytest.approx(1.875)
    assert sh.sample(2_500_000)[0] == pytest.approx([2.0, 1.0])
    raw = Shaper(1, 0.0)
    raw.set_target(10, [3.0])
    assert raw.sample(10)[0][0] == 3.0 and raw.sample(9)[0][0] == 3.0  # jumps at once
    with pytest.raises(ValueError):
        Shaper(1, -1.0)


def test_parameter_table_maps_to_config():
    reg = Registry()  # the built-in controllers only, whatever is installed
    names = {p.name for p in reg.parameters()}
    for required in ("UAM_CTRL", "ISMC_K1", "ISMC_K2", "ISMC_W", "ISMC_Q", "ISMC_LAMBDA",
                     "PID_KP", "PID_KI", "PID_KD"):
        assert required in names
    assert all(len(n) <= 16 for n in names) and len(names) == len(reg.parameters())
    defaults = reg.param_values(cc.ControlConfig())
    for p in reg.parameters():
        assert defaults[p.name] == p.default and p.min <= p.default <= p.max
    assert defaults["ISMC_K1"] == 5.0 and defaults["PID_KD"] == 4.5 and defaults["UAM_CTRL"] == 0
    cfg = reg.config_with_params(cc.ControlConfig(), {"UAM_CTRL": 1, "ISMC_W": 25.0, "ATT_PID_KP": 99})
    assert cfg.controller == "smc" and cfg.ismc.W == 25.0 and cfg.att_pid.kp == 99.0
    assert cfg.ismc.k1 == 5.0  # the rest untouched
    with pytest.raises(KeyError):
        reg.config_with_params(cfg, {"NOPE": 1})
    with pytest.raises(ValueError, match="outside"):
        reg.config_with_params(cfg, {"UAM_CTRL": 4})
    with pytest.raises(ValueError, match="integer"):
        reg.config_with_params(cfg, {"UAM_CTRL": 0.5})
    with pytest.raises(ValueError, match="finite"):
        reg.config_with_params(cfg, {"ISMC_K1": float("nan")})
    with pytest.raises(ValueError):
        cc.ControlConfig(controller="lqr")


def test_control_config_from_toml_nested_tables(tmp_path):
    from uam_sitl.contracts.config import ConfigError, load_config

    p = tmp_path / "c.toml"
    p.write_text('[control]\ncontroller = "smc"\nshaping_s = 1.5\n[control.ismc]\nk1 = 6.0\n'
                 '[control.rotors]\ntau_motor = 0.03\n')
    cfg = load_config(p, cc.ControlConfig, "control")
    assert cfg.controller == "smc" and cfg.shaping_s == 1.5 and cfg.ismc.k1 == 6.0 and cfg.ismc.W == 20.0
    assert cfg.rotors.tau_motor == 0.03 and cfg.pid == cc.PidGains()
    p.write_text('[control.ismc]\nk9 = 1.0\n')
    with pytest.raises(ConfigError, match="k9"):
        load_config(p, cc.ControlConfig, "control")
    p.write_text('[control]\ncontroller = "lqr"\n')
    with pytest.raises(ConfigError, match="controller"):
        load_config(p, cc.ControlConfig, "control")


def test_setpoint_path_converts_ned_targets_to_the_model_frame_and_shapes_them():
    from uam_sitl.control.reference import SetpointPath

    path = SetpointPath(2.0)
    path.set_vehicle_target_ned(0, 1.0, 2.0, -3.0, math.pi / 6)  # north, east, down, yaw (NED)
    ref = path.flight_reference(1_000_000)  # half-way through the 2 s transition
    assert ref.pos == pytest.approx([0.5, -1.0, 1.5])  # NWU z-up: y west, z up
    assert ref.yaw == pytest.approx(-math.pi / 12) and ref.yaw_rate < 0
    done = path.flight_reference(2_000_000)
    assert done.pos == pytest.approx([1.0, -2.0, 3.0]) and np.all(done.vel == 0.0)
    # yaw targets are taken nearest to the current one (no 2 pi turn)
    path.set_vehicle_target_ned(3_000_000, math.nan, math.nan, math.nan, -math.pi + 0.1)
    assert path.vehicle.target[3] == pytest.approx(-math.pi - 0.1)  # = pi - 0.1, reached turning right
    path.set_vehicle_target_ned(5_000_000, math.nan, math.nan, math.nan, math.pi - 0.1)
    assert path.vehicle.target[3] == pytest.approx(-math.pi + 0.1)  # 0.2 rad on, not 2 pi - 0.2 back
    assert path.flight_reference(9_000_000).pos == pytest.approx([1.0, -2.0, 3.0])
    path.set_joint_targets(0, 0.4, math.nan)
    sp = path.arm_setpoint(2_000_000)
    assert (sp.q1, sp.q2, sp.dq1) == (pytest.approx(0.4), 0.0, 0.0)


def _same_references(a, b):
    (ra, sa), (rb, sb) = a, b
    for name in ("pos", "vel", "acc", "joint_acc"):
        np.testing.assert_array_equal(getattr(ra, name), getattr(rb, name))
    assert (ra.yaw, ra.yaw_rate, ra.yaw_acc) == (rb.yaw, rb.yaw_rate, rb.yaw_acc)
    assert sa == sb


def test_setpoint_path_references_are_the_shapers_samples_at_rest_and_in_transition():
    """``references`` hands out its FlightReference at rest again; the values are always those of
    the shapers sampled then (``flight_reference``, ``arm_setpoint``), across new targets and resets."""
    from uam_sitl.control.reference import SetpointPath

    path = SetpointPath(1.0, (0.0, 0.0, 0.0, 0.0), (0.1, 0.2))
    events = {300_000: lambda t: path.set_vehicle_target_ned(t, 1.0, 0.0, -1.0, 0.2),
              1_700_000: lambda t: path.set_joint_targets(t, 0.4, math.nan),
              3_000_000: lambda t: path.reset((0.5, 0.0, 1.0, 0.0), (0.0, 0.0)),
              3_500_000: lambda t: path.set_joint_targets(t, 0.0, 0.0),  # no change: still at rest
              4_000_000: lambda t: path.vehicle.set_target(t, np.array([0.5, 0.0, 2.0, 0.0]))}
    reused = 0
    last = None
    for t in range(0, 6_000_000, 100_000):
        if t in events:
            events[t](t)
        got = path.references(t)
        _same_references(got, (path.flight_reference(t), path.arm_setpoint(t)))
        reused += last is not None and got[0] is last
        last = got[0]
    assert reused > 20  # the steps at rest reuse it

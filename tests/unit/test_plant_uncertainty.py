"""Uncertainty in the plant, never in the controllers (uam_sitl.plant.uncertainty): the persistent
disturbance kinds over time, the payload's geometry and physics, parameter and rotor mismatch (on the
plant's objects only), the options (TOML, flags, bad values), odometry noise, case 3."""

from __future__ import annotations

import argparse
import math
import dataclasses

import numpy as np
import pytest

from uam_sitl.contracts import frames
from uam_sitl.contracts.config import ConfigError
from uam_sitl.model.dynamics import RobotModel
from uam_sitl.model.params import PHYSICAL
from uam_sitl.model.rotors import RotorConfig
from uam_sitl.paper import inprocess, reproduce
from uam_sitl.plant import disturbance as dist, sensors
from uam_sitl.plant.plant import Plant, PlantConfig
from uam_sitl.plant.uncertainty import (SCALABLE_PARAMS, Bias, Uncertainty, add_plant_arguments, link2_tip_m,
                                        parse_plant_flags, plant_flags, with_payload)
from uam_sitl.scenario import cases
from uam_sitl.sim import main as sim_main

BIAS = Bias(force_world_n=(0.3, -0.2, 0.1), torque_body_nm=(1e-3, -2e-3, 3e-3), joint_nm=(2e-3, -1e-3),
            onset_s=5.0, period_s=10.0)


def _flags(argv):
    p = argparse.ArgumentParser()
    add_plant_arguments(p)
    return p.parse_args(argv)


# ----------------------------------------------------------------------------- disturbance kinds over time

def test_bias_is_constant_from_lift_off():
    full = np.array(BIAS.channels())
    assert not dist.sample("bias", 1.0, bias=BIAS)[1][0].any()  # t = 0: not yet airborne
    for t in (0.01, 3.0, 40.0):
        assert np.array_equal(dist.disturbance_parts("bias", t, BIAS).force_world, full[0:3])
        assert np.array_equal(dist.generalised_disturbance("bias", t, np.zeros(8), BIAS)[6:8], full[6:8])
    assert np.array_equal(dist.bounds("bias", BIAS), np.abs(full))


def test_step_switches_on_at_its_onset_after_lift_off():
    t, d = dist.sample("step", 10.0, dt_s=0.01, bias=BIAS)
    assert not d[t < 5.0 - 1e-9].any()
    assert np.array_equal(d[t >= 5.0 + 1e-9], np.tile(BIAS.channels(), ((t >= 5.0 + 1e-9).sum(), 1)))


def test_slow_is_smooth_bounded_and_periodic():
    t, d = dist.sample("slow", 30.0, dt_s=0.01, bias=BIAS)
    ratio = d[:, 0] / BIAS.force_world_n[0]
    assert ratio.min() >= 0.0 and ratio.max() <= 1.0 + 1e-12 and ratio.max() > 0.999
    assert abs(ratio[t.searchsorted(5.0)] - 1.0) < 1e-9  # half a period: full size
    assert np.abs(np.diff(ratio)).max() < 2 * np.pi / 10.0 * 0.01  # no jump: slope <= pi / period
    np.testing.assert_allclose(d[t.searchsorted(12.0)], d[t.searchsorted(22.0)], atol=1e-12)  # period 10 s
    assert np.allclose(d[:, 1] / BIAS.force_world_n[1], ratio)  # one shape on every channel


def test_body_torque_enters_through_the_euler_rate_map():
    q = np.zeros(8)
    q[3], q[4] = 0.3, -0.2
    g = dist.generalised_disturbance("bias", 1.0, q, BIAS)
    W = frames.euler_rates_to_body_rates_matrix(0.3, -0.2)
    np.testing.assert_allclose(g[3:6], W.T @ np.array(BIAS.torque_body_nm), atol=1e-15)


@pytest.mark.parametrize("kind", ["bias", "step", "slow"])
def test_the_plants_compiled_bias_is_the_disturbance_modules(kind):
    """``plant.step_disturbance`` (the plant's step, and the in-process loop's compiled steps) gives
    ``generalised_disturbance``'s numbers, bit for bit, before and after lift-off, around a step's
    onset, over a slow bias's period and at any attitude."""
    from uam_sitl.plant.plant import DISTURBANCE_CODES, step_disturbance

    bias = dataclasses.replace(BIAS, onset_s=2.0, period_s=7.0, phase_rad=0.3)
    rng = np.random.default_rng(4)
    channels = np.array(bias.channels())
    times = [-0.5 + 0.05 * k if k % 7 else 0.0 for k in range(300)] + [2.0, np.nextafter(2.0, 0.0)]
    times += list(rng.uniform(0.0, 60.0, 500))
    for t_s in times:
        q = rng.normal(0.0, 0.7, 8)
        ours = step_disturbance(DISTURBANCE_CODES[kind], float(t_s), float(q[3]), float(q[4]), channels,
                                bias.onset_s, bias.period_s, bias.phase_rad, dist.PAPER_SINES, dist.PAPER_GUSTS)
        theirs = dist.generalised_disturbance(kind, float(t_s), q, bias)
        assert ours.tobytes() == theirs.tobytes(), t_s


def test_the_plant_applies_the_bias_only_after_lift_off():
    plant = Plant(PlantConfig(disturbance="bias", bias=BIAS))
    plant.step([0.3] * 4)  # below hover: still on the ground
    assert not plant.state.disturbance.any()
    for _ in range(30):
        plant.step([0.9] * 4)
    assert plant.state.airborne_since_us is not None
    np.testing.assert_allclose(plant.state.disturbance[[0, 1, 2, 6, 7]], np.array(BIAS.channels())[[0, 1, 2, 6, 7]])


# ----------------------------------------------------------------------------- the payload

def _tip_world(q, p):
    """The tip of link 2 in the world (model frame), from the full model's kinematics."""
    l2 = link2_tip_m(p)
    s1, c1, s12, c12 = np.sin(q[6]), np.cos(q[6]), np.sin(q[6] + q[7]), np.cos(q[6] + q[7])
    r = np.array([p.l1 * s1 + l2 * s12, 0.0, -p.l1 * c1 - l2 * c12])
    return q[0:3] + frames.rotation_zyx(q[3], q[4], q[5]) @ r


def test_payload_merged_into_link2_is_the_point_mass_at_the_tip():
    """Energies with the merged link = the nominal ones + a point mass at the tip (parallel axes)."""
    mp = 0.1
    nominal, loaded = RobotModel("full", PHYSICAL), RobotModel("full", with_payload(PHYSICAL, mp))
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, dq = rng.normal(size=8) * 0.4, rng.normal(size=8)
        h = 1e-6
        v_tip = (_tip_world(q + h * dq, PHYSICAL) - _tip_world(q - h * dq, PHYSICAL)) / (2 * h)
        T0, V0 = nominal.energy(q, dq)
        T1, V1 = loaded.energy(q, dq)
        assert T1 - T0 == pytest.approx(0.5 * mp * v_tip @ v_tip, rel=1e-6, abs=1e-12)
        assert V1 - V0 == pytest.approx(mp * PHYSICAL.g * _tip_world(q, PHYSICAL)[2], rel=1e-9, abs=1e-12)


def test_payload_hover_weight_grows_by_payload_g():
    for model in ("full", "paper"):
        g0 = RobotModel(model, PHYSICAL).gravity(np.zeros(8))[2]
        cfg = PlantConfig(model=model, uncertainty=Uncertainty(payload_kg=0.1))
        g1 = RobotModel(model, cfg.uam_params).gravity(np.zeros(8))[2]
        assert g1 - g0 == pytest.approx(0.1 * PHYSICAL.g, rel=1e-12)


def test_energy_is_conserved_with_the_payload_in_free_motion():
    model = RobotModel("full", with_payload(PHYSICAL, 0.1))
    from scipy.integrate import solve_ivp

    x0 = np.zeros(16)
    x0[3:8] = [0.2, -0.1, 0.3, 0.5, -0.4]
    x0[8:16] = [0.5, -0.3, 14.7, 1.0, -0.1, 2.0, 2.0, -2.5]
    sol = solve_ivp(lambda t, x: model.f(t, x, np.zeros(8)), (0.0, 2.0), x0, method="DOP853", rtol=1e-12,
                    atol=1e-12, t_eval=np.linspace(0, 2, 41))
    E = np.array([sum(model.energy(x[:8], x[8:])) for x in sol.y.T])
    T = np.array([model.energy(x[:8], x[8:])[0] for x in sol.y.T])
    assert sol.success and np.abs(sol.y[14:16]).max() > 1.0
    assert np.abs(E - E[0]).max() / T.max() < 1e-9


# ----------------------------------------------------------------------------- mismatch: the plant only

MISMATCH = ["--param-scale", "m_uav=1.2,Iz=0.8,l1=1.1,d=0.9", "--kf-scale", "0.9", "--motor-tau-scale", "1.5",
            "--payload", "0.05"]


def test_mismatch_changes_the_plant_and_not_the_controllers():
    spec = reproduce.build_spec("quad", "ismc", 1, plant_args=_flags(MISMATCH))
    plant = inprocess.make_plant(spec)
    nominal = inprocess.make_plant(reproduce.build_spec("quad", "ismc", 1))
    p, r = plant.config.uam_params, plant.config.plant_rotors
    assert p.m_uav == pytest.approx(1.8) and p.Iz == pytest.approx(0.8 * PHYSICAL.Iz)
    assert p.l1 == pytest.approx(1.1 * PHYSICAL.l1) and p.m_link2 == pytest.approx(PHYSICAL.m_link2 + 0.05)
    assert r.kf == pytest.approx(0.9 * RotorConfig().kf) and r.tau_motor == pytest.approx(0.03)
    assert r.d == pytest.approx(0.9 * RotorConfig().d)
    assert plant._p.tolist() == p.model_vector().tolist() and plant._kf == r.kf
    assert nominal.config.uam_params == PHYSICAL and nominal.config.plant_rotors == RotorConfig()
    # the controllers: the nominal model and rotors, exactly those of the unperturbed run
    control, jc = inprocess.make_controllers(spec)  # the autopilot's ControlStep, the arm's joint law
    fc = control.controller
    assert fc.model.params == PHYSICAL and jc.model.params == PHYSICAL
    assert fc.config.rotors == RotorConfig() and spec.control == reproduce.build_spec("quad", "ismc", 1).control
    assert fc.config.params == "physical" and plant.config.nominal_params == PHYSICAL


def test_scalable_params_are_table_1s():
    assert set(SCALABLE_PARAMS) == {"m_uav", "m_link1", "m_link2", "d", "c", "b", "l1", "I_link1", "I_link2",
                                    "Ix", "Iy", "Iz"}
    with pytest.raises(ValueError, match="unknown parameter 'g'"):
        Uncertainty(param_scale=(("g", 1.1),))
    with pytest.raises(ValueError, match="factor must be"):
        Uncertainty(param_scale={"m_uav": 0.0})


# ----------------------------------------------------------------------------- options

def test_toml_sections_load_nested_tables(tmp_path):
    f = tmp_path / "sim.toml"
    f.write_text('[sim]\ndisturbance = "step"\n[sim.bias]\nforce_world_n = [0.1, 0, 0]\nonset_s = 5\n'
                 '[sim.uncertainty]\npayload_kg = 0.1\nthrust_coefficient_scale = 0.95\n'
                 '[sim.uncertainty.param_scale]\nm_uav = 1.1\nIz = 0.9\n')
    _sim, plant = sim_main.load_sim_config(f)
    assert plant.disturbance == "step" and plant.bias == Bias(force_world_n=(0.1, 0.0, 0.0), onset_s=5.0)
    assert plant.uncertainty == Uncertainty(param_scale=(("Iz", 0.9), ("m_uav", 1.1)), thrust_coefficient_scale=0.95,
                                            payload_kg=0.1)
    f.write_text('[sim.uncertainty]\npayload_kg = "heavy"\n')
    with pytest.raises(ConfigError, match="payload_kg"):
        sim_main.load_sim_config(f)
    f.write_text('[sim.bias]\nforce = [1, 2, 3]\n')
    with pytest.raises(ConfigError, match="unknown key"):
        sim_main.load_sim_config(f)


def test_uam_sim_flags_and_bad_values():
    args = sim_main.build_parser().parse_args(["--disturbance", "slow", "--bias-joint", "0.001,0.002",
                                               "--bias-period", "30", *MISMATCH])
    _sim, plant = sim_main.configure(args)
    assert plant.disturbance == "slow" and plant.bias.joint_nm == (0.001, 0.002) and plant.bias.period_s == 30.0
    assert plant.uncertainty.thrust_coefficient_scale == 0.9 and plant.uncertainty.payload_kg == 0.05
    for bad, flag in ((["--bias-force", "1,2"], "--bias-force"), (["--payload", "-1"], "--payload"),
                      (["--kf-scale", "0"], "--kf-scale"), (["--param-scale", "mass=2"], "--param-scale"),
                      (["--bias-onset", "nan"], "--bias-onset")):
        with pytest.raises(ConfigError, match=flag):
            sim_main.configure(sim_main.build_parser().parse_args(bad))
    assert sim_main.main(["--payload", "x"]) == 2


def test_plant_flags_round_trip_case_3():
    options = cases.plant_options(3)
    flags = plant_flags(options)
    assert parse_plant_flags(flags) == options
    assert plant_flags(cases.plant_options(1)) == ["--disturbance=none"]
    slow = {"disturbance": "slow", "bias": Bias(joint_nm=(1e-3, 0.0), period_s=7.0, phase_rad=-0.5),
            "uncertainty": Uncertainty(param_scale=(("Ix", 1.2), ("b", 0.9)), motor_time_constant_scale=2.0)}
    assert parse_plant_flags(plant_flags(slow)) == slow
    negative = {"disturbance": "bias", "bias": Bias(force_world_n=(-0.1, 0.0, 0.0))}  # not read as a flag
    assert parse_plant_flags(plant_flags(negative)) == negative
    with pytest.raises(ValueError, match="not a plant option"):
        parse_plant_flags(["--speed", "max"])


def test_launcher_passes_the_case_s_plant_flags_to_uam_sim(tmp_path):
    from uam_sitl.orchestration import launcher

    p = argparse.ArgumentParser()
    launcher.add_arguments(p)
    opts, _ = launcher.options_from_args(p.parse_args(["--case", "3", "--run-dir", str(tmp_path)]))
    sim = launcher.Stack(opts).command("sim", 0)
    assert "--payload=0.1" in sim and sim[-len(opts.plant_args):] == list(opts.plant_args)
    assert parse_plant_flags(opts.plant_args) == cases.plant_options(3)
    opts, _ = launcher.options_from_args(p.parse_args(["--disturbance", "paper", "--kf-scale", "0.9"]))
    assert opts.disturbance == "paper" and opts.plant_args == ("--kf-scale=0.9",)
    with pytest.raises(ValueError, match="--bias-joint"):
        launcher.options_from_args(p.parse_args(["--bias-joint", "1"]))


def test_reproduce_refuses_bad_plant_options(tmp_path, capsys):
    p = argparse.ArgumentParser()
    reproduce.add_arguments(p)
    assert reproduce.run(p.parse_args(["--case", "3", "--bias-torque", "1,x,2", "--out", str(tmp_path / "a")])) == 2
    assert "--bias-torque" in capsys.readouterr().err and not (tmp_path / "a").exists()
    assert reproduce.run(p.parse_args(["--plant", "ideal", "--case", "3", "--out", str(tmp_path / "b")])) == 2
    assert reproduce.cases_of("all", "quad") == (1, 2, 3) and reproduce.cases_of("all", "ideal") == (1, 2)


# ----------------------------------------------------------------------------- noise, case 3, flights

def test_odometry_noise_is_seeded_and_of_the_stated_size():
    st = Plant(PlantConfig()).state
    exact = sensors.odometry_from_state(st)
    a = [sensors.noisy_odometry(exact, sensors.SensorNoise(), np.random.default_rng(5)) for _ in range(2)]
    assert all(np.array_equal(getattr(a[0], f), getattr(a[1], f))
               for f in ("position_ned", "q_ned_frd", "velocity_ned", "rates_frd"))
    rng = np.random.default_rng(6)
    pos = np.array([sensors.noisy_odometry(exact, sensors.SensorNoise(), rng).position_ned for _ in range(2000)])
    assert pos.std(axis=0) == pytest.approx([sensors.SensorNoise().odom_pos_m] * 3, rel=0.1)
    q = sensors.noisy_odometry(exact, sensors.SensorNoise(), rng).q_ned_frd
    assert q.dtype == np.float32 and abs(float(np.linalg.norm(q)) - 1.0) < 1e-6 and not np.array_equal(q, exact.q_ned_frd)


def _noisy_odometry_in_numpy(odo, noise, rng):
    """The noise of ``sensors.noisy_odometry`` written out with numpy and Python floats, drawn as
    ``Generator.normal`` draws it: the reference of its compiled kernel."""
    pos = odo.position_ned.astype(float) + rng.normal(0.0, noise.odom_pos_m, size=3)
    vel = odo.velocity_ned.astype(float) + rng.normal(0.0, noise.odom_vel_mps, size=3)
    a, b, c = (float(v) for v in 0.5 * rng.normal(0.0, noise.odom_att_rad, size=3))
    rates = odo.rates_frd.astype(float) + rng.normal(0.0, noise.gyro_radps, size=3)
    w, x, y, z = (float(v) for v in odo.q_ned_frd)
    q = np.array([w - x * a - y * b - z * c, x + w * a + y * c - z * b,
                  y + w * b + z * a - x * c, z + w * c + x * b - y * a])
    q /= math.sqrt(float(q @ q))
    return [v.astype(np.float32) for v in (pos, q, vel, rates)]


def test_the_compiled_odometry_noise_is_the_numpy_one_bit_for_bit():
    """``noisy_odometry`` (one compiled call, also the in-process loop's compiled steps') gives the
    numpy arithmetic's values bit for bit, at any attitude and speed, and leaves the generator where
    the numpy draws leave it."""
    rng = np.random.default_rng(3)
    noise = sensors.SensorNoise()
    for k in range(3000):
        q = rng.normal(0.0, 1.0, 8) * 10.0 ** rng.uniform(-3.0, 1.0)
        packed = sensors.odometry_kernel(q, rng.normal(0.0, 2.0, 8))
        odo = sensors.Odometry(k, packed[0:3], packed[3:7], packed[7:10], packed[10:13])
        ours_rng, ref_rng = np.random.default_rng(k), np.random.default_rng(k)
        ours = sensors.noisy_odometry(odo, noise, ours_rng)
        ref = _noisy_odometry_in_numpy(odo, noise, ref_rng)
        for field, want in zip(("position_ned", "q_ned_frd", "velocity_ned", "rates_frd"), ref):
            got = getattr(ours, field)
            assert got.dtype == np.float32 and got.tobytes() == want.tobytes(), (k, field)
        assert ours_rng.bit_generator.state == ref_rng.bit_generator.state


def test_case_3_is_a_payload_and_a_constant_bias():
    c = cases.case(3)
    assert c.key == "case3_persistent" and c.paper_table is None and c.disturbance == "bias"
    assert c.uncertainty == Uncertainty(payload_kg=0.1) and c.bias == cases.PERSISTENT_BIAS
    assert cases.plant_options(1) == {"disturbance": "none", "bias": Bias(), "uncertainty": Uncertainty()}
    assert inprocess.quad_spec("ismc", 3).quad_plant_config().uam_params.m_link2 == pytest.approx(0.15)
    with pytest.raises(ValueError, match="unknown case 4"):
        cases.case(4)


@pytest.mark.parametrize("kind", ["none", "paper", "bias", "step", "slow"])
def test_a_short_flight_of_every_kind_stays_finite(kind):
    base = PlantConfig(disturbance=kind, bias=dataclasses.replace(cases.PERSISTENT_BIAS, onset_s=1.5, period_s=4.0),
                       uncertainty=Uncertainty(payload_kg=0.1, param_scale=(("m_uav", 1.1),)))
    spec = dataclasses.replace(inprocess.quad_spec("ismc", 1), plant_config=base, duration_us=4_000_000)
    res = inprocess.run(spec)
    assert not res.diverged and np.isfinite(res.q).all()
    assert res.q[-1, 2] > 0.5  # took off towards the first target (1 m up)
    if kind == "step":
        assert res.counters["liftoffs"] >= 1 and res.disturbance_onset_us is not None and 1_500_000 < res.disturbance_onset_us < 4_000_000
    else:
        assert res.disturbance_onset_us is None


def test_odometry_noise_in_process_is_seeded_and_stays_finite():
    def flight(seed):
        return inprocess.run(dataclasses.replace(inprocess.quad_spec("pid", 1), duration_us=1_500_000,
                                                 noise_seed=seed))
    a, b, c, exact = flight(3), flight(3), flight(4), flight(None)
    assert not a.diverged and np.isfinite(a.q).all() and np.isfinite(a.motor).all()
    assert np.array_equal(a.motor, b.motor) and not np.array_equal(a.motor, c.motor)
    assert not np.array_equal(a.motor, exact.motor)


def test_reproduce_hands_a_step_onset_to_the_recovery_index():
    args = _flags(["--disturbance", "step", "--bias-joint", "0.01,0", "--bias-onset", "25"])
    result = reproduce.reproduce("quad", (1,), ("pid",), plant_args=args, echo=lambda *a: None)
    details = result["details"]["table2_case1_no_disturbance/pid"]
    onset = details["disturbance_onset_us"]
    assert 25_000_000 < onset < 27_000_000  # lift-off a moment after the arming tick, plus 25 s
    assert tuple(details["spec"]["plant_config"]["bias"]["joint_nm"]) == (0.01, 0.0)
    ix = result["indices"]["table2_case1_no_disturbance"]["pid"]
    assert 0.0 < ix["recovery_time_s"] < 24.0  # the joint comes back within the phase


def test_odometry_noise_reaches_the_autopilots_state_source_only_when_asked(tmp_path):
    """``uam-sim --noise-seed N`` keeps ODOMETRY exact (HIL_SENSOR and GPS noisy); with
    ``--odometry-noise`` ODOMETRY carries the in-process loop's motion-capture noise, seeded: two
    plants with one seed send the same bytes. ``uam-sitl up`` passes both on to uam-sim."""
    from uam_sitl.contracts.mav import new_mavlink
    from uam_sitl.orchestration import launcher
    from uam_sitl.plant.plant import Plant, PlantConfig
    from uam_sitl.sim import main as sim_main
    from uam_sitl.sim.sim_link import encode_step

    state = Plant(PlantConfig()).state

    def odometry(config):
        server = sim_main.SimServer(config, sim_main.Endpoints(0), Plant(PlantConfig()), link=object())
        raw = encode_step(new_mavlink(1, 1), state, server.setup, with_gps=False)
        msgs = new_mavlink(2, 1).parse_buffer(raw)
        return next(m for m in msgs if m.get_type() == "ODOMETRY")

    exact = odometry(sim_main.SimConfig())
    noisy_sensors = odometry(sim_main.SimConfig(noise_seed=3))
    assert (exact.x, exact.y, exact.z, list(exact.q)) == (noisy_sensors.x, noisy_sensors.y, noisy_sensors.z,
                                                           list(noisy_sensors.q))
    a = odometry(sim_main.SimConfig(noise_seed=3, odometry_noise=True))
    b = odometry(sim_main.SimConfig(noise_seed=3, odometry_noise=True))
    assert (a.x, a.y, a.z) != (exact.x, exact.y, exact.z) and abs(a.x - exact.x) < 0.01
    assert (a.x, a.y, a.z, list(a.q), a.vx) == (b.x, b.y, b.z, list(b.q), b.vx)
    with pytest.raises(ValueError, match="noise_seed"):
        sim_main.SimConfig(odometry_noise=True)
    p = argparse.ArgumentParser()
    launcher.add_arguments(p)
    opts, _ = launcher.options_from_args(p.parse_args(["--noise-seed", "7", "--odometry-noise",
                                                       "--run-dir", str(tmp_path)]))
    sim = launcher.Stack(opts).command("sim", 0)
    assert "--noise-seed=7" in sim and "--odometry-noise" in sim
    args = sim_main.build_parser().parse_args(["--noise-seed", "7", "--odometry-noise"])
    sim_cfg, _plant = sim_main.configure(args)
    assert sim_cfg.noise_seed == 7 and sim_cfg.odometry_noise

"""The Plant: exact rest, ground contact, lift-off, touchdown, motor lag, bad commands, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uam_sitl.contracts.config import ConfigError, load_config
from uam_sitl.model.params import PHYSICAL
from uam_sitl.model.rotors import RotorConfig, command_from_thrust
from uam_sitl.plant.plant import Plant, PlantConfig

pytestmark = pytest.mark.timeout(60)

WEIGHT = PHYSICAL.total_mass * PHYSICAL.g
U_HOVER = float(command_from_thrust(RotorConfig(), WEIGHT / 4))


def _base(state):
    return np.concatenate([state.q[:6], state.dq[:6]])


@pytest.mark.parametrize("model", ["full", "paper"])
def test_at_rest_the_state_is_exactly_stationary(model):
    plant = Plant(PlantConfig(model=model, disturbance="paper"))
    s0 = plant.state
    assert s0.on_ground and s0.time_us == 0 and s0.airborne_since_us is None
    for k in range(1, 301):
        s = plant.step((0.0,) * 4, (0.0, 0.0))
        assert s.time_us == k * 10_000
    for arr in (s.q, s.dq, s.ddq, s.rotor_speed, s.rotor_thrust, s.disturbance):
        assert not np.any(arr)
    assert s.on_ground


def test_thrust_below_weight_stays_on_the_ground_and_never_sinks():
    plant = Plant()
    for _ in range(200):
        s = plant.step((0.95 * U_HOVER,) * 4, (0.0, 0.0))
        assert s.on_ground
        assert not np.any(_base(s))
    assert s.rotor_speed.min() > 0.9 * 0.95 * U_HOVER * RotorConfig().omega_max
    assert plant.counters["liftoffs"] == 0


def test_lifts_off_when_thrust_exceeds_weight():
    plant = Plant()
    for _ in range(50):
        s = plant.step((0.0,) * 4, (0.0, 0.0))
    for _ in range(100):
        s = plant.step((1.05 * U_HOVER,) * 4, (0.0, 0.0))
    assert not s.on_ground
    assert s.q[2] > 0.01 and s.dq[2] > 0
    # lifted off only after the rotors spun up past hover speed (motor lag), and after the idle time
    assert 500_000 < s.airborne_since_us < 1_500_000
    assert plant.counters["liftoffs"] == 1
    # symmetric thrust: straight up, no tilt, arm still hanging
    np.testing.assert_allclose(s.q[[0, 1, 3, 4, 5, 6, 7]], 0.0, atol=1e-12)


def test_arm_moves_while_the_base_is_held_on_the_ground():
    plant = Plant()
    q_arm = []
    for _ in range(100):
        s = plant.step((0.0,) * 4, (0.02, -0.01))
        assert s.on_ground and not np.any(_base(s))
        q_arm.append(s.q[6:8])
    q_arm = np.array(q_arm)
    assert q_arm[:, 0].max() > 0.01 and q_arm[:, 1].min() < -0.01
    np.testing.assert_array_equal(s.joint_torque, [0.02, -0.01])


def test_touchdown_is_inelastic():
    plant = Plant(PlantConfig(initial_q=(0.0, 0.0, 0.5, 0.05, -0.03, 0.2, 0.0, 0.0),
                              initial_dq=(0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)))
    assert not plant.state.on_ground and plant.state.airborne_since_us == 0
    zs = []
    for _ in range(100):
        s = plant.step((0.0,) * 4, (0.0, 0.0))
        zs.append(s.q[2])
    assert min(zs) >= 0.0
    assert s.on_ground and plant.counters["touchdowns"] == 1
    assert s.q[2] == 0.0 and s.q[3] == 0.0 and s.q[4] == 0.0
    assert not np.any(s.dq[:6])
    assert s.q[5] != 0.0 and s.q[0] > 0.0  # yaw and position kept where it landed


def test_motor_lag_is_first_order_with_the_documented_time_constant():
    cfg = RotorConfig()
    plant = Plant(PlantConfig(rotors=cfg))
    s = plant.step((0.5,) * 4, (0.0, 0.0))
    s = plant.step((0.5,) * 4, (0.0, 0.0))  # 0.02 s = tau_motor
    expected = 0.5 * cfg.omega_max * (1.0 - math.exp(-0.02 / cfg.tau_motor))
    np.testing.assert_allclose(s.rotor_speed, expected, rtol=1e-4)  # RK4 at h = tau / 4
    np.testing.assert_allclose(s.rotor_thrust, cfg.kf * s.rotor_speed ** 2)


def test_bad_commands_are_clamped_or_rejected_and_counted():
    plant = Plant()
    plant.step((0.3, 0.3, 0.3, 0.3), (0.0, 0.0))
    s = plant.step((float("nan"), 1.7, -0.2, 0.3), (5.0, float("inf")))
    c = plant.counters
    assert c["motor_nonfinite"] == 1 and c["motor_out_of_range"] == 2
    assert c["joint_torque_clamped"] == 1 and c["joint_nonfinite"] == 1
    np.testing.assert_array_equal(s.joint_torque, [1.0, 0.0])  # clamped; non-finite -> last (0)
    # rotor 1 kept its last command 0.3, rotor 2 went to 1.0, rotor 3 to 0.0
    r = s.rotor_speed
    assert r[1] > r[0] > r[2] and r[0] == pytest.approx(r[3])
    s = plant.step((0.3, 0.3), "garbage")
    assert c["commands_rejected"] == 2
    assert np.all(np.isfinite(s.q)) and s.time_us == 30_000
    np.testing.assert_array_equal(s.joint_torque, [1.0, 0.0])


def test_same_inputs_same_outputs_bit_for_bit():
    rng = np.random.default_rng(7)  # an open-loop flight that stays in the air (most tumble and crash)
    motors = U_HOVER * (1.0 + 0.1 * rng.uniform(-1, 1, size=(300, 4))) + 0.05
    joints = 0.05 * rng.uniform(-1, 1, size=(300, 2))
    runs = []
    for _ in range(2):
        plant = Plant(PlantConfig(disturbance="paper"))
        runs.append([plant.step(m, j) for m, j in zip(motors, joints)])
    assert not runs[0][-1].on_ground
    for a, b in zip(*runs):
        assert a.time_us == b.time_us
        for name in ("q", "dq", "ddq", "rotor_speed", "disturbance"):
            assert np.array_equal(getattr(a, name), getattr(b, name))
    assert np.any(runs[0][-1].disturbance)


def test_disturbance_starts_at_lift_off():
    plant = Plant(PlantConfig(disturbance="paper"))
    for _ in range(30):
        s = plant.step((0.0,) * 4, (0.0, 0.0))
    assert not np.any(s.disturbance)
    while s.on_ground:
        s = plant.step((1.1 * U_HOVER,) * 4, (0.0, 0.0))
    for _ in range(100):
        s = plant.step((U_HOVER,) * 4, (0.0, 0.0))
    assert np.any(s.disturbance)


def test_config_validation_and_toml(tmp_path):
    for kwargs, word in [({"model": "x"}, "model"), ({"params": "x"}, "preset"),
                         ({"disturbance": "x"}, "disturbance"), ({"step_us": 0}, "step_us"),
                         ({"substeps": 0}, "substeps"), ({"joint_torque_limit": -1.0}, "joint_torque_limit"),
                         ({"initial_q": (0.0, 0.0, -1.0, 0, 0, 0, 0, 0)}, "below the ground")]:
        with pytest.raises(ValueError, match=word):
            PlantConfig(**kwargs)
    f = tmp_path / "uam.toml"
    f.write_text('[sim]\nmodel = "paper"\nsubsteps = 2\n[sim.rotors]\ntau_motor = 0.03\n')
    cfg = load_config(f, PlantConfig, "sim")
    assert cfg.model == "paper" and cfg.substeps == 2 and cfg.rotors.tau_motor == 0.03
    f.write_text('[sim]\nsubstep = 2\n')
    with pytest.raises(ConfigError, match="substep"):
        load_config(f, PlantConfig, "sim")


def test_diverging_integration_is_counted_and_the_plant_keeps_going():
    """Gimbal lock (theta -> 90 deg) makes the Euler-angle model singular: counted, last state held."""
    plant = Plant(PlantConfig(initial_q=(0.0, 0.0, 5.0, 0.0, 1.5, 0.0, 0.0, 0.0),
                              initial_dq=(0.0, 0.0, 0.0, 0.5, 2.0, 0.3, 0.0, 0.0)))
    for _ in range(50):
        s = plant.step((0.0,) * 4, (0.0, 0.0))
    assert plant.counters["state_nonfinite"] >= 1
    assert np.all(np.isfinite(s.q)) and np.all(np.isfinite(s.ddq)) and s.time_us == 500_000

"""The plant's fixed-step RK4 against a tight-tolerance solve_ivp reference of the same ZOH inputs."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from benchmarks.bench_plant import record_flight
from uam_sitl.model.dynamics import model_id
from uam_sitl.model.rotors import command_from_thrust, rotor_config_vector
from uam_sitl.plant.plant import PlantConfig, plant_rhs

pytestmark = pytest.mark.timeout(120)

TARGETS = [  # model frame: x, y, z, psi, q1, q2
    (0.0, [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]),
    (0.5, [0.6, -0.4, 1.5, 0.5, 0.4, -0.3]),
    (4.0, [0.0, 0.3, 1.2, -0.3, -0.5, 0.6]),
    (7.0, [0.8, 0.0, 1.0, 0.2, 0.3, 0.2]),
]


@pytest.mark.parametrize("model", ["full", "paper"])
def test_scripted_10s_flight_matches_solve_ivp(model):
    cfg0 = PlantConfig(model=model)
    w_hover = float(command_from_thrust(cfg0.rotors, cfg0.uam_params.total_mass * cfg0.uam_params.g / 4))
    w_hover *= cfg0.rotors.omega_max
    cfg = PlantConfig(model=model, initial_q=(0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                      initial_rotor_speed=(w_hover,) * 4)
    motors, joints, states = record_flight(cfg, TARGETS, 10.0)
    assert len(motors) == 1000
    assert not any(s.on_ground for s in states)
    q = np.array([s.q for s in states])
    # really manoeuvring: metres of travel, tilted, yawing, arm swinging
    assert np.ptp(q[:, 0]) > 0.5 and np.ptp(q[:, 1]) > 0.5 and np.abs(q[:, 3:5]).max() > 0.05
    assert np.ptp(q[:, 5]) > 0.5 and np.ptp(q[:, 6]) > 0.5 and np.ptp(q[:, 7]) > 0.5

    mid, p, rp = model_id(model), cfg.uam_params.model_vector(), rotor_config_vector(cfg.rotors)
    dist = np.zeros(8)
    x = np.concatenate([states[0].q, states[0].dq, states[0].rotor_speed])
    dt = cfg.step_us * 1e-6
    err_pos = err_ang = 0.0
    for k in range(len(motors)):
        w_cmd = motors[k] * cfg.rotors.omega_max
        tau = joints[k].copy()
        sol = solve_ivp(lambda t, y: plant_rhs(mid, y, False, w_cmd, tau, dist, p, rp), (0.0, dt), x,
                        method="DOP853", rtol=1e-11, atol=1e-12)
        assert sol.success
        x = sol.y[:, -1]
        d = np.abs(x[:8] - states[k + 1].q)
        err_pos = max(err_pos, d[:3].max())
        err_ang = max(err_ang, d[3:].max())
    print(f"max error {err_pos:.2e} m, {err_ang:.2e} rad")
    assert err_pos < 1e-4
    assert err_ang < 1e-4

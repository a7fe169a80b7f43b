"""Properties of the models: D symmetric positive definite, planar agreement, energy conservation, API."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from uam_sitl.model.dynamics import RobotModel
from uam_sitl.model.params import PAPER, PHYSICAL, preset

pytestmark = pytest.mark.timeout(120)

MODELS = [("paper", PAPER), ("paper", PHYSICAL), ("full", PAPER), ("full", PHYSICAL)]
IDS = ["paper-paper", "paper-physical", "full-paper", "full-physical"]


@pytest.mark.parametrize("name,params", MODELS, ids=IDS)
def test_mass_matrix_symmetric_positive_definite_over_a_grid(name, params):
    model = RobotModel(name, params)
    angles = np.linspace(-1.4, 1.4, 5)  # |theta| < 90 deg
    joints = np.linspace(-np.pi, np.pi, 5)
    for phi, theta, psi, q1, q2 in itertools.product(angles, angles, [-2.0, 0.0, 2.5], joints, joints):
        D = model.mass_matrix([0.3, -0.2, 1.0, phi, theta, psi, q1, q2])
        assert np.array_equal(D, D.T)
        assert np.linalg.eigvalsh(D).min() > 0.0


@pytest.mark.parametrize("params", [PAPER, PHYSICAL], ids=["paper", "physical"])
def test_paper_and_full_agree_in_planar_motion(params):
    """phi = psi = 0 and no y, roll or yaw motion: the full model reduces to the planar one."""
    paper, full = RobotModel("paper", params), RobotModel("full", params)
    rng = np.random.default_rng(3)
    planar = [0, 2, 4, 6, 7]
    for _ in range(20):
        q = np.zeros(8)
        q[[0, 1, 2]] = rng.uniform(-2, 2, 3)
        q[[4, 6, 7]] = rng.uniform(-1.3, 1.3, 3)
        dq = np.zeros(8)
        dq[planar] = rng.uniform(-3, 3, 5)
        u = np.zeros(8)
        u[planar] = rng.uniform(-2, 2, 5)
        Dp, hp = paper.mass_matrix_and_bias(q, dq)
        Df, hf = full.mass_matrix_and_bias(q, dq)
        np.testing.assert_allclose(Df[np.ix_(planar, planar)], Dp[np.ix_(planar, planar)], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(hf[planar], hp[planar], rtol=1e-12, atol=1e-12)
        a_p, a_f = paper.forward_dynamics(q, dq, u), full.forward_dynamics(q, dq, u)
        np.testing.assert_allclose(a_f, a_p, rtol=1e-9, atol=1e-9)
        assert np.all(np.abs(a_f[[1, 3, 5]]) < 1e-9)


def test_full_model_arm_adds_roll_inertia_and_couples_y_with_roll():
    """Out of plane the models differ (docs/MODEL.md): the hanging arm adds roll inertia in `full`."""
    q = np.zeros(8)
    q[6], q[7] = np.pi / 6, np.pi / 4
    Dp = RobotModel("paper", PHYSICAL).mass_matrix(q)
    Df = RobotModel("full", PHYSICAL).mass_matrix(q)
    assert Df[3, 3] > Dp[3, 3] + 1e-3
    assert Dp[1, 3] == 0.0 and abs(Df[1, 3]) > 1e-3


@pytest.mark.parametrize("name,params", MODELS, ids=IDS)
def test_energy_conserved_while_tumbling_with_no_input(name, params):
    model = RobotModel(name, params)
    x0 = np.zeros(16)
    x0[3:8] = [0.2, -0.1, 0.3, 0.5, -0.4]
    x0[8:16] = [0.5, -0.3, 14.7, 1.0, -0.1, 2.0, 2.0, -2.5]  # thrown up, spinning, arm flailing
    u = np.zeros(8)
    sol = solve_ivp(lambda t, x: model.f(t, x, u), (0.0, 3.0), x0, method="DOP853",
                    rtol=1e-12, atol=1e-12, dense_output=False, t_eval=np.linspace(0, 3, 61))
    assert sol.success
    assert np.abs(sol.y[4]).max() < 1.4  # stayed clear of gimbal lock
    E = np.array([sum(model.energy(x[:8], x[8:])) for x in sol.y.T])
    T = np.array([model.energy(x[:8], x[8:])[0] for x in sol.y.T])
    assert np.abs(sol.y[14:16]).max() > 1.0  # the arm really moved
    drift = np.abs(E - E[0]).max() / T.max()
    assert drift < 1e-9


def test_forward_dynamics_solves_the_equation_of_motion():
    model = RobotModel("full", PHYSICAL)
    rng = np.random.default_rng(11)
    q, dq, u = rng.normal(size=8) * 0.5, rng.normal(size=8), rng.normal(size=8)
    ddq = model.forward_dynamics(q, dq, u)
    D, h = model.mass_matrix_and_bias(q, dq)
    np.testing.assert_allclose(D @ ddq + h, u, rtol=1e-10, atol=1e-12)
    x = np.concatenate([q, dq])
    np.testing.assert_array_equal(model.f(0.0, x, u), np.concatenate([dq, ddq]))


def test_hover_gravity_balance():
    """At rest, level, arm hanging: gravity is M g on z and nothing else."""
    for name in ("paper", "full"):
        model = RobotModel(name, PHYSICAL)
        G = model.gravity(np.zeros(8))
        np.testing.assert_allclose(G, [0, 0, PHYSICAL.total_mass * PHYSICAL.g, 0, 0, 0, 0, 0], atol=1e-15)
        ddq = model.forward_dynamics(np.zeros(8), np.zeros(8), G)
        np.testing.assert_allclose(ddq, 0.0, atol=1e-15)


def test_f_params_override_and_reject_unknown():
    model = RobotModel("full", "physical")
    x = np.zeros(16)
    u = np.zeros(8)
    heavy = model.f(0.0, x, u, {"m_uav": 3.0})
    assert heavy[10] == pytest.approx(-PHYSICAL.g)
    with pytest.raises(TypeError, match="m_uva"):
        model.f(0.0, x, u, {"m_uva": 3.0})
    with pytest.raises(TypeError):
        model.f(0.0, x, u, None, extra=1)


def test_bad_names_and_shapes_fail_clearly():
    with pytest.raises(ValueError, match="known: paper, full"):
        RobotModel("planar")
    with pytest.raises(ValueError, match="known: paper, physical"):
        preset("table1")
    with pytest.raises(ValueError, match=r"shape \(8,\)"):
        RobotModel("paper").mass_matrix(np.zeros(7))

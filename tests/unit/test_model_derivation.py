"""The generated kernels against a fresh sympy derivation, and the derivation against the matrices written out in docs/MODEL.md."""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from uam_sitl.model import derivation
from uam_sitl.model.dynamics import RobotModel
from uam_sitl.model.params import PAPER, PHYSICAL

pytestmark = pytest.mark.timeout(120)


def _random_states(rng, n):
    q = rng.uniform(-1.0, 1.0, size=(n, 8))
    q[:, 4] = rng.uniform(-1.2, 1.2, size=n)  # keep clear of gimbal lock
    dq = rng.uniform(-3.0, 3.0, size=(n, 8))
    return q, dq


@pytest.fixture(scope="module", params=derivation.MODELS)
def fresh(request):
    """A fresh derivation of one model, lambdified (numbers substituted by value, not generated code)."""
    d = derivation.derive(request.param)
    args = list(d["q"]) + list(d["dq"]) + [d["P"][n] for n in d["P"]]
    f = sp.lambdify(args, [d["D"], d["C"], d["G"], d["T"], d["V"]], modules="numpy", cse=True)
    return request.param, f


@pytest.mark.parametrize("params", [PAPER, PHYSICAL], ids=["paper", "physical"])
def test_generated_code_matches_fresh_derivation(fresh, params):
    name, f = fresh
    model = RobotModel(name, params)
    rng = np.random.default_rng(1234)
    qs, dqs = _random_states(rng, 8)
    for q, dq in zip(qs, dqs):
        D, C, G, T, V = f(*q, *dq, *params.model_vector())
        np.testing.assert_allclose(model.mass_matrix(q), np.array(D, dtype=float), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(model.coriolis(q, dq), np.array(C, dtype=float).ravel(), rtol=1e-11, atol=1e-12)
        np.testing.assert_allclose(model.gravity(q), np.array(G, dtype=float).ravel(), rtol=1e-12, atol=1e-14)
        Tm, Vm = model.energy(q, dq)
        assert Tm == pytest.approx(float(T), rel=1e-12)
        assert Vm == pytest.approx(float(V), rel=1e-12, abs=1e-14)
        Dm, hm = model.mass_matrix_and_bias(q, dq)
        np.testing.assert_allclose(Dm, model.mass_matrix(q), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(hm, model.coriolis(q, dq) + model.gravity(q), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(model.bias(q, dq), hm, rtol=1e-13, atol=1e-13)


def _notes_terms(q, dq, p):
    """D, C, G of the consistent planar model, written out from docs/MODEL.md, "The planar model's matrices" (not from the derivation)."""
    m0, m1, m2, c, b, l1 = p.m_uav, p.m_link1, p.m_link2, p.c, p.b, p.l1
    g = p.g
    phi, theta, _psi, q1, q2 = q[3], q[4], q[5], q[6], q[7]
    dphi, dtheta, dpsi, dq1, dq2 = dq[3:8]
    a1, a2 = q1 - theta, q1 + q2 - theta
    da1, da2 = dq1 - dtheta, dq1 + dq2 - dtheta
    M = m0 + m1 + m2
    k = m1 * c + m2 * l1
    X = k * np.cos(a1) + m2 * b * np.cos(a2)
    Z = k * np.sin(a1) + m2 * b * np.sin(a2)
    A11 = p.I_link1 + p.I_link2 + m1 * c**2 + m2 * (l1**2 + b**2 + 2 * l1 * b * np.cos(q2))
    A12 = p.I_link2 + m2 * b**2 + m2 * l1 * b * np.cos(q2)
    A22 = p.I_link2 + m2 * b**2
    sf, cf, st, ct = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    W = np.array([[1, 0, -st], [0, cf, sf * ct], [0, -sf, cf * ct]])
    dW = np.array([[0, 0, -ct * dtheta],
                   [0, -sf * dphi, cf * ct * dphi - sf * st * dtheta],
                   [0, -cf * dphi, -sf * ct * dphi - cf * st * dtheta]])
    J = np.diag([p.Ix, p.Iy, p.Iz])
    D = np.zeros((8, 8))
    D[0, 0] = D[1, 1] = D[2, 2] = M
    D[0, 4], D[0, 6], D[0, 7] = -X, X, m2 * b * np.cos(a2)
    D[2, 4], D[2, 6], D[2, 7] = -Z, Z, m2 * b * np.sin(a2)
    D[3:6, 3:6] = W.T @ J @ W
    D[4, 4] += A11
    D[4, 6], D[4, 7] = -A11, -A12
    D[6, 6], D[6, 7], D[7, 7] = A11, A12, A22
    D = np.triu(D) + np.triu(D, 1).T
    w = W @ dq[3:6]
    C = np.zeros(8)
    C[0] = -k * np.sin(a1) * da1**2 - m2 * b * np.sin(a2) * da2**2
    C[2] = k * np.cos(a1) * da1**2 + m2 * b * np.cos(a2) * da2**2
    s = m2 * l1 * b * np.sin(q2) * dq2 * (2 * da1 + dq2)
    C[3:6] = W.T @ (J @ dW @ dq[3:6] + np.cross(w, J @ w)) + np.array([0.0, s, 0.0])
    C[6] = -s
    C[7] = m2 * l1 * b * np.sin(q2) * da1**2
    G = np.zeros(8)
    G[2] = M * g
    G[4] = -g * (k * np.sin(a1) + m2 * b * np.sin(a2))
    G[6] = -G[4]
    G[7] = m2 * g * b * np.sin(a2)
    return D, C, G


@pytest.mark.parametrize("params", [PAPER, PHYSICAL], ids=["paper", "physical"])
def test_paper_model_has_the_entries_of_model_notes(params):
    model = RobotModel("paper", params)
    qs, dqs = _random_states(np.random.default_rng(7), 20)
    for q, dq in zip(qs, dqs):
        D, C, G = _notes_terms(q, dq, params)
        np.testing.assert_allclose(model.mass_matrix(q), D, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(model.coriolis(q, dq), C, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(model.gravity(q), G, rtol=1e-12, atol=1e-14)


def test_hover_inverse_mass_diagonal_of_paper_preset():
    Dinv = np.linalg.inv(RobotModel("paper", PAPER).mass_matrix(np.zeros(8)))
    # docs/MODEL.md: diag(D^-1) ~ [0.58, 0.58, 0.58, 417, 417, 21.8, 631, 609]. The x entry is 0.606
    # by the notes' own D (the arm couples x with theta and q), 1/M = 0.578 for y and z.
    expected = [0.606, 0.578, 0.578, 417, 417, 21.8, 631, 609]
    np.testing.assert_allclose(np.diag(Dinv), expected, rtol=2e-3)

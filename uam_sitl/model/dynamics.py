"""The UAM's rigid-body dynamics D(q) q'' + C(q, q') + G(q) = u behind one interface, both models.

Frames and units (docs/MODEL.md, uam_sitl/contracts/frames.py): model frame world NWU z-up, body FLU, ZYX Euler;
q = [x, y, z, phi, theta, psi, q1, q2] (m, rad), q' their time derivatives (Euler-angle rates, not
body rates). Generalised forces u: world force [Fx, Fy, Fz] (N) on x, y, z; u_E = W^T tau_body
(N m) on the Euler angles, with omega_body = W(phi, theta) [phi', theta', psi']; joint motor torques
(N m) on q1, q2.

The terms come from the sympy derivation (derivation.py) as generated closed-form numba kernels
(_generated.py). The plain-Python ``RobotModel`` methods each make one compiled call (about 1-3 us);
the numba functions below (``mass_and_bias``, ``forward_dynamics_kernel``, ``solve_spd``) are for other
compiled code such as the plant's integrator.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import _generated as gen
from .params import MODEL_PARAM_NAMES, UAMParams, preset

MODEL_IDS = {"paper": 0, "full": 1}
N_DOF = 8


@njit(cache=True)
def mass_and_bias(model_id, q, dq, p):
    """(D (8x8), C + G (8,)) of model ``model_id`` (0 paper, 1 full)."""
    if model_id == 0:
        return gen.paper_mass_and_bias(q, dq, p)
    return gen.full_mass_and_bias(q, dq, p)


@njit(cache=True)
def solve_spd(A, b):
    """x with A x = b for a symmetric positive definite A (Cholesky, no pivoting; A is not modified)."""
    n = b.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if s <= 0.0:
            # not positive definite (gimbal lock at theta = +-90 deg): signal with NaN
            out = np.empty(n)
            out[:] = np.nan
            return out
        ljj = np.sqrt(s)
        L[j, j] = ljj
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / ljj
    y = np.empty(n)
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
    return x


@njit(cache=True)
def forward_dynamics_kernel(model_id, q, dq, u, p):
    """q'' = D^-1 (u - C - G) (8,)."""
    D, h = mass_and_bias(model_id, q, dq, p)
    return solve_spd(D, u - h)


@njit(cache=True)
def _coriolis(model_id, q, dq, p):
    if model_id == 0:
        return gen.paper_coriolis(q, dq, p)
    return gen.full_coriolis(q, dq, p)


@njit(cache=True)
def _gravity(model_id, q, p):
    if model_id == 0:
        return gen.paper_gravity(q, p)
    return gen.full_gravity(q, p)


@njit(cache=True)
def _mass_matrix(model_id, q, p):
    if model_id == 0:
        return gen.paper_mass_matrix(q, p)
    return gen.full_mass_matrix(q, p)


@njit(cache=True)
def _bias(model_id, q, dq, p):
    if model_id == 0:
        return gen.paper_bias(q, dq, p)
    return gen.full_bias(q, dq, p)


@njit(cache=True)
def _energy(model_id, q, dq, p):
    if model_id == 0:
        return gen.paper_energy(q, dq, p)
    return gen.full_energy(q, dq, p)


def model_id(name: str) -> int:
    """Kernel id of a model name ("paper" -> 0, "full" -> 1); unknown names raise ValueError."""
    try:
        return MODEL_IDS[name]
    except KeyError:
        raise ValueError(f"unknown model {name!r}; known: {', '.join(MODEL_IDS)}") from None


def _vec(v, n: int, what: str) -> np.ndarray:
    a = np.ascontiguousarray(v, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"{what}: expected shape ({n},), got {a.shape}")
    return a


class RobotModel:
    """One of the two models ("paper" planar | "full" 3-D) with one parameter set.

    All methods are pure: arrays in (q, dq: (8,), model frame), arrays out; nothing is cached
    between calls. ``params`` is a UAMParams or a preset name ("paper" | "physical").
    """

    def __init__(self, name: str = "full", params: UAMParams | str = "physical"):
        self.name = name
        self.id = model_id(name)
        self.params = preset(params) if isinstance(params, str) else params
        if not isinstance(self.params, UAMParams):
            raise TypeError(f"params must be a UAMParams or a preset name, got {type(params).__name__}")
        self.p = self.params.model_vector()

    def __repr__(self) -> str:
        return f"RobotModel({self.name!r}, {self.params!r})"

    def mass_matrix(self, q) -> np.ndarray:
        """D(q), (8, 8), symmetric positive definite for |theta| < 90 deg (kg, kg m, kg m^2)."""
        return _mass_matrix(self.id, _vec(q, N_DOF, "q"), self.p)

    def coriolis(self, q, dq) -> np.ndarray:
        """C(q, dq) (8,): Coriolis, centrifugal and gyroscopic generalised forces (N, N m)."""
        return _coriolis(self.id, _vec(q, N_DOF, "q"), _vec(dq, N_DOF, "dq"), self.p)

    def gravity(self, q) -> np.ndarray:
        """G(q) = dV/dq (8,) (N, N m)."""
        return _gravity(self.id, _vec(q, N_DOF, "q"), self.p)

    def bias(self, q, dq) -> np.ndarray:
        """C(q, dq) + G(q) (8,)."""
        return _bias(self.id, _vec(q, N_DOF, "q"), _vec(dq, N_DOF, "dq"), self.p)

    def mass_matrix_and_bias(self, q, dq) -> tuple[np.ndarray, np.ndarray]:
        """(D(q), C(q, dq) + G(q)) in one compiled call: what a computed-torque controller needs each tick."""
        return gen_mass_and_bias_fast(self.id, q, dq, self.p)

    def energy(self, q, dq) -> tuple[float, float]:
        """(kinetic, potential) energy in J; potential V = g sum(m_i z_i) over the body and the two
        link centres (world z, zero at z = 0)."""
        T, V = _energy(self.id, _vec(q, N_DOF, "q"), _vec(dq, N_DOF, "dq"), self.p)
        return float(T), float(V)

    def forward_dynamics(self, q, dq, u) -> np.ndarray:
        """q'' = D^-1 (u - C - G) for generalised forces u (8,) (see module docstring)."""
        return forward_dynamics_kernel(self.id, _vec(q, N_DOF, "q"), _vec(dq, N_DOF, "dq"),
                                       _vec(u, N_DOF, "u"), self.p)

    def f(self, t, x, u, params=None) -> np.ndarray:
        """python-control style state derivative: x = [q, dq] (16,), u generalised forces (8,).

        ``t`` is unused (time-invariant). ``params`` may override UAMParams fields by name for this
        call (e.g. ``{"m_uav": 1.6}``); an unknown name raises TypeError.
        """
        x = _vec(x, 2 * N_DOF, "x")
        p = self.p
        if params:
            known = set(MODEL_PARAM_NAMES) | {"d"}
            unknown = sorted(set(params) - known)
            if unknown:
                raise TypeError(f"RobotModel.f: unknown parameter(s) {', '.join(unknown)}; "
                                f"known: {', '.join(sorted(known))}")
            import dataclasses
            p = dataclasses.replace(self.params, **params).model_vector()
        ddq = forward_dynamics_kernel(self.id, x[:N_DOF].copy(), x[N_DOF:].copy(), _vec(u, N_DOF, "u"), p)
        return np.concatenate((x[N_DOF:], ddq))


def gen_mass_and_bias_fast(mid: int, q, dq, p):
    """``mass_and_bias`` with the input conversion inlined (hot path of the controllers)."""
    if not (isinstance(q, np.ndarray) and q.dtype == np.float64 and q.shape == (N_DOF,)):
        q = _vec(q, N_DOF, "q")
    if not (isinstance(dq, np.ndarray) and dq.dtype == np.float64 and dq.shape == (N_DOF,)):
        dq = _vec(dq, N_DOF, "dq")
    return mass_and_bias(mid, q, dq, p)

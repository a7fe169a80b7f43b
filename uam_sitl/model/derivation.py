"""Symbolic Euler-Lagrange derivation of the UAM's two models, and the code generator.

Coordinates (model frame, docs/MODEL.md): world NWU z-up, body FLU, ZYX Euler angles,
R = Rz(psi) Ry(theta) Rx(phi) body -> world; q = [x, y, z, phi, theta, psi, q1, q2],
body angular velocity omega_b = W(phi, theta) [phi', theta', psi'].

Both models start from the kinetic energy T(q, q') and the potential energy V(q):

    D(q)   = d^2 T / dq' dq'                        (mass matrix; T = 1/2 q'^T D q')
    C(q,q') = (d(D q')/dq) q' - dT/dq                 (Coriolis + centrifugal + gyroscopic)
    G(q)   = dV/dq
    D q'' + C + G = u                                (d/dt dT/dq' - dT/dq + dV/dq = u)

``paper``: the paper's planar model with its typos fixed (docs/MODEL.md): the link centres move in
    the world x-z plane whatever the roll and yaw, at angles a1 = q1 - theta, a2 = q1 + q2 - theta
    from the world vertical; link rotational energy 1/2 I_link a'^2.
``full``: 3-D multibody. The arm hangs from the body origin in the body x-z plane, joints about body
    y: link centre p_i = p + R r_i(q1, q2), with r_1 = [c s1, 0, -c c1], r_2 = [l1 s1 + b s12, 0,
    -l1 c1 - b c12] (body FLU); link frame R_i = R Ry(-q1[-q2]), angular velocity in the link frame
    Ry(q1[+q2]) omega_b - (q1'[+q2']) e_y, inertia diag(I_link, I_link, I_link_axial) (rod along its
    axis). In planar motion (phi = psi = 0, y' = phi' = psi' = 0) it reduces to ``paper``.

``python -m uam_sitl.model.derivation`` writes ``_generated.py`` beside this file: closed-form code
from sympy ``cse`` (no ``simplify``), as numba ``@njit(cache=True)`` kernels
``<model>_mass_matrix(q, p)``, ``<model>_bias(q, dq, p)`` (C + G), ``<model>_mass_and_bias(q, dq, p)``,
``<model>_energy(q, dq, p) -> (T, V)`` with ``p = UAMParams.model_vector()``.
"""

from __future__ import annotations

import argparse
import functools
import time
from pathlib import Path

import sympy as sp

from .params import MODEL_PARAM_NAMES

MODELS = ("paper", "full")
GENERATED_PATH = Path(__file__).with_name("_generated.py")

Q_NAMES = ("x", "y", "z", "phi", "theta", "psi", "q1", "q2")


def symbols():
    """(q, dq, P): sympy symbols for the coordinates, their rates and the parameters (by name)."""
    q = sp.Matrix(sp.symbols(" ".join(Q_NAMES), real=True))
    dq = sp.Matrix(sp.symbols(" ".join("d" + n for n in Q_NAMES), real=True))
    P = {n: sp.Symbol(n, positive=True) for n in MODEL_PARAM_NAMES}
    return q, dq, P


def _rx(a):
    return sp.Matrix([[1, 0, 0], [0, sp.cos(a), -sp.sin(a)], [0, sp.sin(a), sp.cos(a)]])


def _ry(a):
    return sp.Matrix([[sp.cos(a), 0, sp.sin(a)], [0, 1, 0], [-sp.sin(a), 0, sp.cos(a)]])


def _rz(a):
    return sp.Matrix([[sp.cos(a), -sp.sin(a), 0], [sp.sin(a), sp.cos(a), 0], [0, 0, 1]])


def euler_rate_matrix(phi, theta):
    """W with omega_body = W [phi', theta', psi'] (ZYX)."""
    return sp.Matrix([[1, 0, -sp.sin(theta)],
                      [0, sp.cos(phi), sp.sin(phi) * sp.cos(theta)],
                      [0, -sp.sin(phi), sp.cos(phi) * sp.cos(theta)]])


def _velocity(pos: sp.Matrix, q: sp.Matrix, dq: sp.Matrix) -> sp.Matrix:
    """d pos / dt = (d pos / dq) q'."""
    return pos.jacobian(q) * dq


def energies(model: str):
    """(T, V, q, dq, P): kinetic and potential energy of ``model`` ("paper" | "full")."""
    q, dq, P = symbols()
    x, y, z, phi, theta, psi, q1, q2 = q
    m0, m1, m2 = P["m_uav"], P["m_link1"], P["m_link2"]
    c, b, l1, g = P["c"], P["b"], P["l1"], P["g"]
    J = sp.diag(P["Ix"], P["Iy"], P["Iz"])
    p = sp.Matrix([x, y, z])
    W = euler_rate_matrix(phi, theta)
    w = W * dq[3:6, 0]
    T_body = m0 * (dq[0:3, 0].T * dq[0:3, 0])[0] / 2 + (w.T * J * w)[0] / 2
    if model == "paper":
        a1 = q1 - theta
        a2 = q1 + q2 - theta
        p1 = p + sp.Matrix([c * sp.sin(a1), 0, -c * sp.cos(a1)])
        p2 = p + sp.Matrix([l1 * sp.sin(a1) + b * sp.sin(a2), 0, -l1 * sp.cos(a1) - b * sp.cos(a2)])
        da1 = dq[6] - dq[4]
        da2 = dq[6] + dq[7] - dq[4]
        T_rot = P["I_link1"] * da1 ** 2 / 2 + P["I_link2"] * da2 ** 2 / 2
    elif model == "full":
        R = _rz(psi) * _ry(theta) * _rx(phi)
        r1 = sp.Matrix([c * sp.sin(q1), 0, -c * sp.cos(q1)])
        r2 = sp.Matrix([l1 * sp.sin(q1) + b * sp.sin(q1 + q2), 0,
                        -l1 * sp.cos(q1) - b * sp.cos(q1 + q2)])
        p1 = p + R * r1
        p2 = p + R * r2
        ey = sp.Matrix([0, 1, 0])
        w1 = _ry(q1) * w - dq[6] * ey
        w2 = _ry(q1 + q2) * w - (dq[6] + dq[7]) * ey
        J1 = sp.diag(P["I_link1"], P["I_link1"], P["I_link1_axial"])
        J2 = sp.diag(P["I_link2"], P["I_link2"], P["I_link2_axial"])
        T_rot = (w1.T * J1 * w1)[0] / 2 + (w2.T * J2 * w2)[0] / 2
    else:
        raise ValueError(f"unknown model {model!r}; known: {', '.join(MODELS)}")
    v1 = _velocity(p1, q, dq)
    v2 = _velocity(p2, q, dq)
    T = T_body + m1 * (v1.T * v1)[0] / 2 + m2 * (v2.T * v2)[0] / 2 + T_rot
    V = g * (m0 * z + m1 * p1[2] + m2 * p2[2])
    return T, V, q, dq, P


@functools.lru_cache(maxsize=None)
def derive(model: str):
    """Euler-Lagrange terms of ``model``: dict with D (8x8), C (8), G (8), T, V and the symbols.

    Cached per process (the full model takes some seconds).
    """
    T, V, q, dq, P = energies(model)
    D = sp.hessian(T, list(dq))
    h = D * dq
    C = h.jacobian(q) * dq - sp.Matrix([sp.diff(T, qi) for qi in q])
    G = sp.Matrix([sp.diff(V, qi) for qi in q])
    return {"D": D, "C": C, "G": G, "T": T, "V": V, "q": q, "dq": dq, "P": P}


# ----------------------------------------------------------------------------- code generation

def _printer():
    from sympy.printing.pycode import PythonCodePrinter
    return PythonCodePrinter({"fully_qualified_modules": True, "standard": "python3"})


def _prologue(q, dq, P, use_dq: bool) -> list[str]:
    lines = [f"    {n} = q[{i}]" for i, n in enumerate(Q_NAMES)]
    if use_dq:
        lines += [f"    d{n} = dq[{i}]" for i, n in enumerate(Q_NAMES)]
    lines += [f"    {n} = p[{i}]" for i, n in enumerate(MODEL_PARAM_NAMES)]
    return lines


def _emit(name: str, args: str, exprs: list, outputs: list[str], use_dq: bool, q, dq, P,
          doc: str) -> str:
    """One njit function computing ``exprs`` (flat list) into the named outputs (code lines)."""
    pr = _printer()
    repl, reduced = sp.cse(exprs, symbols=sp.numbered_symbols("t_"), optimizations="basic")
    body = [f"@njit(cache=True, fastmath=False)", f"def {name}({args}):", f'    """{doc}"""']
    body += _prologue(q, dq, P, use_dq)
    for s, e in repl:
        body.append(f"    {s} = {pr.doprint(e)}")
    body += [line.format(*[pr.doprint(e) for e in reduced]) if "{" in line else line for line in outputs]
    return "\n".join(body) + "\n"


def _matrix_outputs(var: str, n: int, start: int, symmetric: bool) -> tuple[list[str], list[tuple[int, int]]]:
    lines = [f"    {var} = np.empty(({n}, {n}))"]
    idx = []
    k = start
    for i in range(n):
        for j in range(i if symmetric else 0, n):
            idx.append((i, j))
            if symmetric and i != j:
                lines.append(f"    {var}[{i}, {j}] = {var}[{j}, {i}] = {{{k}}}")
            else:
                lines.append(f"    {var}[{i}, {j}] = {{{k}}}")
            k += 1
    return lines, idx


def _vector_outputs(var: str, n: int, start: int) -> list[str]:
    return [f"    {var} = np.empty({n})"] + [f"    {var}[{i}] = {{{start + i}}}" for i in range(n)]


def generate_model_code(model: str) -> str:
    """Source of the four kernels of ``model``."""
    d = derive(model)
    q, dq, P = d["q"], d["dq"], d["P"]
    D, C, G = d["D"], d["C"], d["G"]
    n = 8
    upper = [D[i, j] for i in range(n) for j in range(i, n)]
    bias = [C[i] + G[i] for i in range(n)]
    chunks = []
    lines, _ = _matrix_outputs("D", n, 0, True)
    chunks.append(_emit(f"{model}_mass_matrix", "q, p", upper, lines + ["    return D"], False, q, dq, P,
                        "Mass matrix D(q) (8x8, symmetric)."))
    lines = _vector_outputs("h", n, 0)
    chunks.append(_emit(f"{model}_bias", "q, dq, p", bias, lines + ["    return h"], True, q, dq, P,
                        "Bias C(q, dq) + G(q) (8,)."))
    lines = _vector_outputs("C", n, 0)
    chunks.append(_emit(f"{model}_coriolis", "q, dq, p", list(C), lines + ["    return C"], True, q, dq, P,
                        "Coriolis/centrifugal/gyroscopic C(q, dq) (8,)."))
    lines = _vector_outputs("G", n, 0)
    chunks.append(_emit(f"{model}_gravity", "q, p", list(G), lines + ["    return G"], False, q, dq, P,
                        "Gravity G(q) (8,)."))
    mlines, _ = _matrix_outputs("D", n, 0, True)
    hlines = _vector_outputs("h", n, len(upper))
    chunks.append(_emit(f"{model}_mass_and_bias", "q, dq, p", upper + bias,
                        mlines + hlines + ["    return D, h"], True, q, dq, P,
                        "(D(q), C(q, dq) + G(q)) in one evaluation."))
    chunks.append(_emit(f"{model}_energy", "q, dq, p", [d["T"], d["V"]],
                        ["    return {0}, {1}"], True, q, dq, P,
                        "(kinetic, potential) energy, J."))
    return "\n\n".join(chunks)


HEADER = '''"""GENERATED by ``python -m uam_sitl.model.derivation`` -- do not edit by hand.

Closed-form Euler-Lagrange terms of the UAM models (see derivation.py for the derivation, frames
and units): q, dq are the 8 generalised coordinates / rates (model frame, NWU z-up, ZYX Euler),
p = UAMParams.model_vector() in the order MODEL_PARAM_NAMES = {names}.
"""
# flake8: noqa
# fmt: off
import math

import numpy as np
from numba import njit

PARAM_NAMES = {names}

'''


def generate() -> str:
    """The full text of ``_generated.py``."""
    parts = [HEADER.format(names=repr(MODEL_PARAM_NAMES))]
    for model in MODELS:
        parts.append(f"# {'-' * 70} model: {model}\n\n")
        parts.append(generate_model_code(model))
        parts.append("\n\n")
    return "".join(parts).rstrip() + "\n"


def clear_numba_cache() -> int:
    """Delete the numba cache files of uam_sitl (returns how many).

    numba invalidates a cached function only when its own source file changes, not when a function
    it calls does: the plant's and dynamics' kernels inline the generated code, so a regenerated
    ``_generated.py`` must not meet their old cache entries.
    """
    pkg = Path(__file__).resolve().parents[1]
    n = 0
    for cache_dir in pkg.rglob("__pycache__"):
        for pattern in ("*.nbi", "*.nbc"):
            for f in cache_dir.glob(pattern):
                f.unlink(missing_ok=True)
                n += 1
    return n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="Regenerate uam_sitl/model/_generated.py from the sympy derivation.")
    ap.add_argument("--out", type=Path, default=GENERATED_PATH, help="output file (default: %(default)s)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    text = generate()
    old = args.out.read_text() if args.out.exists() else None
    if text != old:
        args.out.write_text(text)
        n = clear_numba_cache() if args.out == GENERATED_PATH else 0
        print(f"wrote {args.out} ({len(text.splitlines())} lines) in {time.perf_counter() - t0:.1f} s; "
              f"cleared {n} numba cache files")
    else:
        print(f"{args.out} is up to date ({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

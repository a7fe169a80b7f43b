"""Frame conventions, and the one place where the model's frame meets MAVLink's NED.

Model frame (the paper's, docs/MODEL.md): world x north, y west, z up (NWU, right-handed); body x
forward, y left, z up (FLU); ZYX Euler angles with R = Rz(psi) Ry(theta) Rx(phi) mapping body to world.
Generalised coordinates theta_vec = [x, y, z, phi, theta, psi, q1, q2].

MAVLink side: world NED, body FRD. With T = diag(1, -1, -1): R_ned_frd = T R_nwu_flu T, which
gives phi_ned = phi, theta_ned = -theta, psi_ned = -psi, and for vectors v_ned = T v_nwu, body
rates omega_frd = T omega_flu. The vehicle and its arm are symmetric under y -> -y, so a scenario
flown in NED (x 1 m, y 1 m, up 1 m, yaw +pi/6 in NED) is the exact mirror image of the paper's.
"""

from __future__ import annotations

import math

import numpy as np

_T = np.array([1.0, -1.0, -1.0])


def vec_ned_from_model(v) -> np.ndarray:
    """World vector (position, velocity, acceleration, force) NWU -> NED (also body FLU -> FRD)."""
    return np.asarray(v, dtype=float) * _T


def ned_from_model_floats(x: float, y: float, z: float) -> tuple[float, float, float]:
    """:func:`vec_ned_from_model` of one vector given as three Python floats, as a tuple: the same
    products by T (so the same bits, NaN included), at a fraction of a numpy call's cost."""
    return (x * 1.0, y * -1.0, z * -1.0)


def vec_model_from_ned(v) -> np.ndarray:
    """World vector NED -> NWU (also body FRD -> FLU). T is its own inverse."""
    return np.asarray(v, dtype=float) * _T


def euler_ned_from_model(euler) -> np.ndarray:
    """[phi, theta, psi] of R_nwu_flu -> [roll, pitch, yaw] of R_ned_frd (radians)."""
    phi, theta, psi = euler
    return np.array([phi, -theta, -psi], dtype=float)


def yaw_ned_from_model(psi):
    """The NED yaw of model yaw ``psi`` (rad; a number or an array of them): -psi, the third entry
    of :func:`euler_ned_from_model` (roll and pitch do not change yaw's sign)."""
    return -psi


def euler_model_from_ned(euler) -> np.ndarray:
    """[roll, pitch, yaw] NED/FRD -> [phi, theta, psi] NWU/FLU (radians)."""
    roll, pitch, yaw = euler
    return np.array([roll, -pitch, -yaw], dtype=float)


def wrap_pi(angle: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def rotation_zyx(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rz(psi) Ry(theta) Rx(phi): body -> world, 3x3."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array([
        [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
        [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
        [-st, ct * sf, ct * cf],
    ])


def quaternion_from_euler(phi: float, theta: float, psi: float) -> np.ndarray:
    """Unit quaternion [w, x, y, z] of R = Rz(psi) Ry(theta) Rx(phi) (Hamilton, body -> world)."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def euler_from_quaternion(q) -> np.ndarray:
    """[phi, theta, psi] (ZYX) of the unit quaternion [w, x, y, z]."""
    w, x, y, z = (float(c) for c in q)
    return np.array(euler_from_quaternion_floats(w, x, y, z))


def euler_from_quaternion_floats(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """:func:`euler_from_quaternion` of a quaternion given as four Python floats, as a tuple (rad)."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    phi = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    psi = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return phi, theta, psi


def euler_rates_to_body_rates_matrix(phi: float, theta: float) -> np.ndarray:
    """W with omega_body = W [phi_dot, theta_dot, psi_dot] (docs/MODEL.md)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    return np.array([[1.0, 0.0, -st], [0.0, cf, sf * ct], [0.0, -sf, cf * ct]])

"""Control allocation: total thrust + body moments -> four motor commands 0..1 (PX4 quad-X order).

The rotor geometry and the thrust curve are the plant's (``uam_sitl.model.rotors``), used with the
autopilot's own rotor configuration: ``wrench = A @ f`` maps the rotor thrusts f (N, order 1 FR,
2 RL, 3 FL, 4 RR) to [T (N, along body z), tau_x, tau_y, tau_z (N m, body FLU)].

Priorities when the rotors cannot give everything (each rotor thrust in [0, f_max]):
1. roll/pitch moments: scaled down together (direction kept) only if they alone do not fit;
2. total thrust: moved to the nearest value that leaves room for the roll/pitch part (and for some
   fraction of the yaw moment, when yaw can help: it never costs thrust);
3. yaw moment: scaled down to what is left.
Rotor bounds may differ per rotor (the lag-compensated cascade passes what each rotor can reach in
one step).
``allocate`` reports what it had to give up (``Allocation.saturated``) so the controllers can stop
integrating (anti-windup).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from uam_sitl.contracts.linalg import inverse, matvec


@dataclass(frozen=True)
class Allocation:
    """Result of one allocation.

    commands: (4,) motor commands 0..1, PX4 order. thrusts: (4,) rotor thrusts (N) they stand for.
    wrench: (4,) [T, tau_x, tau_y, tau_z] actually produced (N, N m). saturated: (4,) bool per wrench
    component: True where it was reduced (roll/pitch both flagged together).
    """

    commands: np.ndarray
    thrusts: np.ndarray
    wrench: np.ndarray
    saturated: np.ndarray


N_YAW_FRACTIONS = 21  # yaw fractions k = 0, 0.05, ..., 1 tried when the thrust has to be limited


@njit(cache=True)
def _allocate_kernel(B, T, tx, ty, tz, lo, hi):
    f = np.empty(4)
    sat = np.zeros(4, dtype=np.bool_)
    fits = True
    for i in range(4):
        f[i] = B[i, 0] * T + B[i, 1] * tx + B[i, 2] * ty + B[i, 3] * tz
        if f[i] < lo[i] or f[i] > hi[i]:
            fits = False
    if fits:  # everything fits: the exact inverse
        return f, sat
    b_t = B[:, 0]
    f_rp = B[:, 1] * tx + B[:, 2] * ty
    # roll/pitch: the largest fraction k of them for which some thrust fits every rotor:
    # for every pair (i, j): (lo_i - k f_i) / b_i <= (hi_j - k f_j) / b_j
    k = 1.0
    for i in range(4):
        for j in range(4):
            room = hi[j] / b_t[j] - lo[i] / b_t[i]
            need = f_rp[j] / b_t[j] - f_rp[i] / b_t[i]
            if need > 1e-15:
                if k * need > room:
                    k = max(0.0, room / need)
            elif room < 0.0:
                k = 0.0
    if k < 1.0:
        f_rp = f_rp * k
        sat[1] = True
        sat[2] = True
    # thrust (before yaw): the nearest value to T for which some fraction ky in [0, 1] of the yaw
    # moment fits as well (ky = 0 always tried): yaw may help, it never costs thrust
    f_y = B[:, 3] * tz
    best = math.nan
    t_lo0 = -math.inf
    t_hi0 = math.inf
    for m in range(N_YAW_FRACTIONS):
        ky = m / (N_YAW_FRACTIONS - 1)
        t_lo = -math.inf
        t_hi = math.inf
        for i in range(4):
            t_lo = max(t_lo, (lo[i] - f_rp[i] - ky * f_y[i]) / b_t[i])
            t_hi = min(t_hi, (hi[i] - f_rp[i] - ky * f_y[i]) / b_t[i])
        if m == 0:
            t_lo0, t_hi0 = t_lo, t_hi
        if t_hi >= t_lo:
            c = min(max(T, t_lo), t_hi)
            if math.isnan(best) or abs(c - T) < abs(best - T):
                best = c
    Tc = 0.5 * (t_lo0 + t_hi0) if math.isnan(best) else best  # nothing fits: split, clip below
    if abs(Tc - T) > 1e-9 * max(1.0, abs(T)):
        sat[0] = True
    f = f_rp + b_t * Tc
    # yaw: the largest fraction ky in [0, 1] of it that fits with that thrust
    ky = 1.0
    for i in range(4):
        if f_y[i] > 0.0:
            ky = min(ky, (hi[i] - f[i]) / f_y[i])
        elif f_y[i] < 0.0:
            ky = min(ky, (lo[i] - f[i]) / f_y[i])
    ky = max(0.0, ky)
    if ky < 1.0 - 1e-12:
        sat[3] = True
    for i in range(4):
        f[i] = min(max(f[i] + ky * f_y[i], lo[i]), hi[i])
    return f, sat


def allocate_thrusts(B: np.ndarray, wrench, f_max, f_min=0.0) -> tuple[np.ndarray, np.ndarray]:
    """Rotor thrusts (4,) within [f_min, f_max] (N; scalars or per-rotor arrays) for ``wrench`` =
    [T, tau_x, tau_y, tau_z] with the priorities of the module docstring, and the saturation flags
    (4,) of [T, tau_x, tau_y, tau_z]. ``B`` = inverse of the wrench matrix (pure function; one
    compiled kernel)."""
    T, tx, ty, tz = (float(w) for w in wrench)
    lo = np.ascontiguousarray(np.broadcast_to(np.asarray(f_min, dtype=float), (4,)))
    hi = np.ascontiguousarray(np.broadcast_to(np.asarray(f_max, dtype=float), (4,)))
    return _allocate_kernel(np.ascontiguousarray(B, dtype=float), T, tx, ty, tz, lo, hi)


class Allocator:
    """Wrench -> motor commands for one rotor set.

    A: (4, 4) wrench matrix (wrench = A @ rotor thrusts); f_max: largest rotor thrust (N);
    command_from_thrust: rotor thrust (N, array) -> motor command 0..1 (the inverse thrust curve).
    """

    def __init__(self, A, f_max: float, command_from_thrust):
        self.A = np.asarray(A, dtype=float)
        if self.A.shape != (4, 4):
            raise ValueError(f"wrench matrix must be 4x4, got {self.A.shape}")
        self.B = np.ascontiguousarray(inverse(self.A))
        self.f_max = float(f_max)
        self._zeros = np.zeros(4)
        self._fmax = np.full(4, self.f_max)
        self._command = command_from_thrust

    @classmethod
    def from_rotors(cls, rotors) -> "Allocator":
        """The allocator of a ``uam_sitl.model.rotors.RotorConfig``."""
        from uam_sitl.model import rotors as r

        return cls(r.wrench_matrix(rotors), rotors.thrust_max, lambda f: r.command_from_thrust(rotors, f))

    def allocate(self, thrust: float, moments, f_min=None, f_max=None, command=None) -> Allocation:
        """Motor commands for total thrust ``thrust`` (N, body z) and body moments (3,) (N m, FLU).

        f_min, f_max: optional per-rotor thrust bounds (N) inside [0, f_max] (e.g. what the rotors can
        reach within one step); command: optional rotor thrusts -> commands map replacing the
        steady-state inverse thrust curve (e.g. one that compensates the motor lag).
        """
        lo = self._zeros if f_min is None else np.ascontiguousarray(f_min, dtype=float)
        hi = self._fmax if f_max is None else np.ascontiguousarray(f_max, dtype=float)
        f, sat = _allocate_kernel(self.B, float(thrust), float(moments[0]), float(moments[1]),
                                  float(moments[2]), lo, hi)
        cmd = np.minimum(np.maximum((command or self._command)(f), 0.0), 1.0)
        return Allocation(cmd, f, matvec(self.A, f), sat)
